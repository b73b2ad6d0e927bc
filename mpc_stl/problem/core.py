"""``Problem``: an STL trajectory optimisation problem, built once and solved many times.

The parts, one job each: :mod:`~mpc_stl.problem.definition` checks and holds what the problem
is; :mod:`~mpc_stl.problem.costs` lists the objective's terms; :mod:`~mpc_stl.problem.transcription`
lays out the decision vector and builds the NLP (cached per encoding and temperature);
:mod:`~mpc_stl.problem.backends` wraps the NLP solvers; :mod:`~mpc_stl.problem.strategies` and
:mod:`~mpc_stl.problem.rollouts` find start points globally; :mod:`~mpc_stl.problem.solve` runs
one solve; :mod:`~mpc_stl.problem.solution` judges and ranks its results.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.problem.backends import check_solver
from mpc_stl.problem.builds import Transcription
from mpc_stl.problem.definition import Definition, as_vector
from mpc_stl.problem.rollouts import Rollouts
from mpc_stl.problem.solution import Solution, rank
from mpc_stl.problem.solve import JudgingTime, SolveLoop
from mpc_stl.problem.strategies import SearchSettings, check_strategy
from mpc_stl.problem.transcription import check_encoding
from mpc_stl.validate import integer


class Problem(Definition):
    """Maximise STL robustness of a dynamics' trajectory, softly tracking a reference.

    The arguments are those of :class:`~mpc_stl.problem.definition.Definition`; the NLP and
    its solvers are built on first use (or by :meth:`prepare`) and reused by every solve.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._transcription = Transcription(self)
        self._rollouts = Rollouts(self)
        self._judging = JudgingTime()

    def prepare(self, solver: str = "ipopt", encoding: str = "smooth") -> None:
        """Build the NLP and its solver now (seconds for long horizons), so that later solves
        only solve."""
        check_solver(solver)
        check_encoding(encoding)
        built = self._transcription.built(encoding)
        self._transcription.backend(built, encoding, solver)
        nu = self.dynamics.nu
        fixed = (np.asarray([self.x0]), np.zeros((0, nu)))
        loop = self._loop(solver, encoding, self.x0, self.signals, self.reference, None, fixed)
        loop.calibrate()  # so that the first timed solve knows its reserve

    def library(self, solver: str = "ipopt", encoding: str = "smooth") -> Path | None:
        """The compiled library that ``solver`` evaluates the NLP with (None: CasADi's virtual
        machine; :mod:`mpc_stl.problem.compiled`)."""
        built = self._transcription.built(encoding)
        return self._transcription.backend(built, encoding, solver).library

    def shortest_solve_s(self, solver: str = "ipopt", encoding: str = "smooth") -> float:
        """Seconds a timed solve needs for one NLP iteration and judging its result (measured
        on this problem by ``prepare``, or at the first timed solve; 0 where not measured yet).
        A shorter time limit does no iteration."""
        built = self._transcription.built(encoding)
        first = self._transcription.backend(built, encoding, solver).first_iteration_s
        return self._judging.seconds + first

    def sizes(self, encoding: str = "smooth") -> dict[str, int]:
        """The NLP's sizes for ``encoding`` (built on first use): see ``Built.sizes``."""
        check_encoding(encoding)
        return self._transcription.built(encoding).sizes()

    def solve(
        self,
        *,
        solver: str = "ipopt",
        encoding: str = "smooth",
        x0: np.ndarray | None = None,
        signals: Mapping[str, np.ndarray] | None = None,
        reference: tuple[np.ndarray, np.ndarray] | None = None,
        u_prev: np.ndarray | None = None,
        fixed_steps: int = 0,
        fixed_x: np.ndarray | None = None,
        fixed_u: np.ndarray | None = None,
        initial_guess: tuple[np.ndarray, np.ndarray] | None = None,
        warm_start: Solution | None = None,
        strategy: str = "auto",
        time_limit: float | None = None,
        search: SearchSettings | None = None,
        restarts: int = 0,
        seed: int = 0,
    ) -> Solution:
        """Solve with the given parameter values (defaults: those given at construction).

        ``fixed_steps = m`` pins states 0..m and inputs 0..m-1 to ``fixed_x`` / ``fixed_u`` (an
        executed history), so the spec is judged on history + plan. ``initial_guess`` is a
        state / input trajectory; ``warm_start`` a previous solution of this problem (primal and
        dual). ``strategy`` chooses how start points are found (:mod:`mpc_stl.problem.strategies`:
        ``auto`` = a local solve from the given guess or warm start, then cross-entropy sampling
        if it misses the margin; without either, sampling first; ``local``, ``sampling``,
        ``continuation``), tuned by ``search``. ``time_limit`` (seconds) bounds the
        whole solve, search and NLP (``Solution.timed_out`` says when it stopped the NLP).
        ``restarts`` adds cold solves from seeded random input rollouts. Never raises for a
        solver failure: the status says so, and the best verified trajectory found (exact
        robustness, dynamically exact) is returned.
        """
        check_strategy(strategy)
        search = SearchSettings() if search is None else search
        if not isinstance(search, SearchSettings):
            raise ProblemError(f"search must be a SearchSettings, got {type(search).__name__}")
        check_solver(solver, timed=time_limit is not None)
        check_encoding(encoding)
        integer(restarts, "restarts", minimum=0, maximum=1000)
        integer(seed, "seed", minimum=0)
        start = time.perf_counter()
        nx, nu = self.dynamics.nx, self.dynamics.nu
        x0 = self.x0 if x0 is None else as_vector(x0, nx, "x0")
        self.check_inside(x0, "x0")
        sig = self.signals if signals is None else self.check_signals(signals)
        ref = self.reference if reference is None else self.check_reference(reference)
        if (ref is None) != (self.reference is None):
            raise ProblemError("a reference can only be given when the problem was built with one")
        u_prev = np.zeros(nu) if u_prev is None else as_vector(u_prev, nu, "u_prev")
        fixed = (np.asarray([x0]), np.zeros((0, nu)))
        if fixed_steps:
            fixed = self.check_fixed(fixed_steps, fixed_x, fixed_u, x0)
        loop = self._loop(solver, encoding, x0, sig, ref, u_prev, fixed, time_limit)
        best = loop.solve(strategy, search, initial_guess, warm_start, restarts, seed)
        return replace(best, solve_time=time.perf_counter() - start, iterations=loop.run.iterations)

    def _loop(
        self, solver, encoding, x0, signals, reference, u_prev, fixed, time_limit=None
    ) -> SolveLoop:
        """The solve loop of one call with checked values (``u_prev`` None: zero)."""
        return SolveLoop.start(
            self,
            self._transcription,
            self._rollouts,
            self._judging,
            solver=solver,
            encoding=encoding,
            x0=x0,
            signals=signals,
            reference=reference,
            u_prev=np.zeros(self.dynamics.nu) if u_prev is None else u_prev,
            fixed=fixed,
            time_limit=time_limit,
        )

    def robustness_of(
        self, xs: np.ndarray, us: np.ndarray, signals: Mapping[str, np.ndarray] | None = None
    ) -> np.ndarray:
        """Exact robustness of ``B`` trajectories at once (states ``(B, N+1, nx)``, inputs
        ``(B, N, nu)``) under ``signals`` (default: the problem's), in one vectorised pass;
        a trajectory that leaves the state bounds scores at most minus its violation."""
        sig = self.signals if signals is None else self.check_signals(signals)
        return self._rollouts.score(sig, np.asarray(xs, float), np.asarray(us, float))[0]

    def rank(self, sol: Solution) -> tuple[float, float]:
        """Sort key of solutions, best largest: exact robustness up to the margin, then the
        lower objective (robustness beyond the margin is not worth tracking cost)."""
        return rank(sol, self.margin)
