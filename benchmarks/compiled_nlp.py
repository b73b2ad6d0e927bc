"""The nlp planner with its NLP compiled (mpc_stl.problem.compiled) against CasADi's virtual
machine, per scenario, in one run.

For each scenario: the planner's build without a library (``compiled=no``); the compile
(``compiled=yes`` into the cache, skipped when the cache already holds the library); the build
with the warm cache, in a fresh process (so nothing built in this one is reused); the first
plan (the first cycle's request), the two back-ends interleaved, median of ``--repeats``; the
warm re-plans of an untimed periodic run (0.5 s) by fresh planners, CPU time per plan. Ratios VM / compiled.

    python benchmarks/compiled_nlp.py [--scenarios valet-a,valet-b] [--repeats 5]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

import scenarios
from mpc_stl.planners import NLPPlanner, NLPSettings, PlanRequest
from mpc_stl.problem.compiled import cache_dir
from mpc_stl.receding import RunSettings, run
from mpc_stl.references import fit_demonstrations
from mpc_stl.world import World

_FRESH_BUILD = """
import sys, time
import scenarios
from mpc_stl.planners import NLPPlanner
from mpc_stl.references import fit_demonstrations
scenario = scenarios.load(sys.argv[1]).variant(1)
model = fit_demonstrations(scenario.demonstrations(seed=1), 8, seed=1)
start = time.perf_counter()
planner = NLPPlanner(scenario, model)
print(time.perf_counter() - start, planner.problem.library())
"""


def build(scenario, model, compiled: str) -> tuple[float, NLPPlanner]:
    start = time.perf_counter()
    planner = NLPPlanner(scenario, model, NLPSettings(compiled=compiled))
    return time.perf_counter() - start, planner


def first_plans(planners: dict, scenario, repeats: int) -> dict[str, list[float]]:
    world = World(scenario, seed=0)
    request = PlanRequest(
        0, world.states, world.inputs, world.perceive().signals(scenario.n_samples)
    )
    times: dict[str, list[float]] = {name: [] for name in planners}
    for _ in range(repeats):
        for name, planner in planners.items():
            planner._previous = None  # every repeat a first plan
            plan = planner.plan(request)
            times[name].append(plan.planning_time)
    return times


def warm_replans(planner: NLPPlanner, scenario) -> np.ndarray:
    """CPU seconds of each re-plan after the first, untimed periodic 0.5 s."""
    spent: list[float] = []
    plan = planner.plan

    def timed(request):
        start = time.process_time()
        out = plan(request)
        spent.append(time.process_time() - start)
        return out

    planner.plan = timed
    try:
        run(scenario, planner, RunSettings(mode="periodic", period=0.5, timed=False))
    finally:
        del planner.plan
    return np.array(spent[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="valet-a,valet-b")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"cache: {cache_dir()}")
    for name in args.scenarios.split(","):
        scenario = scenarios.load(name)
        model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
        vm_build, vm = build(scenario, model, "no")
        compile_s, compiled = build(scenario, model, "yes")
        library = compiled.problem.library()
        fresh = subprocess.run(
            [sys.executable, "-c", _FRESH_BUILD, name], capture_output=True, text=True, check=True
        ).stdout.split()
        print(
            f"\n== {name}: build {vm_build:.2f} s without a library; compile + build "
            f"{compile_s:.1f} s ({'library ' + str(library) if library else 'NOT compiled'}); "
            f"a variant's build in a fresh process with the warm cache {float(fresh[0]):.2f} s "
            f"(goal <= 1 s; loaded {fresh[1]})"
        )
        times = first_plans({"vm": vm, "compiled": compiled}, scenario, args.repeats)
        med = {key: float(np.median(value)) for key, value in times.items()}
        print(
            f"first plan median of {args.repeats}: vm {med['vm']:.3f} s, compiled "
            f"{med['compiled']:.3f} s, ratio {med['vm'] / med['compiled']:.2f}x (goal <= 0.25 s)"
        )
        warm = {  # fresh planners (the solver shared): not the state the first plans left
            key: warm_replans(build(scenario, model, mode)[1], scenario)
            for key, mode in (("vm", "no"), ("compiled", "auto"))
        }
        print(
            "warm re-plans (periodic 0.5 s, untimed), CPU per plan: "
            + ", ".join(
                f"{key} median {1e3 * np.median(v):.1f} ms p95 {1e3 * np.percentile(v, 95):.1f} ms"
                for key, v in warm.items()
            )
            + f"; ratio of the medians {np.median(warm['vm']) / np.median(warm['compiled']):.2f}x"
            " (goal: median <= 20 ms, p95 <= 50 ms)"
        )


if __name__ == "__main__":
    main()
