"""The NLP's derivatives compiled to C once per problem structure, kept in a user cache.

CasADi generates C for the solver's functions of the staged NLP
(:mod:`mpc_stl.problem.stages`: the flat graph's C does not compile in minutes), the system C
compiler (``$CC``, else ``cc`` or ``gcc``) makes a shared library of it, and ``nlpsol`` loads
that library instead of evaluating the graphs in CasADi's virtual machine: the same functions,
about twice as fast a solve on valet-a (docs/realtime.md). Compiling takes minutes, so it is
done once per structure, on request (``compiled="yes"``, ``mpc-stl compile``), into
:func:`cache_dir`; later problems of that structure (a study's variants, every later run)
load the library in milliseconds (``compiled="auto"``, the default). A library is keyed by
the SHA-256 of the flat NLP graph, the CasADi version and the compiler flags, so a changed
problem or CasADi never loads a stale one.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca

from mpc_stl.errors import ProblemError

COMPILE_MODES = ("auto", "yes", "no")  # use a cached library / compile one if missing / never
FLAGS = ("-O1", "-fPIC", "-shared")  # -O0 ran no faster than the virtual machine (measured)
CACHE_ENV = "MPC_STL_CACHE"
FORMAT = "1"  # bump when what a library holds changes
_noticed: set[str] = set()


def check_mode(mode: str) -> None:
    """A :class:`ProblemError` unless ``mode`` is one of :data:`COMPILE_MODES`."""
    if mode not in COMPILE_MODES:
        raise ProblemError(f"unknown compiled mode {mode!r}; choose one of {COMPILE_MODES}")


def cache_dir() -> Path:
    """Where compiled libraries live: ``$MPC_STL_CACHE``, else ``$XDG_CACHE_HOME/mpc-stl``,
    else ``~/.cache/mpc-stl``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mpc-stl"


def compiler() -> str | None:
    """The C compiler to use (``$CC``, ``cc``, ``gcc``), or None when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and (path := shutil.which(name)):
            return path
    return None


def library_path(graph_key: str) -> Path:
    """The cache file of the NLP whose flat graph hashes to ``graph_key``."""
    digest = hashlib.sha256(
        "\n".join((graph_key, ca.__version__, " ".join(FLAGS), FORMAT)).encode()
    ).hexdigest()
    return cache_dir() / f"nlp-{digest[:32]}.so"


def compile_library(solver: ca.Function, path: Path) -> Path | None:
    """Generate C for ``solver``'s functions, compile it into ``path`` (atomically: a
    reader never loads a torn library); None, with a one-line notice, without a compiler or
    when compiling fails (the caller keeps the virtual machine)."""
    cc = compiler()
    if cc is None:
        _notice("no C compiler found ($CC, cc, gcc): the NLP runs in CasADi's virtual machine")
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mpc-stl-") as tmp:
        gen = ca.CodeGenerator("nlp.c")
        gen.add(solver.oracle())  # what nlpsol loads a library by: the NLP itself, and
        for name in solver.get_function():  # its derivatives
            gen.add(solver.get_function(name))
        gen.generate(tmp + os.sep)
        partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
        try:
            done = subprocess.run(
                [cc, *FLAGS, str(Path(tmp) / "nlp.c"), "-o", str(partial)],
                capture_output=True,
                text=True,
            )
            if done.returncode != 0:
                first = (done.stderr.strip().splitlines() or ["no output"])[0]
                _notice(f"compiling the NLP failed ({first}): it runs in the virtual machine")
                return None
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
    return path


def _notice(text: str) -> None:
    """One line on stderr, once per process and text."""
    if text not in _noticed:
        _noticed.add(text)
        print(f"mpc-stl: {text}", file=sys.stderr)
