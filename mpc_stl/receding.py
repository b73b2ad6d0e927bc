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
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.planners.base import Plan, Planner, PlanRequest
from mpc_stl.stl.semantics import robustness as exact_robustness
from mpc_stl.validate import MAX_SEED, MAX_STEPS, describe, integer, number
from mpc_stl.verify import GeometryReport, check_trajectory
from mpc_stl.world import World, ego_signals

MODES = ("cycles", "periodic", "single")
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

    def budget_s(self, index: int, duration: float) -> float | None:
        """Wall-clock budget of plan ``index`` (0-based) over a step of ``duration`` seconds."""
        if not self.timed or self.mode == "single":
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
    config: dict = field(default_factory=dict)  # planner, solver (or None), settings
    world: dict = field(default_factory=lambda: {"name": "builtin"})  # World.describe()
    world_files: dict[str, bytes] = field(default_factory=dict, repr=False)  # World.finish()

    @property
    def spec_satisfied(self) -> bool:
        return self.spec_robustness > 0

    @property
    def worst_cycle_share(self) -> float:
        """Largest planning time as a share of its budget (cycle duration / period)."""
        return max((c.share for c in self.cycles), default=0)


def _boundaries(n_steps: int, mode: str, cycles: int, period_steps: int) -> list[int]:
    """Sample indices where a new plan starts (the last entry is the end of the task)."""
    if mode == "single":
        return [0, n_steps]
    if mode == "cycles":
        edges = np.linspace(0, n_steps, cycles + 1).round().astype(int)
    else:
        edges = np.append(np.arange(0, n_steps, period_steps), n_steps)
    return sorted(set(edges.tolist()))


def whole_task_robustness(formula, trajectory: np.ndarray, signals: dict, dt: float, ego) -> float:
    """Exact space robustness of the spec on an ``(n, nx + nu)`` ego trajectory and signals."""
    values = dict(signals) | ego_signals(trajectory, ego)
    return float(exact_robustness(formula, values, dt=dt))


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
    open_loop = settings.mode == "single"
    formula = scenario.formula()
    vehicle = scenario.ego.vehicle  # the world's ego model: a braking plan is its rollout
    world = world_factory(scenario, seed=settings.seed)
    executing: tuple[np.ndarray, np.ndarray] | None = None  # (x, u) of the plan being driven
    logs: list[CycleLog] = []
    reference = None
    segments = list(itertools.pairwise(edges))
    for index, (k0, k1) in enumerate(progress(segments) if progress else segments):
        duration = (k1 - k0) * dt
        signals = world.true_signals(n) if open_loop else world.perceive().signals(n)
        request = PlanRequest(
            k0, world.states, world.inputs, signals, budget_s=settings.budget_s(index, duration)
        )
        started = time.perf_counter()
        plan = planner.plan(request)
        if index in settings.inject_failures:
            plan = _failed(plan)
        elapsed = time.perf_counter() - started
        if reference is None:
            reference = _reference_of(planner, plan)
        check = verify(formula, world, plan.x, plan.u, signals, settings)
        fallback, rejected = None, None
        if check.verified or (open_loop and np.isfinite(check.deviation_m)):
            executing = (plan.x, plan.u)
        else:
            rejected = Rejected(
                reason=check.reason() or "",
                solver_status=plan.status,
                solver_success=plan.success,
                verification=check,
                planned=plan.x[:, : vehicle.nx].copy(),
            )
            previous = (
                None if executing is None else verify(formula, world, *executing, signals, settings)
            )
            if previous is not None and previous.verified:
                fallback, check = "kept previous plan", previous
            else:
                fallback = "brake"
                braking = vehicle.brake(request.u_prev, n_steps - k0)
                u = np.vstack([world.inputs, braking])
                x = np.vstack([world.states[:-1], _rollout(world, braking)])
                executing = (x, u)
                check = verify(formula, world, x, u, signals, settings)
        for k in range(k0, k1):
            world.step(executing[1][k])
        logs.append(
            CycleLog(
                cycle=index + 1,
                t_start=k0 * dt,
                t_end=k1 * dt,
                initial_robustness=plan.initial_robustness,
                optimized_robustness=check.robustness,
                optimization_time_s=elapsed,
                cycle_duration_s=duration,
                solver_status=plan.status,
                solver_success=plan.success,
                fallback=fallback,
                evaluations=plan.evaluations,
                planned=executing[0][:, : vehicle.nx].copy(),
                rejected=rejected,
                timed_out=plan.timed_out,
                budget_s=request.budget_s,
            )
        )
    trajectory = world.trajectory()
    times = np.arange(n) * dt
    truth = world.true_signals(n)
    world_files = world.finish()
    return RunResult(
        scenario=scenario,
        planner=planner.name,
        settings=settings,
        cycles=logs,
        times=times,
        trajectory=trajectory,
        obstacles=world.obstacle_tracks(n),
        spec_robustness=whole_task_robustness(formula, trajectory, truth, dt, scenario.ego),
        geometry=check_trajectory(scenario, times, trajectory),
        reference_trajectory=reference,
        config=dict(config or {"planner": planner.name}),
        world=world.describe(),
        world_files=world_files,
    )


def _rollout(world: World, inputs: np.ndarray) -> np.ndarray:
    """States from the current one on as the world's ego drives ``inputs`` (limits applied)."""
    vehicle = world.scenario.ego.vehicle
    states = [world.ego_state]
    u = world.inputs[-1] if world.k else vehicle.rest()
    for command in inputs:
        u = vehicle.limit(command, u)
        states.append(vehicle.dynamics.next_state(states[-1], u))
    return np.array(states)


def verify(
    formula, world: World, plan_x: np.ndarray, plan_u: np.ndarray, signals, settings: RunSettings
) -> Verification:
    """The loop's check of a whole-task plan at the world's current step: the rollout of its
    remaining inputs against its positions, and the exact robustness of history + rollout."""
    k = world.k
    future_u = np.asarray(plan_u, dtype=float)[k:]
    if not (np.all(np.isfinite(future_u)) and np.all(np.isfinite(plan_x))):
        return Verification(-np.inf, np.inf, settings.accept_threshold, settings.feasibility_tol_m)
    driven = _rollout(world, future_u)
    deviation = float(np.max(np.hypot(*(driven[:, :2] - plan_x[k:, :2]).T), initial=0.0))
    u = np.vstack([world.inputs, future_u])
    trajectory = np.hstack([np.vstack([world.states[:-1], driven]), np.vstack([u, u[-1:]])])
    value = whole_task_robustness(
        formula, trajectory, signals, world.scenario.dt, world.scenario.ego
    )
    return Verification(value, deviation, settings.accept_threshold, settings.feasibility_tol_m)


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
        info=plan.info,
    )


def _reference_of(planner: Planner, plan: Plan) -> np.ndarray:
    """The trajectory before optimisation, for the before / after figures."""
    before = getattr(planner, "unoptimised_trajectory", None)
    return before() if callable(before) else plan.x
