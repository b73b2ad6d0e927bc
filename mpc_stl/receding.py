"""Receding-horizon runs: plan, execute a segment in the world, perceive, replan.

Modes
- ``cycles`` (the paper's continuous multi-cycle planning): the task is cut into M equal
  cycles; the plan for cycle m+1 is made with what is perceived at the end of cycle m and must
  take less than a cycle's duration (overruns are logged, not hidden).
- ``periodic``: replan every ``period`` seconds with the latest perception (budget = period).

Planning is simulated as instantaneous in world time; its measured wall time is what the table
reports against the budget. A planner never leaves the vehicle without controls: when a new
plan failed and is worse than the previous plan (re-evaluated on the new perception), the
previous plan is kept if it still satisfies the spec, else the vehicle brakes to a stop.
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

MODES = ("cycles", "periodic")


@dataclass(frozen=True)
class RunSettings:
    """How a scenario is run. ``inject_failures`` (plan indices) is a test hook that replaces
    those plans' results with a failed solve, to exercise the fallback policy."""

    mode: str = "cycles"
    cycles: int | None = None  # default: the scenario's
    period: float = 0.5  # seconds, periodic mode
    seed: int = 0
    inject_failures: frozenset[int] = frozenset()
    timed: bool = True  # False: planners get no wall-clock budget (reproducible studies)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ProblemError(f"unknown mode {self.mode!r:.40}; choose one of {MODES}")
        if self.cycles is not None:
            integer(self.cycles, "cycles", minimum=1, maximum=MAX_STEPS)
        number(self.period, "period", positive=True, unit="s")
        integer(self.seed, "seed", minimum=0, maximum=MAX_SEED)
        if not isinstance(self.timed, bool):
            raise ProblemError(f"timed must be True or False, got {describe(self.timed)}")


@dataclass(frozen=True)
class CycleLog:
    """One planning step: the row of the paper's Table 1 plus what the loop did with it."""

    cycle: int
    t_start: float
    t_end: float
    initial_robustness: float
    optimized_robustness: float
    optimization_time_s: float
    cycle_duration_s: float
    solver_status: str
    fallback: str | None
    evaluations: int
    planned: np.ndarray = field(repr=False)  # (n_samples, 3) the plan made at t_start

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
            "solver_status": self.solver_status,
            "fallback": self.fallback,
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

    @property
    def spec_satisfied(self) -> bool:
        return self.spec_robustness > 0

    @property
    def worst_cycle_share(self) -> float:
        """Largest planning time as a share of its budget (cycle duration / period)."""
        return max((c.optimization_time_s / c.cycle_duration_s for c in self.cycles), default=0)


def _boundaries(n_steps: int, mode: str, cycles: int, period_steps: int) -> list[int]:
    """Sample indices where a new plan starts (the last entry is the end of the task)."""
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
) -> RunResult:
    """Simulate ``scenario`` with ``planner`` in receding horizon; see the module docstring.
    ``config`` (``planners.configuration``) is recorded in the result."""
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
    formula = scenario.formula()
    vehicle = scenario.ego.vehicle  # the world's ego model: a braking plan is its rollout
    world = World(scenario, seed=settings.seed)
    plan_u: np.ndarray | None = None
    plan_x: np.ndarray | None = None
    logs: list[CycleLog] = []
    reference = None
    segments = list(itertools.pairwise(edges))
    for index, (k0, k1) in enumerate(progress(segments) if progress else segments):
        budget = (k1 - k0) * dt if settings.mode == "periodic" else (n_steps / cycles) * dt
        signals = world.perceive().signals(n)
        request = PlanRequest(
            k0, world.states, world.inputs, signals, budget_s=budget if settings.timed else None
        )
        started = time.perf_counter()
        plan = planner.plan(request)
        if index in settings.inject_failures:
            plan = _failed(plan)
        elapsed = time.perf_counter() - started
        if reference is None:
            reference = _reference_of(planner, plan)
        fallback = None
        if not _usable(plan):
            previous_ok = plan_u is not None and _still_valid(
                formula, world, plan_x, plan_u, signals, dt
            )
            if previous_ok:
                fallback = "kept previous plan"
            else:
                fallback = "brake"
                braking = vehicle.brake(request.u_prev, n_steps - k0)
                plan_u = np.vstack([world.inputs, braking])
                plan_x = np.vstack(
                    [world.states[:-1], vehicle.dynamics.simulate(world.ego_state, braking)]
                )
        else:
            plan_u, plan_x = plan.u, plan.x
        for k in range(k0, k1):
            world.step(plan_u[k])
        logs.append(
            CycleLog(
                cycle=index + 1,
                t_start=k0 * dt,
                t_end=k1 * dt,
                initial_robustness=plan.initial_robustness,
                optimized_robustness=plan.robustness,
                optimization_time_s=elapsed,
                cycle_duration_s=budget,
                solver_status=plan.status,
                fallback=fallback,
                evaluations=plan.evaluations,
                planned=plan.x[:, : vehicle.nx].copy(),
            )
        )
    trajectory = world.trajectory()
    times = np.arange(n) * dt
    truth = world.true_signals(n)
    return RunResult(
        scenario=scenario,
        planner=planner.name,
        settings=settings,
        cycles=logs,
        times=times,
        trajectory=trajectory,
        obstacles={o.id: o.poses(times) for o in scenario.obstacles},
        spec_robustness=whole_task_robustness(formula, trajectory, truth, dt, scenario.ego),
        geometry=check_trajectory(scenario, times, trajectory),
        reference_trajectory=reference,
        config=dict(config or {"planner": planner.name}),
    )


def _usable(plan: Plan) -> bool:
    """A plan is executed when its solve worked or it is at least verified to satisfy the spec."""
    failed = "fail" in plan.status.lower() or "error" in plan.status.lower()
    return plan.robustness > 0 or not failed


def _failed(plan: Plan) -> Plan:
    return Plan(
        x=plan.x,
        u=plan.u,
        initial_robustness=plan.initial_robustness,
        robustness=-np.inf,
        planning_time=plan.planning_time,
        status="injected failure",
        evaluations=plan.evaluations,
        info=plan.info,
    )


def _still_valid(formula, world: World, plan_x, plan_u, signals, dt: float) -> bool:
    """The previous plan, with the executed history, still satisfies the spec on the new
    perception."""
    x = plan_x.copy()
    x[: world.k + 1] = world.states
    u = plan_u.copy()
    u[: world.k] = world.inputs
    traj = np.hstack([x, np.vstack([u, u[-1:]])])
    return whole_task_robustness(formula, traj, signals, dt, world.scenario.ego) > 0


def _reference_of(planner: Planner, plan: Plan) -> np.ndarray:
    """The trajectory before optimisation, for the before / after figures."""
    before = getattr(planner, "unoptimised_trajectory", None)
    return before() if callable(before) else plan.x
