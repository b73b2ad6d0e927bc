"""The ``mpc-stl`` command line: one sub-command a module, bad input -> one line and exit 2.

SIGINT (Ctrl-C) and SIGTERM stop a command cleanly: the signal becomes an exception
(:class:`Interrupted`) that unwinds through every ``finally``, so workers are stopped and partial
files removed; the exit status is 130 (SIGINT) or 143 (SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence

from hsmm import HSMMError
from mpc_stl import interrupts
from mpc_stl.errors import MpcStlError, SpecError

from . import compare, compiling, robustness, run, scenarios

SUBCOMMANDS = (run, robustness, scenarios, compare, compiling)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM received while a command runs (a ``KeyboardInterrupt``, so that code
    that cleans up after Ctrl-C, joblib's included, does so for SIGTERM too)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line too (``mpc-stl run: error: ...``), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        text = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mpc-stl",
        description="Plan vehicle trajectories under STL specifications learned from demonstrations.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_parser(sub)
    return parser


def one_line(err: Exception) -> str:
    """The error as one line; a spec error keeps its place, marked with >>> in the text."""
    if isinstance(err, SpecError) and err.line:
        before, after = err.excerpt()
        return f"line {err.line}, column {err.column}: {err.reason}: {before}>>>{after}"
    return " ".join(str(err).split("\n"))


@contextlib.contextmanager
def _signals_raise() -> Iterator[None]:
    """While the command runs, SIGINT and SIGTERM raise :class:`Interrupted` (main thread only;
    the previous handlers come back afterwards, so in-process callers keep theirs)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        for sig in previous:  # the first signal stops the command; the clean-up runs in peace
            signal.signal(sig, signal.SIG_IGN)
        stop = Interrupted(signum)
        interrupts.request(stop)  # re-raised by code that had to swallow it (solver callbacks)
        raise stop

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        interrupts.clear()
        for sig, old in previous.items():
            signal.signal(sig, old)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input or usage, 130 / 143 stopped by
    SIGINT / SIGTERM). Never raises ``SystemExit``: in-process callers get the status."""
    import matplotlib

    matplotlib.use("Agg")  # the CLI only writes files; notebooks keep their inline backend
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    for arg in argv:
        if not isinstance(arg, str) or "\x00" in arg:
            print("mpc-stl: error: arguments must be text without NUL characters", file=sys.stderr)
            return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help (0) or a usage error, already printed as one line (2)
        return done.code if isinstance(done.code, int) else 2
    try:
        with _signals_raise():
            return int(args.func(args) or 0)
    except (MpcStlError, HSMMError) as err:
        print(f"mpc-stl {args.command}: error: {one_line(err)}", file=sys.stderr)
        return 2
    except Interrupted as stop:
        print(f"mpc-stl {args.command}: stopped by {stop}", file=sys.stderr)
        return 128 + stop.signum
    except KeyboardInterrupt:
        print(f"mpc-stl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
