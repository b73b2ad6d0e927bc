"""World step, perception and runtime-monitor cost, as a share of one 0.1 s control step
(printed, not asserted).

The monitor rows replay a whole task: the ego drives the scenario's first demonstration (open
loop; it ignores moving obstacles) as the executing plan, and ``receding._Policy.watch`` runs
at every step on the latest perception, with thresholds of -1e9 so that nothing triggers and
every step does its full work (clearance over the monitor horizon; on a changed prediction, the
exact whole-task robustness, kept per sub-formula and re-evaluated where the changed obstacles
are read). Each step's cost is the smallest CPU time (``time.process_time``) over 3 replays;
printed: median and maximum per step, split by whether the predicted future changed, what
the full evaluation of the robustness (``semantics.robustness``, the previous monitor) costs on
the same steps, and a step at which every obstacle's prediction changed (the worst case).

Baseline measured in the same run: one bare RK4 unicycle step (``Unicycle.next_state``), which
every world step must contain.
Run: ``python benchmarks/world_bench.py [SCENARIO]``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import scenarios
from mpc_stl.dynamics import Unicycle
from mpc_stl.receding import RunSettings, _Policy, verify, whole_task_robustness
from mpc_stl.verify import check_trajectory
from mpc_stl.world import World, ego_signals
from scenarios.model import BOUND_SUFFIXES

REPLAYS = 3


def per_call(fn, repeats: int) -> float:
    """Smallest CPU seconds per call of ``fn`` over 5 rounds of ``repeats`` calls."""
    best = np.inf
    for _ in range(5):
        start = time.process_time()
        for _ in range(repeats):
            fn()
        best = min(best, (time.process_time() - start) / repeats)
    return best


def replay(sc) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """One task with the monitor watching the first demonstration at every step: CPU seconds
    per ``watch``, whether the predicted future changed at that step, the full evaluation's
    seconds there (NaN elsewhere), the plan's initial evaluation (at its execution), and a
    last step at which every obstacle's signals changed (the worst case)."""
    vehicle = sc.ego.vehicle
    settings = RunSettings(clearance_threshold=-1e9, accept_threshold=-1e9)
    world = World(sc, seed=0)
    policy = _Policy(sc.formula(), world, settings)
    demo = sc.demonstrations()[0]
    x, u = demo[:, : vehicle.nx], demo[:-1, vehicle.nx :]
    perception = world.perceive()
    signals = perception.signals(sc.n_samples)
    check = verify(policy.formula, world, x, u, signals, settings)
    bounds = perception.bounds(sc.n_samples)
    start = time.process_time()
    policy._execute(x, u, check, bounds, signals, braking=False)
    initial = time.process_time() - start
    steps = sc.n_samples - 2
    cost, changed, full = np.zeros(steps), np.zeros(steps, bool), np.full(steps, np.nan)
    for k in range(steps):
        world.step(u[k])
        before = policy._bounds
        start = time.process_time()
        if policy.watch() is not None:
            raise RuntimeError(f"{sc.name}: the monitor triggered with thresholds of -1e9")
        cost[k] = time.process_time() - start
        changed[k] = policy._bounds is not before
        if changed[k]:
            truth = world.perceive().signals(sc.n_samples)
            start = time.process_time()
            whole_task_robustness(policy.formula, check.trajectory, truth, sc.dt, sc.ego)
            full[k] = time.process_time() - start
    return cost, changed, full, initial, worst_case(policy, world)


def worst_case(policy: _Policy, world: World) -> float:
    """CPU seconds of ``watch`` when the prediction of every obstacle, map-known ones
    included, changed since the last check (an upper bound: every obstacle's sub-formulas are
    recomputed); the smallest of 20."""
    signals = world.perceive().signals(policy.n)
    stale = {name: v + 1.0 for name, v in signals.items() if name.endswith(BOUND_SUFFIXES)}
    best = np.inf
    for _ in range(20):
        policy._robustness.update(stale)
        policy._bounds = policy._bounds + 1.0
        start = time.process_time()
        policy.watch()
        best = min(best, time.process_time() - start)
    return best


def monitor_costs(sc) -> dict[str, float]:
    """Per-step monitor costs over ``REPLAYS`` replays (see the module docstring)."""
    runs = [replay(sc) for _ in range(REPLAYS)]
    cost = np.min([r[0] for r in runs], axis=0)
    changed = runs[0][1]
    if any(not np.array_equal(r[1], changed) for r in runs):
        raise RuntimeError(f"{sc.name}: the replays saw different predictions")
    full = np.min([r[2][changed] for r in runs], axis=0)
    same = cost[~changed]
    out = {
        "steps": float(cost.size),
        "changed steps": float(changed.sum()),
        "median, unchanged": float(np.median(same)),
        "max, unchanged": float(same.max()),
        "plan's initial evaluation": min(r[3] for r in runs),
        "max, any step": float(cost.max()),
        "every obstacle changed": min(r[4] for r in runs),
    }
    if changed.any():
        out |= {
            "median, changed": float(np.median(cost[changed])),
            "max, changed": float(cost[changed].max()),
            "full evaluation, median": float(np.median(full)),
        }
    return out


def main(name: str = "valet-a") -> None:
    sc = scenarios.load(name)
    model = Unicycle(sc.dt)
    x, u = np.array(sc.ego.start), np.array([1.0, 0.1])
    baseline = per_call(lambda: model.next_state(x, u), 2000)

    world = World(sc, seed=0)
    for _ in range(60):  # mid-task, with obstacles seen and a history to copy
        world.step([2.0, 0.0])
    stepper = World(sc, seed=0)
    step = per_call(lambda: stepper.step([2.0, 0.0]), 150)
    perceive = per_call(world.perceive, 2000)
    perception = world.perceive()
    signals = per_call(lambda: perception.signals(sc.n_samples), 2000)
    demo = sc.demonstrations()[0]
    ego = per_call(lambda: ego_signals(demo, sc.ego), 2000)
    geometry = per_call(lambda: check_trajectory(sc, sc.times, demo), 20)
    monitor = monitor_costs(sc)

    print(f"scenario {name}: {len(sc.obstacles)} obstacles, {sc.n_samples} samples, dt = {sc.dt} s")
    print(f"  baseline RK4 step           {baseline * 1e6:8.1f} us")
    rows = [
        ("World.step", step),
        ("World.perceive", perceive),
        ("Perception.signals(n)", signals),
        ("perceive + signals", perceive + signals),
        (f"ego_signals (task, {sc.ego.discs} discs)", ego),
        ("check_trajectory (task)", geometry),
    ]
    for label, cost in rows:
        print(
            f"  {label:<27} {cost * 1e6:8.1f} us  = {cost / baseline:6.1f} x baseline, "
            f"{100 * cost / sc.dt:6.3f} % of a {sc.dt} s step"
        )
    print(
        f"  monitor, replay of the first demonstration: {monitor['steps']:.0f} steps, "
        f"{monitor['changed steps']:.0f} with a changed prediction (CPU time, best of {REPLAYS})"
    )
    for label, cost in monitor.items():
        if label not in ("steps", "changed steps"):
            print(f"    {label:<30} {cost * 1e3:7.3f} ms  = {100 * cost / sc.dt:6.3f} % of a step")


if __name__ == "__main__":
    main(*sys.argv[1:])
