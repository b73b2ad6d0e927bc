"""Receding-horizon runs: plan, execute a segment in the world, perceive, replan.

Modes
- ``cycles`` (the paper's continuous multi-cycle planning): the task is cut into M equal
  cycles; the plan for cycle m+1 is made with what is perceived at the end of cycle m and must
  take less than a cycle's duration (overruns are logged, not hidden).
- ``periodic``: replan every ``period`` seconds with the latest perception (budget = period).
- ``single`` (the paper's single-cycle planning, Sec. 3 and 4): one plan at t = 0 with full
  observation (the obstacles' true motion, ``World.true_signals``), no wall-clock budget (it is
  made before the vehicle moves), executed open loop: the plan runs whatever its verification
  says (recorded in the row), only a plan with no finite trajectory is replaced by the brake.

Budgets (``RunSettings.budget``): ``cycle`` gives each plan its step's duration; ``paper`` gives
the plans of a 4-cycle run the paper's Table 1 timing, ``PAPER_BUDGETS_S``; ``budget_scale``
multiplies either (``4``: the study's "4x its budget").

Planning is simulated as instantaneous in world time; its measured wall time is what the table
reports against the budget (the step's actual duration).

Fallback policy. A planner never leaves the vehicle without controls, and a plan is executed
only when the loop has verified it itself (``verify``): its inputs, passed through the ego's
limits from the last executed input and rolled out by the world's model, stay within
``RunSettings.feasibility_tol_m`` of the planned positions (dynamically feasible), and the exact
whole-task robustness of executed history + that rollout under this step's perception exceeds
``RunSettings.accept_threshold``. Otherwise the plan being executed is kept when it still passes
the same robustness check on the new perception, else the vehicle brakes to a stop as fast as
the limits allow. Each row records what was executed (``fallback``: ``None``, ``"kept
previous plan"`` or ``"brake"``) with its robustness, and the rejected plan separately
(``rejected``: why, its verification and trajectory). Decisions rest on this verification
only, never on the planner's status text or its own robustness claim.

Runtime monitor (``RunSettings.monitor``, on by default; docs/safety.md). At every simulation
step between planned ones the loop re-checks the plan it executes on the latest perception and
prediction: the clearance of its disc centres to the predicted obstacle boxes over the next
``monitor_horizon`` seconds (numpy, every step) and, whenever the predicted obstacle boxes
changed, its exact whole-task robustness (``IncrementalRobustness``: the executing trajectory's
sub-formula traces are kept, and only those reading a changed obstacle are recomputed). Either
falling below its threshold is an event: the loop replans at once (event-triggered MPC) with
the time left before braking would start too late as the budget; a plan that is not
verified, or late (timed runs), is replaced by the emergency stop (the brake above), whose
rollout is checked with shapely against the predicted obstacle footprints (``stop_verified``). While braking, the loop retries every
``retry_period``. Event rows carry their ``trigger``; ``RunResult.events`` lists them.
The ``single`` mode runs open loop, without the monitor.

Past violations the ego did not cause (``RunSettings.excuse_standing``, on by default). No plan
can change the past: once a pedestrian has walked up to the car standing still, the whole-task
robustness of every plan is capped by that moment, and a loop that only executes verified
plans would stand still to the end. So the verification, the monitor and the planner read the
obstacles' signals with an obstacle's box moved ``FAR_AWAY`` at the past and present samples
where the ego stood still (``standing_samples``: its state the same as one sample before) and
one of its disc centres was inside that box: an approach to a standing ego is the other
agent's. Samples where the ego moved, and every future
sample, are judged as they are. The run's ``spec_robustness`` stays the strict whole-task
value on the true signals; ``spec_robustness_excused`` is the same with the rule applied.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.planners.base import Plan, Planner, PlanRequest
from mpc_stl.stl.ast import Formula
from mpc_stl.stl.semantics import IncrementalRobustness
from mpc_stl.stl.semantics import robustness as exact_robustness
from mpc_stl.validate import MAX_SEED, MAX_STEPS, describe, integer, number
from mpc_stl.vehicles.base import VehicleModel
from mpc_stl.verify import GeometryReport, check_trajectory, clearance_to
from mpc_stl.world import Perception, World, ego_signals
from scenarios.model import BOUND_SUFFIXES, FAR_AWAY

MODES = ("cycles", "periodic", "single")
STILL_TOL = 1e-9
"""Largest change of any state component between two samples of an ego that stands still."""
RETRY = "retry after braking"
"""The monitor's event while braking: a new plan may replace the brake, nothing waits for it."""
BUDGETS = ("cycle", "paper")
PAPER_BUDGETS_S = (None, 7.65, 8.172, 9.412)
"""The paper's Table 1 (Sec. 4, M = 4 cycles of scenario (a)): plan m must finish within the
simulation time of the cycle it runs in. Cycle 1 is optimised before the start (6.73 s, no
simulation time: no limit); the plans for cycles 2, 3, 4 run during simulated cycles of
7.65, 8.172 and 9.412 s."""


@dataclass(frozen=True)
class RunSettings:
    """How a scenario is run. ``inject_failures`` (plan indices) is a test hook that replaces
    those plans' results with a failed solve, to exercise the fallback policy.
    ``accept_threshold`` and ``feasibility_tol_m`` are the verification's bounds (see the
    module docstring)."""

    mode: str = "cycles"
    cycles: int | None = None  # default: the scenario's
    period: float = 0.5  # seconds, periodic mode
    seed: int = 0
    inject_failures: frozenset[int] = frozenset()
    timed: bool = True  # False: planners get no wall-clock budget (reproducible studies)
    accept_threshold: float = 0.0  # executed plans need exact robustness above this
    feasibility_tol_m: float = 0.05  # planned positions vs the rollout of the planned inputs
    monitor: bool = True  # re-check the executing plan every step; replan / stop on events
    monitor_horizon: float = 3.0  # s of the executing plan whose clearance is checked
    clearance_threshold: float = 0.0  # m: disc centres vs the predicted (grown) boxes
    retry_period: float = 0.5  # s between replans while braking
    excuse_standing: bool = True  # past obstacle approaches to the standing ego are not its own
    budget: str = "cycle"  # "cycle" (the step's duration) or "paper" (PAPER_BUDGETS_S)
    budget_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ProblemError(f"unknown mode {self.mode!r:.40}; choose one of {MODES}")
        if self.budget not in BUDGETS:
            raise ProblemError(f"unknown budget {self.budget!r:.40}; choose one of {BUDGETS}")
        number(self.budget_scale, "budget_scale", positive=True)
        if self.budget == "paper" and (self.mode != "cycles" or self.cycles not in (None, 4)):
            raise ProblemError(
                "budget 'paper' is the timing of the paper's 4 cycles: use mode 'cycles' with "
                f"4 cycles, got mode {self.mode!r} with cycles {self.cycles}"
            )
        if self.cycles is not None:
            integer(self.cycles, "cycles", minimum=1, maximum=MAX_STEPS)
        number(self.period, "period", positive=True, unit="s")
        integer(self.seed, "seed", minimum=0, maximum=MAX_SEED)
        if not isinstance(self.timed, bool):
            raise ProblemError(f"timed must be True or False, got {describe(self.timed)}")
        number(self.accept_threshold, "accept_threshold")
        number(self.feasibility_tol_m, "feasibility_tol_m", positive=True, unit="m")
        if not isinstance(self.monitor, bool):
            raise ProblemError(f"monitor must be True or False, got {describe(self.monitor)}")
        number(self.monitor_horizon, "monitor_horizon", positive=True, unit="s")
        number(self.clearance_threshold, "clearance_threshold", unit="m")
        number(self.retry_period, "retry_period", positive=True, unit="s")
        if not isinstance(self.excuse_standing, bool):
            raise ProblemError(
                f"excuse_standing must be True or False, got {describe(self.excuse_standing)}"
            )

    @property
    def open_loop(self) -> bool:
        """The ``single`` mode: one plan on the true motion, before the start (no budget),
        executed whatever its verification says, without the monitor."""
        return self.mode == "single"

    def budget_s(self, index: int, duration: float) -> float | None:
        """Wall-clock budget of plan ``index`` (0-based) over a step of ``duration`` seconds."""
        if not self.timed or self.open_loop:
            return None
        base = PAPER_BUDGETS_S[index] if self.budget == "paper" else duration
        return None if base is None else base * self.budget_scale


@dataclass(frozen=True)
class Verification:
    """The loop's own check of a plan (see the module docstring); never the planner's word."""

    robustness: float  # exact whole-task robustness of history + rollout, this step's signals
    deviation_m: float  # largest planned-vs-rollout position gap (inf: no finite plan)
    threshold: float
    tolerance_m: float
    trajectory: np.ndarray | None = field(default=None, repr=False, compare=False)  # driven

    @property
    def feasible(self) -> bool:
        return self.deviation_m <= self.tolerance_m

    @property
    def verified(self) -> bool:
        return self.feasible and self.robustness > self.threshold

    def reason(self) -> str | None:
        """Why the plan may not be executed, or ``None``."""
        if not np.isfinite(self.deviation_m):
            return "no finite plan"
        if not self.feasible:
            return f"not dynamically feasible ({self.deviation_m:.3g} m from its rollout)"
        if not self.robustness > self.threshold:
            return f"robustness {self.robustness:+.3f} <= {self.threshold:g}"
        return None

    def to_dict(self) -> dict:
        return {
            "robustness": self.robustness,
            "deviation_m": self.deviation_m,
            "feasible": self.feasible,
            "verified": self.verified,
        }


@dataclass(frozen=True)
class Rejected:
    """A plan the loop did not execute: why, its verification and its trajectory."""

    reason: str
    solver_status: str
    solver_success: bool
    verification: Verification
    planned: np.ndarray = field(repr=False)  # (n_samples, 3) as the planner returned it

    def to_dict(self) -> dict:
        return {
            "reason": self.reason,
            "solver_status": self.solver_status,
            "solver_success": self.solver_success,
        } | self.verification.to_dict()


@dataclass(frozen=True)
class CycleLog:
    """One planning step: the row of the paper's Table 1 plus what the loop did with it.

    ``optimized_robustness`` and ``planned`` are those of the executed plan (the new plan, the
    kept previous one, or the brake), verified on this step's perception; ``rejected`` is the
    new plan when it was not executed."""

    cycle: int
    t_start: float
    t_end: float
    initial_robustness: float
    optimized_robustness: float
    optimization_time_s: float
    cycle_duration_s: float
    solver_status: str
    solver_success: bool
    fallback: str | None  # None (the new plan ran), "kept previous plan" or "brake"
    evaluations: int
    planned: np.ndarray = field(repr=False)  # (n_samples, 3) the executed plan
    rejected: Rejected | None = None
    timed_out: bool = False  # the planner stopped at the step's budget (Plan.timed_out)
    budget_s: float | None = None  # the wall-clock budget the planner had (None: no limit)
    trigger: str | None = None  # None: a scheduled step; else the monitor's event cause
    stop_verified: bool | None = None  # a brake: its rollout clears every predicted obstacle

    @property
    def action(self) -> str:
        """What the loop did: ``replanned``, ``kept previous plan`` or ``emergency stop``."""
        return {None: "replanned", "brake": "emergency stop"}.get(self.fallback, self.fallback)

    def event(self) -> dict:
        """The ``events`` entry of ``summary.json`` for a monitor-triggered row."""
        return {
            "t": self.t_start,
            "cause": self.trigger,
            "action": self.action,
            "planning_time_s": self.optimization_time_s,
            "time_left_s": self.cycle_duration_s,
            "stop_verified": self.stop_verified,
        }

    @property
    def share(self) -> float:
        """Planning time over its budget (over the step's duration when it had none)."""
        return self.optimization_time_s / (self.budget_s or self.cycle_duration_s)

    def row(self) -> dict:
        """The JSON row of ``summary.json``."""
        return {
            "cycle": self.cycle,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "initial_robustness": self.initial_robustness,
            "optimized_robustness": self.optimized_robustness,
            "optimization_time_s": self.optimization_time_s,
            "cycle_duration_s": self.cycle_duration_s,
            "budget_s": self.budget_s,
            "solver_status": self.solver_status,
            "solver_success": self.solver_success,
            "fallback": self.fallback,
            "timed_out": self.timed_out,
            "rejected": None if self.rejected is None else self.rejected.to_dict(),
            "trigger": self.trigger,
            "stop_verified": self.stop_verified,
        }


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced; ``io.write_run`` turns it into files."""

    scenario: object
    planner: str
    settings: RunSettings
    cycles: list[CycleLog]
    times: np.ndarray
    trajectory: np.ndarray  # (n_samples, nx + nu) states, then inputs, as executed
    obstacles: dict[str, np.ndarray]  # id -> (n_samples, 3) true poses
    spec_robustness: float  # whole-task spec on the executed trajectory and true signals
    geometry: GeometryReport
    reference_trajectory: np.ndarray  # (n_samples, nx): before optimisation (first candidate)
    spec_robustness_excused: float | None = None  # the same, standing samples excused
    config: dict = field(default_factory=dict)  # planner, solver (or None), settings
    world: dict = field(default_factory=lambda: {"name": "builtin"})  # World.describe()
    world_files: dict[str, bytes] = field(default_factory=dict, repr=False)  # World.finish()

    @property
    def spec_satisfied(self) -> bool:
        return self.spec_robustness > 0

    @property
    def events(self) -> list[CycleLog]:
        """The rows the runtime monitor triggered."""
        return [c for c in self.cycles if c.trigger is not None]

    @property
    def worst_cycle(self) -> CycleLog | None:
        """The row with the largest planning time as a share of its budget (None: no row)."""
        return max(self.cycles, key=lambda c: c.share, default=None)

    @property
    def worst_cycle_share(self) -> float:
        """Largest planning time as a share of its budget (cycle duration / period)."""
        return 0 if self.worst_cycle is None else self.worst_cycle.share


def _boundaries(n_steps: int, mode: str, cycles: int, period_steps: int) -> list[int]:
    """Sample indices where a new plan starts (the last entry is the end of the task)."""
    if mode == "single":
        return [0, n_steps]
    if mode == "cycles":
        edges = np.linspace(0, n_steps, cycles + 1).round().astype(int)
    else:
        edges = np.append(np.arange(0, n_steps, period_steps), n_steps)
    return sorted(set(edges.tolist()))


def standing_samples(states: np.ndarray) -> np.ndarray:
    """``(len(states),)`` booleans: the samples the ego reached without moving (every state
    component within ``STILL_TOL`` of the sample before). Sample 0 is never one."""
    states = np.asarray(states, dtype=float)
    out = np.zeros(len(states), dtype=bool)
    out[1:] = np.all(np.abs(np.diff(states, axis=0)) <= STILL_TOL, axis=1)
    return out


def excuse_standing(
    signals: dict[str, np.ndarray],
    obstacle_ids: Iterable[str],
    standing: np.ndarray,
    centres: np.ndarray,
) -> dict[str, np.ndarray]:
    """``signals`` with an obstacle's box a point ``FAR_AWAY`` at each sample where
    ``standing`` is true and one of the ego's disc ``centres`` (``(m, discs, 2)``, samples
    ``0 .. m-1``, as long as ``standing``) lies in that box (its avoidance predicate violated);
    every other value unchanged, so a spec that measures a gap to an obstacle (parking between
    two cars) reads the true box wherever the ego keeps clear of it."""
    standing = np.asarray(standing, dtype=bool)
    if not standing.any():
        return signals
    m = standing.size
    out = dict(signals)
    for oid in obstacle_ids:
        box = np.stack([np.asarray(out[f"{oid}_{s}"], float)[:m] for s in BOUND_SUFFIXES], -1)
        x, y = centres[..., 0], centres[..., 1]
        inside = (
            (x >= box[:, None, 0])
            & (x <= box[:, None, 1])
            & (y >= box[:, None, 2])
            & (y <= box[:, None, 3])
        ).any(axis=1)
        excused = standing & inside
        if not excused.any():
            continue
        for suffix in BOUND_SUFFIXES:
            values = np.array(out[f"{oid}_{suffix}"], dtype=float)
            values[:m][excused] = FAR_AWAY
            out[f"{oid}_{suffix}"] = values
    return out


def excused_signals(
    signals: dict[str, np.ndarray],
    obstacle_ids: Iterable[str],
    vehicle: VehicleModel,
    states: np.ndarray,
) -> dict[str, np.ndarray]:
    """``excuse_standing`` for an ego that drove ``states`` (samples ``0 ..``): its standing
    samples and disc centres, from the vehicle model."""
    states = np.asarray(states, dtype=float)
    return excuse_standing(
        signals, obstacle_ids, standing_samples(states), vehicle.disc_centres(states)
    )


def whole_task_robustness(formula, trajectory: np.ndarray, signals: dict, dt: float, ego) -> float:
    """Exact space robustness of the spec on an ``(n, nx + nu)`` ego trajectory and signals."""
    values = dict(signals) | ego_signals(trajectory, ego)
    return float(exact_robustness(formula, values, dt=dt))


@dataclass(frozen=True)
class _Decision:
    """What ``_Policy.decide`` chose: the row's ``fallback``, the executed plan's verification,
    the rejected new plan, and (for a brake) whether the stop was verified."""

    fallback: str | None
    check: Verification
    rejected: Rejected | None = None
    stop_verified: bool | None = None


class _Policy:
    """What the vehicle executes now, and why: the one owner of the executing plan.

    ``decide`` takes a new plan and executes it only when verified (and, for an event, on
    time), else keeps the still-verified previous plan, else brakes (an emergency stop,
    checked against the predictions). ``watch`` is the runtime monitor: between planned
    steps it re-checks the executing plan on the latest perception and names the event that
    calls for an immediate replan (see the module docstring)."""

    def __init__(self, formula: Formula, world: World, settings: RunSettings) -> None:
        self.formula, self.world, self.settings = formula, world, settings
        self.monitored = settings.monitor and not settings.open_loop  # watch() between plans
        self.scenario = world.scenario
        self.vehicle = self.scenario.ego.vehicle
        self.n = self.scenario.n_samples
        self.obstacle_ids = tuple(o.id for o in self.scenario.obstacles)
        dt = self.scenario.dt
        self.horizon_steps = max(1, round(settings.monitor_horizon / dt))
        self.retry_steps = max(1, round(settings.retry_period / dt))
        self.executing: tuple[np.ndarray, np.ndarray] | None = None  # (x, u) being driven
        self.braking_since: int | None = None  # sample where the executing brake began
        self._centres: np.ndarray | None = None  # (n, discs, 2) of the executed trajectory
        self._trajectory: np.ndarray | None = None  # (n, nx + nu) history + rollout
        self._bounds: np.ndarray | None = None  # obstacle bounds it was last verified on
        # the exact robustness of the executing trajectory, kept per sub-formula so that a
        # changed prediction re-evaluates only what reads the changed obstacles
        self._robustness = IncrementalRobustness(formula, dt)

    def standing_now(self) -> bool:
        """Whether ``excuse_standing`` excuses the current sample (the ego has not moved into
        it); only the last two states are compared, as this runs at every monitored step."""
        return self.settings.excuse_standing and bool(standing_samples(self.world.states[-2:])[-1])

    def signals(self, perception: Perception, bounds: np.ndarray | None = None) -> dict:
        """The perceived signals every decision of the closed loop reads: ``perception``'s,
        with an obstacle's box removed where it covered the standing ego (see the module
        docstring)."""
        signals = perception.signals(self.n, bounds)
        if not self.settings.excuse_standing:
            return signals
        return excused_signals(signals, self.obstacle_ids, self.vehicle, self.world.states)

    def _execute(
        self,
        x: np.ndarray,
        u: np.ndarray,
        check: Verification,
        bounds: np.ndarray,
        signals: dict[str, np.ndarray],
        braking: bool,
    ) -> None:
        """Drive ``(x, u)`` from now on, verified by ``check`` on ``signals`` (of ``bounds``)."""
        self.executing = (x, u)
        self._trajectory = check.trajectory
        self._centres = self.vehicle.disc_centres(check.trajectory)
        self._bounds = bounds
        if self.monitored:  # the traces watch() updates; nobody reads them otherwise
            ego = ego_signals(check.trajectory, self.scenario.ego)
            self._robustness.evaluate(dict(signals) | ego)
        self.braking_since = self.world.k if braking else None

    def decide(
        self,
        plan: Plan,
        perception: Perception,
        late: str | None,
        *,
        signals: dict[str, np.ndarray],
    ) -> _Decision:
        """Verify ``plan`` on ``signals`` (this step's: ``perception``'s, or the truth in the
        ``single`` mode) and choose what runs. ``late``: why an event's plan came too late, or
        ``None``. Open loop (``RunSettings.open_loop``) any finite plan runs."""
        world, settings = self.world, self.settings
        bounds = perception.bounds(self.n)
        check = verify(self.formula, world, plan.x, plan.u, signals, settings)
        runs_anyway = settings.open_loop and np.isfinite(check.deviation_m)
        close = None  # why a verified plan is refused: too close for the monitor
        if check.verified:
            close = self._too_close(bounds, self.vehicle.disc_centres(check.trajectory))
        if (check.verified and close is None and late is None) or runs_anyway:
            self._execute(plan.x, plan.u, check, bounds, signals, braking=False)
            return _Decision(None, check)
        rejected = Rejected(
            reason=late or close or check.reason() or "",
            solver_status=plan.status,
            solver_success=plan.success,
            verification=check,
            planned=plan.x[:, : self.vehicle.nx].copy(),
        )
        if self.executing is not None and self.braking_since is None:
            previous = verify(self.formula, world, *self.executing, signals, settings)
            if previous.verified and self._too_close(bounds) is None:
                self._execute(*self.executing, previous, bounds, signals, braking=False)
                return _Decision("kept previous plan", previous, rejected)
        u_prev = world.inputs[-1] if world.k else self.vehicle.rest()
        braking = self.vehicle.brake(u_prev, self.n - 1 - world.k)
        u = np.vstack([world.inputs, braking])
        x = np.vstack([world.states[:-1], _rollout(world, braking)[0]])
        check = verify(self.formula, world, x, u, signals, settings)
        self._execute(x, u, check, bounds, signals, braking=True)
        return _Decision("brake", check, rejected, self.stop_is_safe(perception))

    def stop_is_safe(self, perception: Perception) -> bool:
        """Whether the executing brake keeps the ego footprint clear of every predicted
        obstacle footprint (shapely, ``Perception.footprints``) from now until it stands still
        and ``monitor_horizon`` beyond (or the end of the task)."""
        k = self.world.k
        speed = np.abs(self._trajectory[k:, self.vehicle.nx])
        still = k + int(np.argmax(speed < 1e-9)) if np.any(speed < 1e-9) else self.n - 1
        samples = np.arange(k, min(self.n, still + self.horizon_steps + 1))
        gaps = clearance_to(
            self.scenario.ego, self._trajectory[samples], perception.footprints(samples)
        )
        return bool(np.all(gaps > 0.0))

    def _too_close(self, bounds: np.ndarray, centres: np.ndarray | None = None) -> str | None:
        """Why the executing plan (or the trajectory of disc ``centres``) is too close for the
        monitor: its clearance below ``clearance_threshold``; None when it is not."""
        clearance = self._clearance(bounds, centres)[0]
        threshold = self.settings.clearance_threshold
        if clearance < threshold:
            return f"clearance {clearance:.2f} m below {threshold:g} m"
        return None

    def _clearance(
        self, bounds: np.ndarray, centres: np.ndarray | None = None
    ) -> tuple[float, int, int]:
        """Smallest signed distance (m) from the disc centres of the executing plan (or
        ``centres``, of a whole-task trajectory) over the next ``monitor_horizon`` to the
        obstacles' predicted boxes (grown by the disc radius, as the STL signals), with the
        obstacle index and the first sample below ``clearance_threshold`` (where there is
        none: the sample of the smallest distance)."""
        k = self.world.k
        stop = min(self.n, k + self.horizon_steps + 1)
        k += self.standing_now()  # now is excused while the ego stands: from the next on
        centres = (self._centres if centres is None else centres)[k:stop][None, :, :, :]
        box = bounds[:, k:stop, None, :]  # (n_obs, m, 1, 4); centres (1, m, discs, 2)
        if box.shape[0] == 0 or box.shape[1] == 0:
            return np.inf, -1, k
        dx = np.maximum(box[..., 0] - centres[..., 0], centres[..., 0] - box[..., 1])
        dy = np.maximum(box[..., 2] - centres[..., 1], centres[..., 1] - box[..., 3])
        outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        signed = np.where((dx > 0) | (dy > 0), outside, np.maximum(dx, dy)).min(axis=-1)
        j, i = np.unravel_index(int(np.argmin(signed)), signed.shape)
        below = (signed < self.settings.clearance_threshold).any(axis=0)
        first = int(np.argmax(below)) if below.any() else int(i)  # braking must avoid the first
        return float(signed[j, i]), int(j), k + first

    def _stop_steps(self) -> int:
        """Samples the vehicle's brake needs from the current input to stand still (at most
        the monitor horizon)."""
        world = self.world
        u_prev = world.inputs[-1] if world.k else self.vehicle.rest()
        speed = np.abs(self.vehicle.brake(u_prev, self.horizon_steps)[:, 0])
        return int(np.argmax(speed < 1e-9)) + 1 if np.any(speed < 1e-9) else self.horizon_steps

    def watch(self) -> tuple[str, int] | None:
        """The monitor at the world's current step: ``(cause, samples left)`` when the
        executing plan must be replaced now, else ``None``. It triggers when the plan's
        clearance over the next ``monitor_horizon`` falls below ``clearance_threshold``, when
        its exact robustness on a changed prediction (obstacle boxes from the next sample on;
        the samples up to now of an obstacle out of sight change every step as its last pose
        is held; re-evaluated where the changed obstacles are read) falls to
        ``accept_threshold`` or below, and
        every ``retry_period`` while braking (``RETRY``). The samples left are those a new plan
        may take before braking would start too late: to the conflict (the end of the monitor
        horizon for a robustness event) minus the brake's stopping time, at least one (none
        for a retry: the brake runs on while it plans)."""
        world, settings = self.world, self.settings
        k = world.k
        perception = world.perceive()
        bounds = perception.bounds(self.n)
        clearance, j, at = self._clearance(bounds)
        if clearance < settings.clearance_threshold:
            cause = (
                f"clearance {clearance:.2f} m to {perception.ids[j]} "
                f"at {at * self.scenario.dt:.1f} s"
            )
            return cause, max(1, at - k - self._stop_steps())
        if self.braking_since is not None:
            if (k - self.braking_since) % self.retry_steps == 0:
                return RETRY, 0  # no deadline: the brake keeps running meanwhile
            return None
        if np.max(np.abs(bounds[:, k + 1 :] - self._bounds[:, k + 1 :]), initial=0.0) <= 1e-9:
            return None  # the predicted future the plan was verified on: nothing to re-check
        value = self._robustness.update(self.signals(perception, bounds))
        if not value > settings.accept_threshold:
            cause = f"robustness {value:+.3f} on new perception"
            return cause, max(1, self.horizon_steps - self._stop_steps())
        self._bounds = bounds
        return None


def run(
    scenario,
    planner: Planner,
    settings: RunSettings | None = None,
    *,
    progress: Callable[[Iterable], Iterable] | None = None,
    config: dict | None = None,
    world_factory: Callable[..., World] = World,
) -> RunResult:
    """Simulate ``scenario`` with ``planner`` in receding horizon; see the module docstring.
    ``config`` (``planners.configuration``) is recorded in the result; ``world_factory``
    ``(scenario, seed=...)`` makes the simulated world (``World``, or IR-SIM's)."""
    settings = settings or RunSettings()
    dt, n = scenario.dt, scenario.n_samples
    n_steps = n - 1
    cycles = settings.cycles or scenario.cycles
    period_steps = max(1, round(settings.period / dt))
    if settings.mode == "periodic" and abs(period_steps * dt - settings.period) > 1e-9:
        raise ProblemError(f"period {settings.period} s is not a multiple of dt = {dt} s")
    if cycles > n_steps:
        raise ProblemError(f"{cycles} cycles do not fit in {n_steps} steps")
    edges = _boundaries(n_steps, settings.mode, cycles, period_steps)
    if settings.budget == "paper" and len(edges) != len(PAPER_BUDGETS_S) + 1:
        raise ProblemError(f"budget 'paper' needs 4 cycles; {scenario.name} has {cycles}")
    world = world_factory(scenario, seed=settings.seed)
    policy = _Policy(scenario.formula(), world, settings)
    logs: list[CycleLog] = []
    reference = None
    segment = -1  # index of the scheduled step (cycle) the loop is in
    steps = range(n_steps)
    for k in progress(steps) if progress else steps:
        scheduled = k in edges
        segment += scheduled
        event = None if scheduled or not policy.monitored else policy.watch()
        if scheduled or event is not None:
            next_edge = next(e for e in edges if e > k)
            urgent = event is not None and event[0] != RETRY
            if event is None:  # the step's duration (or the paper's timing)
                budget = settings.budget_s(segment, (next_edge - k) * dt)
                duration = (next_edge - k) * dt
            elif urgent:  # the time left before braking would be too late
                duration = event[1] * dt
                budget = duration if settings.timed else None
            else:  # a retry while braking: nothing waits for it, it gets its cycle's budget
                duration = (next_edge - edges[segment]) * dt
                budget = settings.budget_s(segment, duration)
            perception = world.perceive()
            signals = world.true_signals(n) if settings.open_loop else policy.signals(perception)
            request = PlanRequest(k, world.states, world.inputs, signals, budget_s=budget)
            started = time.perf_counter()
            plan = planner.plan(request)
            if len(logs) in settings.inject_failures:
                plan = _failed(plan)
            elapsed = time.perf_counter() - started
            if reference is None:
                reference = _reference_of(planner, plan)
            late = None
            if urgent and budget is not None and elapsed > budget:
                late = f"late: {elapsed:.3g} s of planning, {budget:.3g} s left"
            decision = policy.decide(plan, perception, late, signals=signals)
            if logs:
                logs[-1] = replace(logs[-1], t_end=k * dt)
            logs.append(
                CycleLog(
                    cycle=len(logs) + 1,
                    t_start=k * dt,
                    t_end=n_steps * dt,
                    initial_robustness=plan.initial_robustness,
                    optimized_robustness=decision.check.robustness,
                    optimization_time_s=elapsed,
                    cycle_duration_s=duration,
                    solver_status=plan.status,
                    solver_success=plan.success,
                    fallback=decision.fallback,
                    evaluations=plan.evaluations,
                    planned=policy.executing[0][:, : scenario.ego.vehicle.nx].copy(),
                    rejected=decision.rejected,
                    timed_out=plan.timed_out,
                    budget_s=budget,
                    trigger=None if event is None else event[0],
                    stop_verified=decision.stop_verified,
                )
            )
        world.step(policy.executing[1][k])
    trajectory = world.trajectory()
    times = np.arange(n) * dt
    truth = world.true_signals(n)
    world_files = world.finish()
    excused = None
    if settings.excuse_standing:
        vehicle = scenario.ego.vehicle
        states = trajectory[:, : vehicle.nx]
        excused_truth = excused_signals(truth, policy.obstacle_ids, vehicle, states)
        excused = whole_task_robustness(policy.formula, trajectory, excused_truth, dt, scenario.ego)
    return RunResult(
        scenario=scenario,
        planner=planner.name,
        settings=settings,
        cycles=logs,
        times=times,
        trajectory=trajectory,
        obstacles=world.obstacle_tracks(n),
        spec_robustness=whole_task_robustness(policy.formula, trajectory, truth, dt, scenario.ego),
        spec_robustness_excused=excused,
        geometry=check_trajectory(scenario, times, trajectory),
        reference_trajectory=reference,
        config=dict(config or {"planner": planner.name}),
        world=world.describe(),
        world_files=world_files,
    )


def _rollout(world: World, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states from the current one on as the world's ego drives ``inputs``, and the
    inputs it applies (``inputs`` within the vehicle's bounds and rate limits)."""
    vehicle = world.scenario.ego.vehicle
    applied = np.empty((len(inputs), vehicle.nu))
    u = world.inputs[-1] if world.k else vehicle.rest()
    for k, command in enumerate(inputs):
        applied[k] = u = vehicle.limit(command, u)
    return vehicle.dynamics.simulate(world.ego_state, applied), applied


def verify(
    formula, world: World, plan_x: np.ndarray, plan_u: np.ndarray, signals, settings: RunSettings
) -> Verification:
    """The loop's check of a whole-task plan at the world's current step: the rollout of its
    remaining inputs against its positions, and the exact robustness of history + rollout
    (states and inputs as the vehicle drives them, within its bounds and rate limits)."""
    k = world.k
    future_u = np.asarray(plan_u, dtype=float)[k:]
    if not (np.all(np.isfinite(future_u)) and np.all(np.isfinite(plan_x))):
        return Verification(
            -np.inf, np.inf, settings.accept_threshold, settings.feasibility_tol_m, None
        )
    driven, applied = _rollout(world, future_u)
    deviation = float(np.max(np.hypot(*(driven[:, :2] - plan_x[k:, :2]).T), initial=0.0))
    u = np.vstack([world.inputs, applied])  # what the vehicle drives, not what was asked
    trajectory = np.hstack([np.vstack([world.states[:-1], driven]), np.vstack([u, u[-1:]])])
    value = whole_task_robustness(
        formula, trajectory, signals, world.scenario.dt, world.scenario.ego
    )
    return Verification(
        value, deviation, settings.accept_threshold, settings.feasibility_tol_m, trajectory
    )


def _failed(plan: Plan) -> Plan:
    """A failed solve with no plan to offer (the ``inject_failures`` hook)."""
    return Plan(
        x=np.full_like(plan.x, np.nan),
        u=np.full_like(plan.u, np.nan),
        initial_robustness=plan.initial_robustness,
        robustness=-np.inf,
        planning_time=plan.planning_time,
        status="injected failure",
        success=False,
        evaluations=plan.evaluations,
        timed_out=plan.timed_out,
        info=plan.info,
    )


def _reference_of(planner: Planner, plan: Plan) -> np.ndarray:
    """The trajectory before optimisation, for the before / after figures."""
    before = getattr(planner, "unoptimised_trajectory", None)
    return before() if callable(before) else plan.x
