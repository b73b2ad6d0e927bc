"""What a problem builds once: one NLP per (encoding, k) and one solver back-end per
(solver, encoding, k), compiled where the problem asks for it (:mod:`mpc_stl.problem.compiled`).

With a compiled library in the cache (``compiled`` "auto" or "yes"), the NLP's graph is not
built at all: the library evaluates the NLP and its judges, and the layout and bounds saved
beside it (:mod:`mpc_stl.problem.stored`) complete the :class:`Built`. Everything is found by
the structure key (:mod:`mpc_stl.problem.structure`), computed in milliseconds.
"""

from __future__ import annotations

from pathlib import Path

from mpc_stl.problem.backends import Backend, shared_backend
from mpc_stl.problem.compiled import compile_ipopt, library_path
from mpc_stl.problem.definition import Definition
from mpc_stl.problem.kept import Kept
from mpc_stl.problem.stages import staged_nlp
from mpc_stl.problem.stored import built_path, load_built, save_built
from mpc_stl.problem.structure import structure_key
from mpc_stl.problem.transcription import Built, transcribe


class Transcription:
    """The built NLPs of one problem and their solver back-ends, each made once."""

    def __init__(self, problem: Definition) -> None:
        self.problem = problem
        self._built: dict[tuple[str, float], Built] = {}
        self._keys: dict[tuple[str, float], str] = {}
        self._backends: dict[tuple[str, str, float], Backend] = {}

    def built(self, encoding: str, k: float | None = None) -> Built:
        """The NLP for ``encoding`` at temperature ``k`` (default: the problem's): the one
        an earlier problem of the same structure built in this thread, else loaded without
        its graph when a compiled library of its structure is cached, else transcribed."""
        k = self.problem.k if k is None else float(k)
        if (encoding, k) not in self._built:
            key = self.key(encoding, k)
            built = _BUILDS.get(key)
            if built is not None and built.nlp is None and self.problem.compiled == "no":
                built = None  # its judges are the library's, which "no" never loads
            if built is None and self.problem.compiled != "no":
                built = self._load(key, encoding, k)
            built = built or transcribe(self.problem, encoding, k)
            self._built[(encoding, k)] = _BUILDS.keep(key, built)
        return self._built[(encoding, k)]

    def _load(self, key: str, encoding: str, k: float) -> Built | None:
        """The NLP of a cached library of structure ``key``; transcribed, and its layout and
        bounds saved again, when what is saved beside the library is missing or unreadable;
        None without a library."""
        library = library_path(key)
        if not library.exists():
            return None
        built = load_built(library)
        if built is None:
            built = transcribe(self.problem, encoding, k)
            save_built(built, built_path(library))
        return built

    def key(self, encoding: str, k: float) -> str:
        """The structure key of the NLP for ``encoding`` at ``k``."""
        if (encoding, k) not in self._keys:
            self._keys[(encoding, k)] = structure_key(self.problem, encoding, k)
        return self._keys[(encoding, k)]

    def backend(self, built: Built, encoding: str, solver: str) -> Backend:
        """The solver ``solver`` built for ``built`` (its derivatives compiled as the problem's
        ``compiled`` mode says)."""
        key = (solver, encoding, built.k)
        if key not in self._backends:
            self._backends[key] = shared_backend(
                solver,
                self.problem.solver_options,
                self.key(encoding, built.k),
                lambda: self._graph(encoding, built),
                self._library(built, encoding, solver),
                self.problem.warm_solver_options,
                self.problem.cold_solver_options,
            )
        return self._backends[key]

    def _library(self, built: Built, encoding: str, solver: str) -> Path | None:
        """The compiled library to load for ``solver`` (compiled first in mode "yes"), with
        ``built``'s layout and bounds saved beside it; None: the virtual machine."""
        if self.problem.compiled == "no" or solver != "ipopt":
            return None
        path = library_path(self.key(encoding, built.k))
        if not path.exists() and self.problem.compiled == "yes":
            nlp, derivatives, judges = staged_nlp(self.problem, encoding, built.k)
            if compile_ipopt(nlp, path, judges, derivatives) is not None:
                save_built(built, built_path(path))
        return path if path.exists() else None

    def _graph(self, encoding: str, built: Built) -> dict:
        """``built``'s SX graph, transcribed now if it was loaded without one (kept)."""
        if built.nlp is None:
            key = self.key(encoding, built.k)
            built = _BUILDS.keep(key, transcribe(self.problem, encoding, built.k))
            self._built[(encoding, built.k)] = built
        return built.nlp


SHARED_BUILDS = 2  # NLPs kept per thread, by structure key (a study's variants share one)
_BUILDS: Kept[Built] = Kept(SHARED_BUILDS)
