"""What a problem builds once: one NLP per (encoding, k) and one solver back-end per
(solver, encoding, k), compiled where the problem asks for it (:mod:`mpc_stl.problem.compiled`).
"""

from __future__ import annotations

from mpc_stl.problem.backends import Backend, shared_backend
from mpc_stl.problem.definition import Definition
from mpc_stl.problem.stages import staged_nlp
from mpc_stl.problem.transcription import Built, transcribe


class Transcription:
    """The built NLPs of one problem and their solver back-ends, each made once."""

    def __init__(self, problem: Definition) -> None:
        self.problem = problem
        self._built: dict[tuple[str, float], Built] = {}
        self._backends: dict[tuple[str, str, float], Backend] = {}

    def built(self, encoding: str, k: float | None = None) -> Built:
        """The NLP for ``encoding`` at temperature ``k`` (default: the problem's)."""
        k = self.problem.k if k is None else float(k)
        if (encoding, k) not in self._built:
            self._built[(encoding, k)] = transcribe(self.problem, encoding, k)
        return self._built[(encoding, k)]

    def backend(self, built: Built, encoding: str, solver: str) -> Backend:
        """The solver ``solver`` built for ``built`` (its derivatives compiled as the problem's
        ``compiled`` mode says)."""
        key = (solver, encoding, built.k)
        if key not in self._backends:
            self._backends[key] = shared_backend(
                solver,
                built.nlp,
                self.problem.solver_options,
                compiled=self.problem.compiled,
                staged=lambda: staged_nlp(self.problem, encoding, built.k),
            )
        return self._backends[key]
