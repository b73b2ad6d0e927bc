"""Planner ``nlp``: HSMM soft references + sound STL robustness in one warm-started NLP,
with Bayesian optimisation over the HSMM's discrete timing around it.

Each planning step solves the whole-task problem (executed history pinned through bounds,
perceived / predicted obstacle signals as parameters), warm-started from the previous step's
solution. Only when that misses the robustness margin does the outer search run. It screens
HSMM timings cheaply (per-state duration shifts, optionally skips: re-derive the reference, lay
a path along it, evaluate the exact robustness of that path — milliseconds each; structured
"wait longer" probes, then Bayesian optimisation), and solves the NLP from the best few, each
with its own reference, because the moving-obstacle local optima (pass before / after) are
decided by timing. The most robust verified plan wins. A search that ran to its end and
found a plan that satisfies the spec but misses the margin is not repeated while the warm
plan keeps the robustness that search ended at (a car that cannot reverse into a short slot
stays below the margin whatever the timing; searching again every step would only cost
time); a warm plan that loses robustness searches again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hsmm import HSMM
from mpc_stl.bayesopt import make_optimizer, register
from mpc_stl.errors import ProblemError
from mpc_stl.occlusion import fail_safe_speed
from mpc_stl.planners.base import Plan, PlanRequest
from mpc_stl.planners.registry import PlannerEntry
from mpc_stl.problem import ENCODINGS, ArcLengthLimit, Problem, Solution
from mpc_stl.problem.backends import SOLVERS
from mpc_stl.problem.compiled import check_mode
from mpc_stl.problem.limits import arc_length
from mpc_stl.references import reproduce, smooth_path, soft_reference, soft_references
from mpc_stl.stl.semantics import robustness as exact_robustness
from mpc_stl.timing import decayed_max

SEARCHES = ("timing", "sampling")
SPEED_LIMIT = "fail_safe_speed"  # the parameters' name of the occlusion-aware speed limit
LIMIT_SPACING = 0.25  # m between the knots of that limit along the path
FAIL_SAFE_ROUNDS = 8  # solves that re-read the speed limit along the result's path
FAIL_SAFE_TOL = 0.02  # m/s a plan may keep above the limit at its own poses
# Solver options for the planner's whole-task vehicle NLP (thousands of KKT rows, banded by
# the samples): MUMPS with the AMD ordering instead of its automatic choice. Same iterations
# and solutions; valet-a / valet-b CPU per warm re-plan -28 % / -38 %, per cold solve -15 % /
# -10 to -30 % (docs/realtime.md). Not a Problem default: on the small stlpy examples it was
# up to 35 % slower. And no iterative refinement of a linear solve whose residual is already
# small (IPOPT refines at least once by default; it still refines a solve whose residual ratio
# is above its 1e-10): the same optima on 16 first plans (valet-a, valet-b), CPU -7 to -9 %
# cold and -5 % warm.
_SOLVER_OPTIONS = {"ipopt": {"ipopt.mumps_pivot_order": 0, "ipopt.min_refinement_steps": 0}}
# A re-plan starts from the previous plan shifted by the time since (primal and dual), next to
# its optimum, so its instance stops at IPOPT's tolerance 1e-3 instead of 1e-6 (objectives
# within 1e-5 and the encoded robustness within 2e-5 of the strict solves), and its steps may
# go 99.99 % of the way to the bounds instead of 99 % (`tau_min`): the first step from a warm
# start is a full Newton step cut to that fraction, so the dual infeasibility fell only 100x
# per iteration and most valet-b re-plans stopped after two iterations just above the
# tolerance. Together: one iteration on 33 of 39 valet-b re-plans, 39 of 39 on valet-a
# (docs/realtime.md). Cold solves keep IPOPT's defaults (there 0.9999 was no better). The
# constraint and complementarity tolerances (1e-4) still hold; the plan is judged by its exact
# robustness as any other. MUMPS orders a warm solve's KKT system by QAMD and without the
# permuting scaling (a weighted matching on the values): each IPOPT call redoes the analysis,
# a third of a one-iteration solve; captured re-plans (39 each, CPU median) valet-a 13.4 ->
# 11.4 ms, valet-b 17.4 -> 14.5 ms, crosswalk / occluded / pullout within 5 %. Cold solves
# keep AMD with the scaling (no faster without it: 314 -> 311 iterations, CPU +5 %).
_WARM_OPTIONS = {
    "ipopt": {
        "ipopt.tol": 1e-3,
        "ipopt.tau_min": 0.9999,
        "ipopt.mumps_pivot_order": 6,
        "ipopt.mumps_permuting_scaling": 0,
    }
}
# A cold solve (a first plan) stops at that tolerance too: its last iterations only polish a
# point that already holds the margin (valet-a / valet-b first plans 21 -> 16 and 34 -> 30
# iterations). Its multipliers keep a complementarity near the tolerance, and warm re-plans
# from them stayed there (valet-b's took 2 - 5 iterations, median 37 ms instead of 16): so
# the first warm start from a cold result starts with the inactive rows' multipliers cleared
# (1 - 5 iterations, once), and the re-plans after it take one iteration again; a cold result
# just short of the margin is finished to 1e-6 from itself (docs/realtime.md).
_COLD_OPTIONS = {"ipopt": {"ipopt.tol": 1e-3}}


class Screening(NamedTuple):
    """Screened HSMM timings, best first, as ``(score, model, reference, guess)``; and whether
    the screening ran to its end (False: the deadline cut it)."""

    candidates: list[tuple]
    complete: bool


@dataclass(frozen=True)
class NLPSettings:
    """Knobs of the ``nlp`` planner (defaults are the ones the docs' measurements use)."""

    solver: str = "ipopt"
    encoding: str = "smooth"
    k: float = 10.0
    margin: float = 0.1
    robustness_weight: float = 100.0
    reference_weight: float = 1.0
    min_std: float = 0.1
    input_weight: float = 1e-3  # on every input
    rate_weight: float = 1e-1  # on every input's change per step
    screen_budget: int = 32
    solve_budget: int = 3
    max_shift: int = 30
    skips: bool = False
    seed: int = 0
    search: str = "timing"  # or "sampling": Problem.solve's generic global search instead
    fail_safe_speed: bool = False  # occluded sensor: keep a stop no hidden agent can reach (opt-in)
    fail_safe_weight: float = 1e4  # of the excess over that speed, per m/s and step
    compiled: str = "auto"  # the NLP's compiled library: auto (if cached) / yes / no

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ProblemError(f"unknown solver {self.solver!r}; choose one of {SOLVERS}")
        if self.encoding not in ENCODINGS:
            raise ProblemError(f"unknown encoding {self.encoding!r}; choose one of {ENCODINGS}")
        if self.search not in SEARCHES:
            raise ProblemError(f"unknown search {self.search!r}; choose one of {SEARCHES}")
        if self.screen_budget < 1 or self.solve_budget < 1 or self.max_shift < 0:
            raise ProblemError("screen_budget and solve_budget must be >= 1, max_shift >= 0")
        check_mode(self.compiled)
        if not self.fail_safe_weight >= 0:  # NaN fails too
            raise ProblemError(f"fail_safe_weight must be >= 0, got {self.fail_safe_weight!r}")


class NLPPlanner:
    """The project's planner; see the module docstring."""

    name = "nlp"

    def __init__(self, scenario, model: HSMM, settings: NLPSettings | None = None) -> None:
        self.scenario = scenario
        self.model = model
        self.settings = settings or NLPSettings()
        s = self.settings
        self.n = scenario.n_samples
        self.dt = scenario.dt
        self.vehicle = vehicle = scenario.ego.vehicle
        self.formula = scenario.formula()
        self.nominal = soft_reference(model, self.n, scenario.ego.start, s.min_std)
        zero_signals = {name: np.zeros(self.n) for name in scenario.signal_names()}
        self.fail_safe = fail_safe_speed(scenario) if s.fail_safe_speed else None
        limits, known = None, {k: v for k, v in zero_signals.items() if k in self.formula.signals}
        self.speed_limit: ArcLengthLimit | None = None
        if self.fail_safe is not None:  # along the path: as far as the car can drive
            reach = self.fail_safe.v_max * (self.n - 1) * self.dt + 1.0
            self.speed_limit = ArcLengthLimit(SPEED_LIMIT, LIMIT_SPACING, reach)
            limits = {vehicle.dynamics.input_names[0]: self.speed_limit}
            known |= self._no_limit()
        self.problem = Problem(
            vehicle.dynamics,
            self.formula,
            scenario.ego.start,
            self.n - 1,
            u_bounds=vehicle.u_bounds,
            du_bounds=vehicle.du_bounds,
            R=np.full(vehicle.nu, s.input_weight),
            S=np.full(vehicle.nu, s.rate_weight),
            reference=self.nominal,
            reference_weight=s.reference_weight,
            signals=known,
            robustness_weight=s.robustness_weight,
            margin=s.margin,
            k=s.k,
            features=vehicle.features_casadi,
            outputs=vehicle.disc_outputs(),
            input_limits=limits,
            limit_weight=s.fail_safe_weight,
            solver_options=_SOLVER_OPTIONS.get(s.solver),
            warm_solver_options=_WARM_OPTIONS.get(s.solver),
            cold_solver_options=_COLD_OPTIONS.get(s.solver),
            compiled=s.compiled,
        )
        self.problem.prepare(s.solver, s.encoding)
        self._previous: Solution | None = None
        self._timing: HSMM = model  # the timing the previous plan followed
        self._used_reference = self.nominal  # and the reference it tracked
        self._resume: HSMM | None = None  # a budget-cut first search's best timing, to go on from
        self._tail = 0.0  # seconds from the deadline to the plan's return after a stop (measured)
        self._suggestion_s = 0.0  # seconds of one Bayesian suggestion and its scoring (measured)
        # the robustness a full search ended at when it satisfied the spec but not the margin
        self._search_ceiling: float | None = None
        self._unoptimised: np.ndarray | None = None
        self._warm_up(zero_signals)

    def _warm_up(self, signals: dict[str, np.ndarray]) -> None:
        """One screening of the start with ``signals``, thrown away, so that the first plan
        pays none of the one-time set-up on its path (finding the BLAS thread pools, scikit-learn's
        and the batch scorer's first calls: 30 - 40 ms of valet-a's first plan, measured)."""
        start = self.scenario.ego.start[None]
        request = PlanRequest(0, start, np.zeros((0, self.vehicle.nu)), signals)
        self._screen(request, self._signals(request))

    # ------------------------------------------------------------------ helpers
    def _signals(self, request: PlanRequest) -> dict[str, np.ndarray]:
        names = [n for n in self.problem.signal_names if n in self.formula.signals]
        signals = {name: np.asarray(request.signals[name]) for name in names}
        if self.speed_limit is not None:  # each solve reads it along its start point's path
            signals |= self._no_limit()
        return signals

    def _no_limit(self) -> dict[str, np.ndarray]:
        """The fail-safe limit's parameters before any path is read: ``v_max`` everywhere."""
        start = np.tile(self.scenario.ego.start[:3], (self.n, 1))
        top = np.full(self.speed_limit.n_coefficients, self.fail_safe.v_max)
        return self.speed_limit.signals(start[:, :2], start[:, 2], top)

    def _limit_along(
        self, x: np.ndarray, request: PlanRequest, lowest: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """The fail-safe limit's spline coefficients read along the path of states ``x`` (at
        most ``lowest``, what earlier rounds read), ``x`` slowed to that limit, and the
        parameters with each sample's window where the slowed states are (a plan that keeps
        the limit is there, and the windows reach only a few metres either side)."""
        coefficients = self.speed_limit.coefficients(x[:, :2], x[:, 2], self.fail_safe)
        if lowest is not None:
            coefficients = np.minimum(coefficients, lowest)
        slowed = self._slowed(x, coefficients, request)
        along = self.speed_limit.signals(slowed[:, :2], slowed[:, 2], coefficients)
        return coefficients, slowed, along

    def _reference(self, model: HSMM, request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
        """The model's reference for the remaining task, conditioned on the current pose."""
        return self._references([model], request)[0]

    def _references(self, models: list[HSMM], request: PlanRequest) -> list[tuple]:
        """:meth:`_reference` of each of ``models``, reproduced in one pass."""
        if request.step == 0 and all(model is self.model for model in models):
            return [self.nominal] * len(models)
        futures = soft_references(
            models, self.n - request.step, request.x_now, self.settings.min_std
        )
        past_means, past_prec = self.nominal[0][: request.step], self.nominal[1][: request.step]
        return [
            (np.vstack([past_means, means]), np.concatenate([past_prec, prec]))
            for means, prec in futures
        ]

    def _guess(self, reference, request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
        s = request.step
        future = smooth_path(reference[0][s:], request.x_now)
        return self._guess_along(np.vstack([request.x_history[:-1], future]), request)

    def _solve(
        self,
        request: PlanRequest,
        signals,
        reference,
        deadline: float,
        guess=None,
        warm=None,
        strategy="local",
    ) -> Solution:
        """One NLP solve; with a fail-safe speed, the speed limit is read along the start
        point's path (a spline of arc length: a slower plan meets the same limit at the same
        place; a cold start begins from the guess slowed to it), and the solve is repeated
        while the result keeps more than ``FAIL_SAFE_TOL`` above the limit at its own poses
        (its path or headings differ from the start point's): each round reads the limit
        along the last result too (the lowest of every read kept) and starts from that result
        slowed to it, until a round no longer lowers the excess."""
        if self.fail_safe is None:
            return self._solve_once(request, signals, reference, deadline, guess, warm, strategy)
        poses = warm.x if warm is not None else None if guess is None else guess[0]
        signals, lowest = dict(signals), None
        if poses is not None:
            lowest, slowed, along = self._limit_along(poses, request)
            if warm is None and guess is not None:  # a cold start: from the slowed guess
                guess = self._guess_along(slowed, request)
            signals |= along
        best = None  # (kept, -excess, rank) of the best round so far, and its solution
        for _ in range(FAIL_SAFE_ROUNDS):
            sol = self._solve_once(request, signals, reference, deadline, guess, warm, strategy)
            excess = self._fail_safe_excess(sol.x, sol.u, request.step)
            score = (excess <= FAIL_SAFE_TOL, -excess, self.problem.rank(sol))
            # done when kept, out of time, or when a round no longer lowers the excess (a car
            # already faster than the limit ahead can brake only so hard)
            stalled = best is not None and excess > -best[0][1] - FAIL_SAFE_TOL / 2
            if best is None or score > best[0]:
                best = (score, sol)
            shortest = self.problem.shortest_solve_s(self.settings.solver, self.settings.encoding)
            if excess <= FAIL_SAFE_TOL or stalled or time.perf_counter() + shortest >= deadline:
                break  # (no round that cannot finish an iteration and its judging in time)
            lowest, slowed, along = self._limit_along(sol.x, request, lowest)  # of every round
            signals |= along
            # the next round starts cold from the result slowed to the new limit (near it,
            # with small slacks; a warm start from the result itself took 2x the iterations
            # on occluded variant 16's first plan: 210 against 91)
            guess, warm, strategy = self._guess_along(slowed, request), None, "local"
        return best[1]  # a plan that keeps the limit, else the one closest to it

    def _guess_along(self, poses: np.ndarray, request: PlanRequest):
        """An initial guess: ``poses`` and inputs along them (the executed ones kept)."""
        inputs = self.vehicle.inputs_along(poses)
        inputs[: request.step] = request.u_history
        return poses, inputs

    def _slowed(self, x: np.ndarray, coefficients: np.ndarray, request: PlanRequest):
        """The states ``x`` driven along their own path no faster than the spline limit of
        ``coefficients`` (the executed history kept)."""
        step = request.step
        whole = arc_length(x[:, :2])
        along = whole.copy()
        for k in range(step, len(x) - 1):
            top = self.speed_limit.values(coefficients, along[k]) * self.dt
            along[k + 1] = min(along[k] + min(whole[k + 1] - whole[k], top), whole[-1])
        columns = x.copy()
        columns[:, 2] = np.unwrap(x[:, 2])
        poses = np.column_stack([np.interp(along, whole, c) for c in columns.T])
        poses[: step + 1] = x[: step + 1]
        return poses

    def _fail_safe_excess(self, x: np.ndarray, u: np.ndarray, step: int) -> float | None:
        """How far the plan's speed exceeds the fail-safe speed at its own poses, from the
        current step on (m/s; None without a fail-safe speed)."""
        if self.fail_safe is None:
            return None
        excess = u[step:, 0] - self.fail_safe(x[step:-1, 0], x[step:-1, 1], x[step:-1, 2])
        return float(max(excess.max(initial=0.0), 0.0))

    def _solve_once(
        self, request: PlanRequest, signals, reference, deadline: float, guess, warm, strategy
    ) -> Solution:
        fixed = {}
        if request.step:
            fixed = {
                "fixed_steps": request.step,
                "fixed_x": request.x_history,
                "fixed_u": request.u_history,
            }
        limit = None if np.isinf(deadline) else max(deadline - time.perf_counter(), 1e-3)
        return self.problem.solve(
            solver=self.settings.solver,
            encoding=self.settings.encoding,
            signals=signals,
            reference=reference,
            u_prev=request.u_prev,
            initial_guess=guess,
            warm_start=warm,
            strategy=strategy,
            time_limit=limit,
            seed=self.settings.seed + request.step,
            **fixed,
        )

    def _exact(self, x: np.ndarray, u: np.ndarray, signals) -> float:
        values = dict(signals) | self.problem.trajectory_signals(x, u)
        return float(exact_robustness(self.formula, values, dt=self.dt))

    # ------------------------------------------------------------------ planning
    def unoptimised_trajectory(self) -> np.ndarray:
        """The plain HSMM reproduction from the start (iLQR-tracked), for before / after plots."""
        if self._unoptimised is None:
            x, _ = reproduce(
                self.model,
                self.vehicle,
                self.scenario.ego.start,
                self.n,
                min_std=self.settings.min_std,
            )
            self._unoptimised = x
        return self._unoptimised

    def initial_candidate(self, request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
        """The plan before this step's optimisation: the previous plan with the executed
        history, else a path along the nominal HSMM reference."""
        if self._previous is None:
            return self._guess(self._reference(self.model, request), request)
        x, u = self._previous.x.copy(), self._previous.u.copy()
        x[: request.step + 1], u[: request.step] = request.x_history, request.u_history
        return x, u

    def plan(self, request: PlanRequest) -> Plan:
        """The most robust verified plan found within the request's budget (a hard wall-clock
        limit: every screening step and NLP solve stops at it)."""
        start = time.perf_counter()
        deadline = np.inf
        if request.budget_s is not None:  # keep room for the plan's own work after a stop
            reserve = min(max(0.02 * request.budget_s, self._tail), 0.5 * request.budget_s)
            deadline = start + request.budget_s - reserve
        margin = self.settings.margin - 1e-6
        signals = self._signals(request)
        x_init, u_init = self.initial_candidate(request)
        initial_robustness = self._exact(x_init, u_init, signals)
        best, timing, solves, screened = None, self._timing, 0, 0
        used = self._used_reference
        if self._previous is not None:  # the receding-horizon fast path: same reference, warm
            best = self._solve(request, signals, used, deadline, warm=self._previous)
            solves = 1
        elif self._resume is not None:  # the last search was cut before any NLP: go on from it
            timing, self._resume = self._resume, None
            used = self._reference(timing, request)
            guess = self._guess(used, request)
            best = self._solve(request, signals, used, deadline, guess=guess)
            solves = 1
        # search when there is no plan yet, when the warm plan is unsafe, or when it merely
        # misses the margin, the step's time budget is not spent and the warm plan is below
        # what the last full search ended at (when that search missed the margin); a solve
        # that the budget stopped goes on (warm) next step instead
        fallback = (initial_robustness, None, x_init, u_init)  # if no NLP solve fits the budget
        if (best is None or not best.timed_out) and (
            best is None
            or best.robustness <= 0
            or (
                best.robustness < margin
                and (self._search_ceiling is None or best.robustness < self._search_ceiling - 1e-3)
                and time.perf_counter() < deadline
            )
        ):
            candidates, complete = [], False  # complete: the search ran to its end
            if self.settings.search == "timing":
                candidates, complete = self._screen(request, signals, deadline)
            elif time.perf_counter() < deadline:  # Problem.solve's generic search
                complete = True
                reference = self._reference(self.model, request)
                guess = self._guess(reference, request)
                sol = self._solve(
                    request, signals, reference, deadline, guess=guess, strategy="auto"
                )
                solves += 1
                if best is None or self.problem.rank(sol) > self.problem.rank(best):
                    best, timing, used = sol, self.model, reference
            screened = len(candidates)
            if candidates and candidates[0][0] > fallback[0]:
                score, model, _, (x, u) = candidates[0]
                fallback = (score, model, x, u)
            for _, model, reference, guess in candidates[: self.settings.solve_budget]:
                shortest = self.problem.shortest_solve_s(
                    self.settings.solver, self.settings.encoding
                )
                if time.perf_counter() + shortest >= deadline:
                    complete = False  # no time left for an iteration and judging its result
                    break
                sol = self._solve(request, signals, reference, deadline, guess=guess)
                solves += 1
                if best is None or self.problem.rank(sol) > self.problem.rank(best):
                    best, timing, used = sol, model, reference
                if best.robustness >= margin:
                    break
            if best is not None and complete and time.perf_counter() < deadline:
                self._search_ceiling = best.robustness if 0 < best.robustness < margin else None
        if best is None:  # the budget ran out before any NLP solve: the best screened path
            self._resume = fallback[1]
            return self._unsolved(start, deadline, fallback, initial_robustness, screened)
        self._previous, self._timing, self._used_reference = best, timing, used
        return self._finish(
            start,
            deadline,
            x=best.x,
            u=best.u,
            initial_robustness=initial_robustness,
            robustness=best.robustness,
            status=best.status,
            success=best.success,
            evaluations=solves,
            timed_out=best.timed_out or time.perf_counter() >= deadline,
            info={
                "encoding": best.encoding,
                "solver": best.solver,
                "encoded_robustness": best.encoded_robustness,
                "iterations": best.iterations,
                "tracking_cost": best.tracking_cost,
                "nlp_solves": solves,
                "timing_candidates_screened": screened,
                "duration_shifts": self._shifts(timing),
                "fail_safe_excess": self._fail_safe_excess(best.x, best.u, request.step),
            },
        )

    def _finish(self, start: float, deadline: float, **fields) -> Plan:
        """The plan of ``fields`` with its planning time; a plan stopped at the ``deadline``
        updates the measured tail (deadline to return: what runs after the last stop; the NLP
        solve itself returns by the deadline), which the next deadline keeps in reserve."""
        now = time.perf_counter()
        if fields["timed_out"] and np.isfinite(deadline):
            self._tail = decayed_max(self._tail, now - deadline)
        return Plan(planning_time=now - start, **fields)

    def _shifts(self, timing: HSMM | None) -> list[float]:
        """Per-state duration-mean shifts of ``timing`` from the learned model (``None``: 0)."""
        if timing is None:
            return [0.0] * self.model.n_states
        return (timing.duration_means_ - self.model.duration_means_).tolist()

    def _unsolved(
        self,
        start: float,
        deadline: float,
        fallback: tuple[float, HSMM | None, np.ndarray, np.ndarray],
        initial_robustness: float,
        screened: int,
    ) -> Plan:
        """The plan when the budget left no NLP solve: the best candidate path seen (the
        receding loop verifies it like any plan; it is rarely dynamically exact)."""
        score, model, x, u = fallback
        return self._finish(
            start,
            deadline,
            x=x,
            u=u,
            initial_robustness=initial_robustness,
            robustness=score,
            status="time limit reached before an NLP solve (best screened path)",
            success=False,
            evaluations=0,
            timed_out=True,
            info={
                "nlp_solves": 0,
                "timing_candidates_screened": screened,
                "duration_shifts": self._shifts(model),
            },
        )

    def _screen(self, request: PlanRequest, signals, deadline: float = np.inf) -> Screening:
        """Rank HSMM timings by the exact robustness of a path along their reference.

        Each candidate costs a reproduction and a share of one vectorised robustness pass
        (milliseconds), so many timings are screened before any NLP is solved: the nominal
        and current timings and structured "wait longer in state j" probes (scored together),
        then Bayesian optimisation (bayes_opt with a sampled UCB) over per-state integer
        duration shifts (and skips, if enabled). Stops at ``deadline`` (the result says so).
        """
        s = self.settings
        k = self.model.n_states
        bounds = {f"shift_{i}": (-s.max_shift, s.max_shift, int) for i in range(k)}
        if s.skips:
            bounds |= {f"skip_{i}": (0, 1, int) for i in range(1, k - 1)}
        current = np.round(self._timing.duration_means_ - self.model.duration_means_)
        probes = [dict.fromkeys(bounds, 0), {f"shift_{i}": int(v) for i, v in enumerate(current)}]
        for j in range(k):
            for delay in (s.max_shift // 3, 2 * s.max_shift // 3, s.max_shift):
                probes.append({f"shift_{i}": delay if i == j else 0 for i in range(k)})
        budget = max(s.screen_budget, 1)
        seen: set[tuple] = set()

        def key_of(params: dict) -> tuple:
            return tuple(params[name] for name in bounds)

        def timing(params: dict) -> tuple | None:
            params = dict.fromkeys(bounds, 0) | {key: round(v) for key, v in params.items()}
            key = key_of(params)
            if key in seen:
                return None
            seen.add(key)
            shifts = [params[f"shift_{i}"] for i in range(k)]
            skip = [i for i in range(1, k - 1) if params.get(f"skip_{i}", 0)]
            return params, self.model.with_timing(duration_shifts=shifts, skip=skip or None)

        def candidates(timings: list[tuple]) -> list[tuple]:
            """The timings' references (reproduced in one pass) and guesses."""
            references = self._references([model for _, model in timings], request)
            return [
                (params, model, reference, self._guess(reference, request))
                for (params, model), reference in zip(timings, references, strict=True)
            ]

        # the probes, reproduced and scored in batches that end before the deadline: one batch
        # without one, else one probe (to time it), then as many as the last batch's time per
        # probe says fit (a batch's time per probe falls with its size)
        timings = [found for found in map(timing, probes[:budget]) if found is not None]
        complete = True
        fixed: list[tuple] = []
        ranked: list[tuple] = []
        size, per_probe = 1, None
        while len(fixed) < len(timings):
            start = time.perf_counter()
            if not np.isfinite(deadline):
                size = len(timings)
            elif per_probe is not None:
                size = int((deadline - start) / per_probe)
            if size < 1 or start >= deadline:
                complete = False
                break
            batch = candidates(timings[len(fixed) : len(fixed) + size])
            xs = np.stack([c[3][0] for c in batch])
            us = np.stack([c[3][1] for c in batch])
            scores = self.problem.robustness_of(xs, us, signals)
            ranked += [(float(v), *c[1:]) for v, c in zip(scores, batch, strict=True)]
            fixed += batch
            per_probe = (time.perf_counter() - start) / len(batch)
        seen.difference_update(key_of(params) for params, _ in timings[len(fixed) :])
        optimizer = make_optimizer(bounds, s.seed + request.step, gp_restarts=0)
        for score, c in zip(ranked, fixed, strict=True):
            register(optimizer, c[0], score[0])
        clock = _Steps(deadline, self._suggestion_s)
        for _ in range(len(probes[:budget]), budget):
            if clock.late():
                complete = False
                break
            found = timing(optimizer.suggest())
            if found is None:
                continue
            params, model, reference, guess = candidates([found])[0]
            score = self._exact(guess[0], guess[1], signals)
            register(optimizer, params, score)
            ranked.append((score, model, reference, guess))
        self._suggestion_s = clock.step
        ranked.sort(key=lambda c: -c[0])
        return Screening(ranked, complete)


class _Steps:
    """Stops a loop before a step that would end past ``deadline``: a step is predicted to
    take as long as the longest one so far (halved at every step, so one slow step does not
    stop the loop for good)."""

    def __init__(self, deadline: float, step: float = 0.0) -> None:
        """``step``: the first step's predicted duration (e.g. measured in an earlier loop)."""
        self.deadline = deadline
        self._last: float | None = None
        self.step = step

    def late(self) -> bool:
        """Called before each step: the next one would end past the deadline."""
        now = time.perf_counter()
        if self._last is not None:
            self.step = decayed_max(self.step, now - self._last)
        self._last = now
        return now + self.step >= self.deadline


ENTRY = PlannerEntry("nlp", NLPSettings, uses_solver=True, factory=NLPPlanner)
