"""World step, perception and runtime-monitor cost, as a share of one 0.1 s control step
(printed, not asserted).

The monitor rows time ``receding._Policy.watch`` at step 60 on a plan that triggers nothing
(the ego standing at its start, clear of every obstacle; the common case): the step when the
perception is the one the plan was verified on (clearance only), and the step when it changed
(clearance + the exact whole-task robustness).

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
from mpc_stl.receding import RunSettings, _Policy, verify
from mpc_stl.verify import check_trajectory
from mpc_stl.world import World, ego_signals


def per_call(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - start) / repeats)
    return best


def monitor_costs(sc) -> tuple[float, float]:
    """Seconds per ``watch`` at step 60 of standing still: with the perception the plan was
    verified on, and with those bounds perturbed (so the robustness is recomputed)."""
    vehicle = sc.ego.vehicle
    world = World(sc, seed=0)
    for _ in range(60):
        world.step(vehicle.rest())
    policy = _Policy(sc.formula(), world, RunSettings())
    perception = world.perceive()
    x = np.tile(world.ego_state, (sc.n_samples, 1))
    u = np.tile(vehicle.rest(), (sc.n_samples - 1, 1))
    check = verify(policy.formula, world, x, u, perception.signals(sc.n_samples), RunSettings())
    bounds = perception.bounds(sc.n_samples)
    policy._execute(x, u, check, bounds, braking=False)
    if policy.watch() is not None:
        raise RuntimeError(f"{sc.name}: standing at the start triggers the monitor")
    same = per_call(policy.watch, 200)

    def changed() -> None:
        policy._bounds = bounds + 1.0
        policy.watch()

    return same, per_call(changed, 20)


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
    watch_same, watch_changed = monitor_costs(sc)

    print(f"scenario {name}: {len(sc.obstacles)} obstacles, {sc.n_samples} samples, dt = {sc.dt} s")
    print(f"  baseline RK4 step           {baseline * 1e6:8.1f} us")
    rows = [
        ("World.step", step),
        ("World.perceive", perceive),
        ("Perception.signals(n)", signals),
        ("perceive + signals", perceive + signals),
        (f"ego_signals (task, {sc.ego.discs} discs)", ego),
        ("check_trajectory (task)", geometry),
        ("monitor step, same view", watch_same),
        ("monitor step, new view", watch_changed),
    ]
    for label, cost in rows:
        print(
            f"  {label:<27} {cost * 1e6:8.1f} us  = {cost / baseline:6.1f} x baseline, "
            f"{100 * cost / sc.dt:6.3f} % of a {sc.dt} s step"
        )


if __name__ == "__main__":
    main(*sys.argv[1:])
