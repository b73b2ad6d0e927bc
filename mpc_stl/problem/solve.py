"""One call of ``Problem.solve``: start points, NLP attempts, global strategies, the deadline.

:class:`SolveLoop` holds what one solve needs (the built NLP, parameter values, bounds with the
pinned history, the deadline, the iterations spent) and runs the strategy chosen
(:mod:`mpc_stl.problem.strategies`). Every attempt's result is judged by the exact semantics;
when the NLP fails or stops early, the best dynamically exact rollout of its last or initial
inputs is kept, so a solve never returns less than a verified trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.problem.backends import Backend, starts_warm
from mpc_stl.problem.builds import Transcription
from mpc_stl.problem.definition import Definition
from mpc_stl.problem.rollouts import Rollouts
from mpc_stl.problem.solution import Solution, better, judge, reached
from mpc_stl.problem.strategies import SearchSettings, cross_entropy, knot_inputs
from mpc_stl.problem.transcription import (
    Built,
    dynamics_residual,
    parameters,
    point,
)
from mpc_stl.timing import decayed_max
from mpc_stl.validate import number

# A loose result (Solution.loose) at most this far below the margin (times max(1, margin)) is
# finished from itself to the plain tolerance: valet-b variant 3's loose first plan ended
# 3e-6 short and took 7 iterations to reach it, where a second start took 56. Farther below,
# a finish ends next to the loose result (pullout variant 5: -0.56 -> -0.56 in 8 - 28
# iterations), so the second start runs at once.
FINISH_GAP = 1e-2


@dataclass
class Run:
    """One call's fixed data: the built NLP, its parameter values and bounds, the pinned
    history, the deadline, and the NLP iterations spent so far."""

    built: Built
    p: np.ndarray
    sig: dict[str, np.ndarray]
    x0: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    solver: str
    encoding: str
    deadline: float
    fixed_x: np.ndarray  # (m + 1, nx), the pinned states (x0 alone without a history)
    fixed_u: np.ndarray  # (m, nu)
    u_prev: np.ndarray  # (nu,), the input before the first free step
    iterations: int = 0

    def out_of_time(self) -> bool:
        return time.perf_counter() > self.deadline


class JudgingTime:
    """How long judging a stopped solve takes (the exact semantics of its point and of the
    rollouts of its and the start's inputs), measured on this problem: a timed attempt stops
    its solver that long before the deadline, so that the solve returns by it."""

    def __init__(self) -> None:
        self._seconds: float | None = None

    @property
    def measured(self) -> bool:
        return self._seconds is not None

    @property
    def seconds(self) -> float:
        """The current estimate (0 before the first measurement)."""
        return self._seconds or 0.0

    def record(self, seconds: float) -> None:
        """A measured judging time (a longer one is kept until halved by shorter ones)."""
        self._seconds = decayed_max(self._seconds, seconds)


def deadline(time_limit: float | None) -> float:
    """The wall-clock deadline of a solve with ``time_limit`` seconds (None: no limit)."""
    if time_limit is None:
        return np.inf
    return time.perf_counter() + number(time_limit, "time_limit", positive=True, unit="seconds")


def bounds(problem: Definition, built: Built, x0, fixed_x, fixed_u) -> tuple:
    """``(lbz, ubz, lbg, ubg)`` with ``x0`` and the pinned history fixed."""
    lay = built.layout
    lbz, ubz = built.lbz.copy(), built.ubz.copy()
    lbg, ubg = built.lbg.copy(), built.ubg.copy()
    m = fixed_u.shape[0]
    states, inputs = lay.pinned(m)
    lbz[states] = ubz[states] = fixed_x.ravel()
    lbz[inputs] = ubz[inputs] = fixed_u.ravel()
    if m:
        # the history is data: its dynamics and rate rows have no free variable left, and
        # a 1e-15 mismatch of an executed step would make IPOPT declare them infeasible
        past = [slice(0, lay.nx * m)]
        if built.du_rows is not None:
            past.append(slice(built.du_rows.start, built.du_rows.start + lay.nu * m))
        for rows in past:
            lbg[rows], ubg[rows] = -np.inf, np.inf
    return lbz, ubz, lbg, ubg


class SolveLoop:
    """The strategies and attempts of one solve (see the module docstring)."""

    def __init__(
        self,
        problem: Definition,
        transcription: Transcription,
        rollouts: Rollouts,
        run: Run,
        judging: JudgingTime,
    ) -> None:
        self.problem = problem
        self.transcription = transcription
        self.rollouts = rollouts
        self.run = run
        self.judging = judging

    @classmethod
    def start(
        cls,
        problem: Definition,
        transcription: Transcription,
        rollouts: Rollouts,
        judging: JudgingTime,
        *,
        solver: str,
        encoding: str,
        x0: np.ndarray,
        signals: dict[str, np.ndarray],
        reference,
        u_prev: np.ndarray,
        fixed: tuple[np.ndarray, np.ndarray],
        time_limit: float | None,
    ) -> SolveLoop:
        """The loop of one solve with these (checked) parameter values and history."""
        limit = deadline(time_limit)
        built = transcription.built(encoding)
        p = parameters(problem, built, signals, reference, u_prev)
        fixed_x, fixed_u = fixed
        limits = bounds(problem, built, x0, fixed_x, fixed_u)
        run = Run(built, p, signals, x0, limits, solver, encoding, limit, fixed_x, fixed_u, u_prev)
        return cls(problem, transcription, rollouts, run, judging)

    # ------------------------------------------------------------------ strategies
    def solve(
        self,
        strategy: str,
        search: SearchSettings,
        initial_guess,
        warm_start: Solution | None,
        restarts: int,
        seed: int,
    ) -> Solution:
        """The best solution ``strategy`` finds (module doc of the strategies)."""
        run, margin = self.run, self.problem.margin
        given = initial_guess is not None or warm_start is not None
        if strategy == "continuation":
            best = self.continuation(search, initial_guess, warm_start)
        elif strategy == "local" or (strategy == "auto" and given):
            best = self.attempt(run, initial_guess, warm_start)
            if strategy == "auto" and not reached(best, margin) and not run.out_of_time():
                best = self.sampling(search, seed, best)
        else:  # sampling first; in auto mode the default start point gets its solve last
            best = self.sampling(search, seed, None)
            if strategy == "auto" and not reached(best, margin) and not run.out_of_time():
                best = better(best, self.attempt(run, None, None), margin)
        rng = np.random.default_rng(seed)
        for _ in range(restarts):
            if run.out_of_time():
                break
            best = better(best, self.attempt(run, self.random_guess(rng), None), margin)
        return best

    def sampling(self, search: SearchSettings, seed: int, local: Solution | None) -> Solution:
        """Cross-entropy rounds scored by exact robustness, each best rollout refined by the NLP
        (module doc of :mod:`mpc_stl.problem.strategies`). The first population holds the
        inputs of ``local`` (a solution so far), else zero inputs."""
        pb, run = self.problem, self.run
        m = run.fixed_u.shape[0]
        low, high = pb.sample_box()
        start = np.zeros((pb.N - m, pb.dynamics.nu)) if local is None else local.u[m:]
        seeds = (np.clip(start, low, high),)
        rng = np.random.default_rng(seed)
        best = local
        for _ in range(search.rounds):
            top = cross_entropy(
                self.score,
                low,
                high,
                pb.N - m,
                search,
                rng,
                target=pb.margin,
                out_of_time=run.out_of_time,
                seeds=seeds,
            )
            seeds = ()
            xs, us = (a[0] for a in self.trajectories(top.inputs[None]))
            if top.feasible:
                info = {"status": "sampled rollout (ranked above its NLP refinements)"}
                info |= {"success": False, "iterations": 0, "solve_time": 0.0}
                best = better(best, self.trajectory_solution(run, xs, us, info), pb.margin)
            if run.out_of_time():
                break
            # polished by the NLP even when the rollout reaches the margin: it minimises the cost
            best = better(best, self.attempt(run, (xs, us), None), pb.margin)
            if reached(best, pb.margin) or run.out_of_time():
                break
        if best is None:  # out of time before any NLP solve, no rollout inside the state bounds
            info = {"status": "sampled rollout outside the state bounds (no time for an NLP solve)"}
            info |= {"success": False, "iterations": 0, "solve_time": 0.0}
            best = self.trajectory_solution(run, xs, us, info)
        return best

    def continuation(self, search: SearchSettings, initial_guess, warm_start) -> Solution:
        """NLP solves at rising smooth temperatures, each started from the previous one."""
        pb, run = self.problem, self.run
        stages = [*sorted({k for k in search.continuation if k < pb.k}), pb.k]
        best, guess, warm = None, initial_guess, warm_start
        for k in stages:
            if best is not None and run.out_of_time():
                break
            stage = replace(run, built=self.transcription.built(run.encoding, k), iterations=0)
            sol = self.attempt(stage, guess, warm)
            run.iterations += stage.iterations
            guess, warm = (sol.x, sol.u), None
            if k == pb.k or best is None:
                best = better(best, self.rescore(sol), pb.margin)
        return best

    def rescore(self, sol: Solution) -> Solution:
        """A stage's solution judged by the problem's own NLP (its objective and encoding)."""
        if sol.encoding == self.run.built.description:
            return sol
        kept = ("status", "success", "iterations", "solve_time", "timed_out", "loose")
        info = {k: getattr(sol, k) for k in kept}
        return self.trajectory_solution(self.run, sol.x, sol.u, info, sol.lam_x, sol.lam_g)

    # ------------------------------------------------------------------ candidates
    def trajectories(self, u_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """History + rollouts of ``u_free`` ``(B, N-m, nu)``."""
        run = self.run
        return self.rollouts.trajectories(run.fixed_x, run.fixed_u, run.u_prev, u_free)

    def score(self, u_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact robustness of the rollouts of ``u_free`` and their feasibility."""
        return self.rollouts.score(self.run.sig, *self.trajectories(u_free))

    def random_guess(self, rng) -> tuple[np.ndarray, np.ndarray]:
        """A smooth random input sequence inside the bounds, rolled out after the history."""
        pb = self.problem
        m = self.run.fixed_u.shape[0]
        low, high = pb.sample_box()
        knots = rng.uniform(low, high, size=(1, 4, pb.dynamics.nu))
        xs, us = self.trajectories(knot_inputs(knots, pb.N - m))
        return xs[0], us[0]

    def trajectory_solution(
        self, run: Run, xs: np.ndarray, us: np.ndarray, info: dict, lam_x=None, lam_g=None
    ) -> Solution:
        """A trajectory as a solution of ``run``'s NLP, judged by the exact semantics (its
        auxiliaries at their natural values; zero multipliers unless given)."""
        built = run.built
        z = point(self.problem, built, run.p, xs, us)
        lam_x = np.zeros(built.layout.n_z) if lam_x is None else lam_x
        lam_g = np.zeros(built.lbg.shape[0]) if lam_g is None else lam_g
        info = info | {"solver": run.solver, "encoding": built.description}
        return judge(self.problem, built, run.p, run.sig, z, lam_x, lam_g, info)

    # ------------------------------------------------------------------ NLP attempts
    def attempt(self, run: Run, initial_guess, warm_start: Solution | None) -> Solution:
        """One NLP solve of ``run`` from a guess, a warm start or the default start point. A
        loose result (``Solution.loose``) just short of the margin (:data:`FINISH_GAP`) is
        first finished from itself to the plain tolerance. A cold start that still misses the
        margin is solved once more from the same point on the solver's second start, when it
        has one (``Backend.second_start``): the two end in different local optima, and the
        better one is kept. Neither follows a solve that the deadline stopped (the solver
        stops one judging before the deadline: a next solve would only be refused and judged
        again, past it)."""
        args = self.arguments(run, initial_guess, warm_start)
        backend = self.transcription.backend(run.built, run.encoding, run.solver)
        polish = warm_start is not None and warm_start.loose
        best = self._solve_once(run, backend, args, second=False, polish=polish)
        late = best.timed_out or run.out_of_time()  # stopped: no time for another solve
        if self._just_short(best) and not late:
            finished = self.arguments(run, None, best)
            strict = self._solve_once(run, backend, finished, second=True)
            late = strict.timed_out or run.out_of_time()
            best = better(best, strict, self.problem.margin)
        missed = not reached(best, self.problem.margin)
        if missed and backend.second_start and not starts_warm(args) and not late:
            other = self._solve_once(run, backend, args, second=True)
            best = better(best, other, self.problem.margin)
        return best

    def _just_short(self, sol: Solution) -> bool:
        """``sol`` is loose and misses the margin by at most :data:`FINISH_GAP`."""
        margin = self.problem.margin
        gap = FINISH_GAP * max(1.0, margin)
        return sol.loose and not reached(sol, margin) and sol.robustness >= margin - gap

    def _solve_once(
        self, run: Run, backend: Backend, args: dict, second: bool, polish: bool = False
    ) -> Solution:
        """One solve of ``backend`` from ``args``, judged (``second``: on the plain instance,
        a second start or the finishing of a loose result; ``polish``: a warm start from a
        loose result; :meth:`Backend.solve`)."""
        pb, built = self.problem, run.built
        z0, lam_x0, lam_g0 = args["x0"], args["lam_x0"], args["lam_g0"]
        stop = run.deadline
        if np.isfinite(stop):  # keep the time to judge the result of a stop
            if not self.judging.measured:
                self.time_judging(args)
            stop -= self.judging.seconds
        start = time.perf_counter()
        raw = backend.solve(args, stop, second_start=second, polish=polish)
        returned = time.perf_counter()
        elapsed = returned - start
        run.iterations += max(raw.iterations, 0)
        z, lam_x, lam_g = raw.z, raw.lam_x, raw.lam_g
        if raw.iterations < 0:  # an evaluation error: nothing but the start point is known
            z, lam_x, lam_g = z0, lam_x0, lam_g0
        status = "time limit reached" if raw.interrupted else raw.status
        info = {"status": status, "success": raw.success, "iterations": raw.iterations}
        info |= {"solve_time": elapsed, "solver": run.solver, "encoding": built.description}
        info["timed_out"], info["loose"] = raw.interrupted, raw.loose
        best = judge(pb, built, run.p, run.sig, z, lam_x, lam_g, info)
        if not raw.success or dynamics_residual(pb, built, z) > 1e-6:
            best = self.best_rollout(run, (z, lam_x, lam_g), (z0, lam_x0, lam_g0), info)
            status = f"{status} (best verified rollout kept)"
            best = replace(best, status=status, iterate=(raw.z, raw.lam_x, raw.lam_g))
            self.judging.record(time.perf_counter() - returned)
        return best

    def best_rollout(self, run: Run, solved: tuple, start: tuple, info: dict) -> Solution:
        """The more robust of the rollouts of the solver's and the start point's inputs through
        the model (each ``(z, lam_x, lam_g)``), judged: a verified point when the solver's is
        not."""
        pb, built = self.problem, run.built
        candidates = [
            judge(pb, built, run.p, run.sig, self.rollout_point(run, zc), lx, lg, info)
            for zc, lx, lg in (solved, start)
        ]
        return max(candidates, key=lambda c: c.robustness)

    def time_judging(self, args: dict) -> None:
        """Measure the judging of a stopped solve (a point judged, then ``best_rollout``) on
        the start point of ``args``."""
        run = self.run
        info = {"status": "", "success": False, "iterations": 0, "solve_time": 0.0}
        info |= {"solver": run.solver, "encoding": run.built.description}
        start = (args["x0"], args["lam_x0"], args["lam_g0"])
        started = time.perf_counter()
        judge(self.problem, run.built, run.p, run.sig, *start, info)
        self.best_rollout(run, start, start, info)
        self.judging.record(time.perf_counter() - started)

    def arguments(self, run: Run, initial_guess, warm_start: Solution | None) -> dict:
        """The solver's arguments: start point (inside the bounds), multipliers, parameters,
        bounds."""
        lbz, ubz, lbg, ubg = run.bounds
        z0, lam_x0, lam_g0 = self.initial_point(run, initial_guess, warm_start)
        args = {"x0": np.clip(z0, lbz, ubz), "p": run.p, "lbx": lbz, "ubx": ubz}
        return args | {"lbg": lbg, "ubg": ubg, "lam_x0": lam_x0, "lam_g0": lam_g0}

    def calibrate(self) -> None:
        """Measure from the default start point what a timed solve keeps in reserve: the
        back-end's first iteration (``Backend.time_first_iteration``) and the judging of a
        stopped solve (once per problem)."""
        run = self.run
        args = self.arguments(run, None, None)
        backend = self.transcription.backend(run.built, run.encoding, run.solver)
        backend.time_first_iteration(args)
        if not self.judging.measured:
            self.time_judging(args)

    def rollout_point(self, run: Run, z: np.ndarray) -> np.ndarray:
        """``z`` with its states replaced by the model's response to its free inputs after
        the pinned history (rate-limited and clipped to the bounds)."""
        m = run.fixed_u.shape[0]
        _, us = run.built.layout.trajectory(z)
        xs, us = (a[0] for a in self.trajectories(us[m:][None]))
        return point(self.problem, run.built, run.p, xs, us)

    def _rows_hold(self, run: Run, z: np.ndarray) -> bool:
        """Whether every inequality row of the NLP holds at ``z`` (the equality rows, the
        dynamics, are the solver's to close)."""
        rows = self.transcription.backend(run.built, run.encoding, run.solver).rows(z, run.p)
        if rows is None:
            return False
        _, _, lbg, ubg = run.bounds
        free = lbg < ubg
        return bool(np.all(rows[free] <= ubg[free]) and np.all(rows[free] >= lbg[free]))

    def initial_point(self, run: Run, initial_guess, warm_start: Solution | None) -> tuple:
        """``(z0, lam_x0, lam_g0)`` from a warm start, a guess or the default (rest at x0)."""
        pb, built = self.problem, run.built
        dyn, n, lay = pb.dynamics, pb.N, built.layout
        n_g = built.lbg.shape[0]
        if warm_start is not None:
            if warm_start.z.shape != (lay.n_z,) or warm_start.lam_g.shape != (n_g,):
                raise ProblemError("warm_start comes from a problem of a different structure")
            # the previous primal and dual. Epigraph variables keep their previous values where
            # these are still feasible under the new parameters and drop to their natural
            # value (the min of their children) where not: a newly seen obstacle moves its
            # margins by hundreds of metres. min(previous, natural) is feasible at every level.
            z, lam_x, lam_g = warm_start.iterate or (
                warm_start.z,
                warm_start.lam_x,
                warm_start.lam_g,
            )
            natural = point(pb, built, run.p, *lay.trajectory(z))
            z = z.copy()
            aux = lay.aux
            z[lay.slacks] = np.maximum(z[lay.slacks], natural[lay.slacks])  # feasible again
            z[: aux.start] = natural[: aux.start]
            z[-1] = min(z[-1], built.encoded_robustness(z, run.p))
            if not self._rows_hold(run, z):
                # min(previous, natural) is feasible at every level. Not the first choice: a
                # smooth max whose operands the solver pushed far below their values (their
                # weights vanish) reads less at the natural values (valet-b's root: 0.005
                # against 0.1), which cost every re-plan an iteration to climb back
                epigraph = np.isneginf(built.lbz[aux])
                z[aux] = np.where(epigraph, np.minimum(z[aux], natural[aux]), z[aux])
                z[-1] = min(z[-1], built.encoded_robustness(z, run.p))
            return z, lam_x.copy(), lam_g.copy()
        if initial_guess is None:
            u = np.zeros((n, dyn.nu))
            xs = np.tile(run.x0, (n + 1, 1))
        else:
            xs = np.asarray(initial_guess[0], dtype=float)
            u = np.asarray(initial_guess[1], dtype=float)
            if xs.shape != (n + 1, dyn.nx) or u.shape != (n, dyn.nu):
                raise ProblemError(
                    f"initial_guess must be states ({n + 1}, {dyn.nx}) and inputs "
                    f"({n}, {dyn.nu}), got {xs.shape} and {u.shape}"
                )
        return point(pb, built, run.p, xs, u), np.zeros(lay.n_z), np.zeros(n_g)
