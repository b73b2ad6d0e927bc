"""The ``mpc-stl`` command line: one sub-command a module, bad input -> one line and exit 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hsmm import HSMMError
from mpc_stl.errors import MpcStlError, SpecError

from . import compare, robustness, run, scenarios

SUBCOMMANDS = (run, robustness, scenarios, compare)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
        source = err.text.splitlines()[err.line - 1] if err.text.splitlines() else ""
        cut = max(err.column - 1, 0)
        return (
            f"line {err.line}, column {err.column}: {err.reason}: {source[:cut]}>>>{source[cut:]}"
        )
    return " ".join(str(err).split("\n"))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 failed run, 2 bad input)."""
    import matplotlib

    matplotlib.use("Agg")  # the CLI only writes files; notebooks keep their inline backend
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (MpcStlError, HSMMError) as err:
        print(f"mpc-stl {args.command}: error: {one_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
