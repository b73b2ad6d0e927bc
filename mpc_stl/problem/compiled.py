"""The NLP's derivatives compiled to C once per problem structure, kept in a user cache.

CasADi generates C for the solver's functions of the staged NLP
(:mod:`mpc_stl.problem.stages`: the flat graph's C does not compile in minutes), the system C
compiler (``$CC``, else ``cc`` or ``gcc``) makes a shared library of it, and ``nlpsol`` loads
that library instead of evaluating the graphs in CasADi's virtual machine: the same
functions, each solve 1.6 - 1.9x faster on valet-a and valet-b (docs/realtime.md). Compiling
takes minutes, so it is done once per structure, on request (``compiled="yes"``,
``mpc-stl compile``), into
:func:`cache_dir`; later problems of that structure (a study's variants, every later run)
load the library in milliseconds (``compiled="auto"``, the default). A library is keyed by
the problem's structure key (:mod:`mpc_stl.problem.structure`: what the graph is built from,
the CasADi version and the code that builds it), the compiler flags and :data:`FORMAT`, so a
changed problem, CasADi or transcription never loads a stale one. It also holds the staged
judges of a point (``aux_guess``, ``encoded``, ``costs``, ``objective``), so that with the
library and the bounds saved beside it (:mod:`mpc_stl.problem.stored`) a problem starts
without building its graph.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca

from mpc_stl.errors import ProblemError

COMPILE_MODES = ("auto", "yes", "no")  # use a cached library / compile one if missing / never
FLAGS = ("-O1", "-fPIC", "-shared")  # -O0 ran no faster than the virtual machine (measured)
# (the last flag links; the others compile)
CACHE_ENV = "MPC_STL_CACHE"
FORMAT = "3"  # bump when what a library holds changes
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


def library_path(key: str) -> Path:
    """The cache file of the compiled NLP whose structure key is ``key``."""
    digest = hashlib.sha256(
        "\n".join((key, ca.__version__, " ".join(FLAGS), FORMAT)).encode()
    ).hexdigest()
    return cache_dir() / f"nlp-{digest[:32]}.so"


def compile_library(
    solver: ca.Function, path: Path, extra: Sequence[ca.Function] = ()
) -> Path | None:
    """Generate C for ``solver``'s functions and ``extra`` (loaded by name with
    ``casadi.external``), compile it into ``path`` (atomically: a
    reader never loads a torn library); None, with a one-line notice, without a compiler or
    when compiling fails (the caller keeps the virtual machine). The functions are split into
    one translation unit per core, compiled in parallel."""
    cc = compiler()
    if cc is None:
        notice("no C compiler found ($CC, cc, gcc): the NLP runs in CasADi's virtual machine")
        return None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        notice(f"cannot write to the cache {path.parent} ({err}): the NLP runs in the VM")
        return None
    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
    with tempfile.TemporaryDirectory(prefix="mpc-stl-") as tmp:
        folder = Path(tmp)
        jobs: list[tuple[subprocess.Popen, Path]] = []
        try:
            for i, functions in enumerate(_units(solver, extra, os.cpu_count() or 1)):
                gen = ca.CodeGenerator(f"nlp_unit{i}.c")
                for function in functions:
                    gen.add(function)
                gen.generate(tmp + os.sep)
                unit = folder / f"nlp_unit{i}"
                command = [cc, *FLAGS[:-1], "-c", f"{unit}.c", "-o", f"{unit}.o"]
                jobs.append(_start(command, unit.with_suffix(".err")))
            failed = [errors for job, errors in jobs if job.wait() != 0]
            if not failed:
                objects = [str(folder / f"nlp_unit{i}.o") for i in range(len(jobs))]
                jobs.append(
                    _start([cc, FLAGS[-1], *objects, "-o", str(partial)], folder / "link.err")
                )
                failed = [jobs[-1][1]] if jobs[-1][0].wait() != 0 else []
            if failed:
                first = (failed[0].read_text(errors="replace").strip().splitlines() or ["?"])[0]
                notice(f"compiling the NLP failed ({first}): it runs in the virtual machine")
                return None
            os.replace(partial, path)
        finally:
            for job, _ in jobs:
                if job.poll() is None:  # interrupted: stop the compilers
                    job.kill()
                job.wait()
            partial.unlink(missing_ok=True)
    return path


def compile_ipopt(
    nlp: dict,
    path: Path,
    extra: Sequence[ca.Function],
    derivatives: Mapping[str, ca.Function] | None = None,
) -> Path | None:
    """Compile IPOPT's functions of ``nlp`` (the NLP, its gradient, Jacobian and Lagrangian
    Hessian: the same whatever IPOPT's numerical options; ``derivatives``: ``nlpsol``'s
    options ``jac_g`` / ``hess_lag`` instead of its own) and ``extra`` into the library
    ``path`` (:func:`compile_library`; None where it cannot)."""
    solver = ca.nlpsol("stl_staged", "ipopt", nlp, {"print_time": False, **(derivatives or {})})
    return compile_library(solver, path, extra)


def _units(solver: ca.Function, extra: Sequence[ca.Function], n: int) -> list[list[ca.Function]]:
    """The NLP (``nlpsol`` loads a library by it), its derivatives and ``extra``, in at most
    ``n`` groups of about equal size (by instructions; each unit holds the helpers it calls)."""
    functions = [solver.oracle()] + [solver.get_function(name) for name in solver.get_function()]
    functions += list(extra)
    units: list[list[ca.Function]] = [[] for _ in range(max(1, n))]
    sizes = [0] * len(units)
    for function in sorted(functions, key=lambda f: -f.n_instructions()):
        smallest = sizes.index(min(sizes))
        units[smallest].append(function)
        sizes[smallest] += function.n_instructions()
    return [unit for unit in units if unit]


def _start(command: list[str], errors: Path) -> tuple[subprocess.Popen, Path]:
    """``command`` started, its stderr going to ``errors`` (read if it fails)."""
    with errors.open("w") as sink:
        return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=sink), errors


def notice(text: str) -> None:
    """One line on stderr, once per process and text."""
    if text not in _noticed:
        _noticed.add(text)
        print(f"mpc-stl: {text}", file=sys.stderr)
