"""Planner ``paper``: the method of the paper (Sec. 2.1 and 3), kept as the baseline.

Bayesian optimisation over delta = {state means mu_i (an (x, y) translation per HSMM state),
duration means mu_i^S (an integer shift in steps), transitions a_im (state skips)}. Each
evaluation modifies the HSMM, reproduces the remaining task from the current pose with iLQR
(as ``mpc_stl.references.reproduce`` does, with a capped iteration count) and scores it by the nu-robustness (Varnai & Dimarogonas
2020, ``nu = 5``) of the whole-task spec on executed history + reproduction. The search starts
from the unmodified model (so the result is never worse than the plain reproduction) and a few
random modifications of delta ("we initially modify the parameters delta_1 randomly"), then
follows the GP's upper confidence bound until the budget of reproductions is spent, the reward
reaches the target, or the request's time budget runs out. The time budget is a wall: a new
reproduction starts only when one more of the mean length so far still fits, and one that runs
past the budget anyway is abandoned at its next iLQR iteration (``tracking.DeadlinePassed``),
so a plan is late by at most one iLQR iteration (milliseconds) or by the unmodified
reproduction, which every plan makes first.

Every reproduction is executable as planned: the iLQR enforces the ego's input bounds and its
rate limits from the last executed input (``tracking.track(du_bounds=...)``, the previous input
as augmented state), and the states are the vehicle model's rollout of those inputs (with
``rate_limits = False``, the earlier tracker, the inputs of an iLQR without rate limits are
clipped afterwards as ``World.step`` does). The plan is therefore exactly what the vehicle drives, and its ``robustness`` is the exact space robustness
of that rollout (the reward is only the search's objective, reported in ``info``).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from hsmm import HSMM
from mpc_stl.bayesopt import make_optimizer, register
from mpc_stl.errors import ProblemError
from mpc_stl.planners.base import Plan, PlanRequest
from mpc_stl.planners.registry import PlannerEntry
from mpc_stl.references import reproduce
from mpc_stl.stl.semantics import robustness as stl_robustness
from mpc_stl.tracking import DeadlinePassed
from mpc_stl.world import ego_signals

_TIME_SPENT = "time budget spent"


@dataclass(frozen=True)
class PaperSettings:
    """Knobs of the ``paper`` planner.

    ``budget``: reproductions per plan, the unmodified one and the ``initial_points`` random
    ones included (about 0.3 s each on the built-in scenarios, see docs/planners.md).
    ``skips``: also search state skips (the paper's transitions a_im); measured to make the
    search worse at this budget on valet-a / valet-b, hence off by default.
    ``target``: stop once the reward reaches it (``None``: spend the whole budget).
    ``input_weight``: iLQR's input cost; small weights give jerky inputs that the rate limits
    then distort. ``track_iterations`` / ``track_tol``: iLQR's cap and relative tolerance
    (modified models can take 100 iterations to meet 1e-6 for a cost change in the 5th digit).
    ``acquisition_samples``: random points on which the acquisition is maximised.
    ``rate_limits``: the iLQR enforces the input-rate limits (``False``: it ignores them and
    the reproduction is rate-limited afterwards, as before issue 16).
    """

    budget: int = 40
    initial_points: int = 5
    max_translation: float = 1.0  # m, per state and axis
    max_shift: int = 10  # steps, per state
    skips: bool = False  # the paper's a_im; off by default, see docs/planners.md
    target: float | None = 0.1
    nu: float = 5.0
    input_weight: float = 10.0
    min_std: float = 0.1
    track_iterations: int = 30
    track_tol: float = 1e-4
    acquisition_samples: int = 2000
    rate_limits: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        problems = []
        if not _is_int(self.budget) or self.budget < 1:
            problems.append(f"budget must be an integer >= 1, got {self.budget!r}")
        if not _is_int(self.initial_points) or self.initial_points < 0:
            problems.append(f"initial_points must be an integer >= 0, got {self.initial_points!r}")
        if not _is_int(self.max_shift) or self.max_shift < 0:
            problems.append(f"max_shift must be an integer >= 0 (steps), got {self.max_shift!r}")
        if not _finite(self.max_translation) or self.max_translation < 0:
            problems.append(f"max_translation must be >= 0 m, got {self.max_translation!r}")
        if not _is_int(self.track_iterations) or self.track_iterations < 1:
            problems.append(
                f"track_iterations must be an integer >= 1, got {self.track_iterations!r}"
            )
        for name in ("nu", "input_weight", "min_std", "track_tol"):
            if not _finite(getattr(self, name)) or getattr(self, name) <= 0:
                problems.append(f"{name} must be a positive number, got {getattr(self, name)!r}")
        if self.target is not None and not _finite(self.target):
            problems.append(f"target must be a number or None, got {self.target!r}")
        if not _is_int(self.acquisition_samples) or self.acquisition_samples < 1:
            problems.append(
                f"acquisition_samples must be an integer >= 1, got {self.acquisition_samples!r}"
            )
        if not isinstance(self.rate_limits, bool):
            problems.append(f"rate_limits must be true or false, got {self.rate_limits!r}")
        if not problems and self.max_translation == 0 and self.max_shift == 0 and not self.skips:
            problems.append("nothing to optimise: max_translation = 0, max_shift = 0, skips off")
        if problems:
            raise ProblemError("PaperSettings: " + "; ".join(problems))


def _is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _finite(value) -> bool:
    return isinstance(value, int | float | np.number) and bool(np.isfinite(value))


@dataclass(frozen=True)
class _Candidate:
    """One evaluated reproduction over the whole task (history included)."""

    x: np.ndarray  # (n_samples, nx)
    u: np.ndarray  # (n_samples - 1, nu)
    reward: float  # varnai robustness
    robustness: float  # exact space robustness
    delta: dict

    @property
    def score(self) -> tuple[float, float]:
        return (self.reward, self.robustness)


class PaperPlanner:
    """The paper's method; see the module docstring."""

    name = "paper"

    def __init__(self, scenario, model: HSMM, settings: PaperSettings | None = None) -> None:
        means = getattr(model, "means_", None)
        if means is None or means.shape[1] != 4:
            raise ProblemError(
                "the paper planner needs an HSMM fitted on pose features (x, y, cos, sin), "
                "e.g. mpc_stl.references.fit_demonstrations"
            )
        self.scenario = scenario
        self.model = model
        self.settings = settings or PaperSettings()
        self.n = scenario.n_samples
        self.dt = scenario.dt
        self.vehicle = scenario.ego.vehicle
        self.formula = scenario.formula()
        self._unoptimised: np.ndarray | None = None

    # ------------------------------------------------------------------ public
    def unoptimised_trajectory(self) -> np.ndarray:
        """``(n_samples, nx)``: the plain reproduction from the start (the "before" figure)."""
        if self._unoptimised is None:
            start = PlanRequest(
                0, self.scenario.ego.start[None, :], np.zeros((0, self.vehicle.nu)), {}
            )
            self._unoptimised = self._rollout(self.model, start)[0]
        return self._unoptimised.copy()

    def plan(self, request: PlanRequest) -> Plan:
        started = time.perf_counter()
        self._check(request)
        nominal = self._evaluate(self.model, request, {})
        bounds = self._bounds(request)
        if bounds:
            best, evaluations, status, timed_out = self._search(request, nominal, bounds, started)
        else:
            best, evaluations, status, timed_out = nominal, 1, "nothing to optimise", False
        return Plan(
            x=best.x,
            u=best.u,
            initial_robustness=nominal.robustness,
            robustness=best.robustness,
            planning_time=time.perf_counter() - started,
            status=status,
            success=True,  # every reproduction is a plan the vehicle can drive
            evaluations=evaluations,
            timed_out=timed_out,
            info={
                "reward": best.reward,
                "reward_semantics": "varnai",
                "nu": self.settings.nu,
                "initial_reward": nominal.reward,
                "delta": self._readable(best.delta),
            },
        )

    def _search(
        self, request: PlanRequest, nominal: _Candidate, bounds: dict, started: float
    ) -> tuple[_Candidate, int, str, bool]:
        """Bayesian optimisation of delta from the unmodified model and random modifications;
        the best candidate, the evaluations, why it stopped, and whether the time budget did."""
        s = self.settings
        best, evaluations = nominal, 1
        deadline = math.inf if request.budget_s is None else started + request.budget_s
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            optimizer = make_optimizer(bounds, s.seed + request.step, s.acquisition_samples)
            register(optimizer, dict.fromkeys(bounds, 0.0), nominal.reward)
            queue = optimizer.random_sample(s.initial_points)
            while (status := self._stop(best, evaluations)) is None:
                if self._late(evaluations, request, started):
                    return best, evaluations, _TIME_SPENT, True
                params = queue.pop(0) if queue else optimizer.suggest()
                try:
                    candidate = self._evaluate(self._modified(params), request, params, deadline)
                except DeadlinePassed:  # abandoned: its plan would be late
                    return best, evaluations, _TIME_SPENT, True
                evaluations += 1
                register(optimizer, params, candidate.reward)
                if candidate.score > best.score:
                    best = candidate
        return best, evaluations, status, False

    def _stop(self, best: _Candidate, evaluations: int) -> str | None:
        """Why the search ends now by its target or its evaluation budget, or ``None``."""
        s = self.settings
        if s.target is not None and best.reward >= s.target:
            return "target reached"
        if evaluations >= s.budget:
            return "evaluation budget spent"
        return None

    def _late(self, evaluations: int, request: PlanRequest, started: float) -> bool:
        """Whether one more evaluation, at the mean time per evaluation so far, would pass the
        request's time budget."""
        if request.budget_s is None:
            return False
        return (time.perf_counter() - started) * (1 + 1 / evaluations) > request.budget_s

    # ------------------------------------------------------------------ helpers
    def _check(self, request: PlanRequest) -> None:
        step = request.step
        if not _is_int(step) or not 0 <= step <= self.n - 2:
            raise ProblemError(f"PlanRequest.step must be in 0..{self.n - 2}, got {step!r}")
        xh, uh = np.asarray(request.x_history), np.asarray(request.u_history)
        nx, nu = self.vehicle.nx, self.vehicle.nu
        if xh.shape != (step + 1, nx) or uh.shape != (step, nu):
            raise ProblemError(
                f"PlanRequest at step {step}: x_history must be ({step + 1}, {nx}) and "
                f"u_history ({step}, {nu}), got {xh.shape} and {uh.shape}"
            )
        if not (np.isfinite(xh).all() and np.isfinite(uh).all()):
            raise ProblemError(f"PlanRequest at step {step}: the history is not finite")

    def _active_states(self, request: PlanRequest) -> np.ndarray:
        """The states the remaining task can visit: from the current one on (left-to-right)."""
        k = self.model.n_states
        if not self.model.left_to_right:
            return np.arange(k)
        current = self.model.state_sequence(1, start=self.vehicle.features(request.x_now))[0]
        return np.arange(current, k)

    def _bounds(self, request: PlanRequest) -> dict[str, tuple]:
        s = self.settings
        active = self._active_states(request)
        bounds: dict[str, tuple] = {}
        for i in active:
            if s.max_translation > 0:
                bounds[f"dx_{i}"] = (-s.max_translation, s.max_translation)
                bounds[f"dy_{i}"] = (-s.max_translation, s.max_translation)
            if s.max_shift > 0:
                bounds[f"shift_{i}"] = (-s.max_shift, s.max_shift, int)
            if s.skips and i not in (active[0], self.model.n_states - 1):
                bounds[f"skip_{i}"] = (0, 1, int)
        return bounds

    def _modified(self, params: dict) -> HSMM:
        """The HSMM with delta applied: translated means, shifted durations, skipped states."""
        k = self.model.n_states
        means = np.array(self.model.means_)
        shifts = np.zeros(k)
        skip = []
        for i in range(k):
            means[i, 0] += params.get(f"dx_{i}", 0.0)
            means[i, 1] += params.get(f"dy_{i}", 0.0)
            shifts[i] = round(params.get(f"shift_{i}", 0))
            if round(params.get(f"skip_{i}", 0)):
                skip.append(i)
        return self.model.with_means(means).with_timing(duration_shifts=shifts, skip=skip or None)

    def _rollout(
        self, model: HSMM, request: PlanRequest, deadline: float = math.inf
    ) -> tuple[np.ndarray, np.ndarray]:
        """Whole-task ``(x, u)``: the history, then the model's reproduction from the current
        pose (``references.reproduce`` with a capped iLQR) with its inputs passed through the
        rate limits and rolled out. Raises ``DeadlinePassed`` after ``deadline``."""
        s = self.settings
        x_future, u = reproduce(
            model,
            self.vehicle,
            request.x_now,
            self.n - request.step,
            u_prev=request.u_prev,
            min_std=s.min_std,
            input_weight=s.input_weight,
            n_iter=s.track_iterations,
            tol=s.track_tol,
            rate_limits=s.rate_limits,
            deadline=deadline,
        )
        return np.vstack([request.x_history[:-1], x_future]), np.vstack([request.u_history, u])

    def _evaluate(
        self, model: HSMM, request: PlanRequest, delta: dict, deadline: float = math.inf
    ) -> _Candidate:
        x, u = self._rollout(model, request, deadline)
        trajectory = np.hstack([x, np.vstack([u, u[-1:]])])
        values = dict(request.signals) | ego_signals(trajectory, self.scenario.ego)
        return _Candidate(
            x=x,
            u=u,
            reward=float(
                stl_robustness(
                    self.formula, values, self.dt, semantics="varnai", nu=self.settings.nu
                )
            ),
            robustness=float(stl_robustness(self.formula, values, self.dt)),
            delta=dict(delta),
        )

    def _readable(self, delta: dict) -> dict:
        """delta as ``translations {state: (dx, dy)}``, ``duration_shifts {state: steps}``,
        ``skipped [states]`` (only the modified entries)."""
        k = self.model.n_states
        translations = {
            i: (float(delta.get(f"dx_{i}", 0.0)), float(delta.get(f"dy_{i}", 0.0)))
            for i in range(k)
            if f"dx_{i}" in delta
        }
        shifts = {i: round(delta[f"shift_{i}"]) for i in range(k) if f"shift_{i}" in delta}
        skipped = [i for i in range(k) if round(delta.get(f"skip_{i}", 0))]
        return {
            "translations": translations,
            "duration_shifts": {i: d for i, d in shifts.items() if d},
            "skipped": skipped,
        }


ENTRY = PlannerEntry("paper", PaperSettings, uses_solver=False, factory=PaperPlanner)
