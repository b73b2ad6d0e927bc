"""The project's ``nlp`` planner against the paper's method, on the paper's two scenarios.

For each scenario, in one run: the nlp planner's build time and its first plan (the first
cycle's request: what the sensor sees at t = 0), median of ``--repeats`` runs, as a share of
the 5 s cycle (goal <= 5 %); a single plan of the whole 20 s task from the start (true obstacle
motion as the known signals) by each planner: planning time, the ratio paper / nlp, the exact
space robustness of the plan and the geometric check. Then the receding-horizon case: the
paper's 4 cycles per planner (each plan's time, their ratio, and the whole run's planning time,
plans the loop rejected and planned again included), and the nlp planner every 0.5 s with its
budget as a hard limit (rows stopped by the budget, rows over it, the median and p95 of the
warm re-plans). Last, the NLP solvers side by side on the same single plan.

    python benchmarks/planner_vs_paper.py [--scenarios valet-a,valet-b] [--solvers ipopt,sqpmethod,fatrop]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import scenarios
from mpc_stl.planners import NLPPlanner, NLPSettings, PlanRequest, make_planner
from mpc_stl.receding import RunSettings, run
from mpc_stl.references import fit_demonstrations
from mpc_stl.verify import check_trajectory
from mpc_stl.world import World, true_signals

CYCLE_S = 5.0  # the paper's scenarios: 20 s in 4 cycles


def single_plan(planner, scenario) -> tuple[float, object]:
    request = PlanRequest(0, scenario.ego.start[None, :], np.zeros((0, 2)), true_signals(scenario))
    start = time.perf_counter()
    plan = planner.plan(request)
    return time.perf_counter() - start, plan


def first_plan(scenario, model, repeats: int) -> None:
    """Build time and the first cycle's plan, each repeat from a fresh planner state."""
    start = time.perf_counter()
    planner = NLPPlanner(scenario, model)
    build = time.perf_counter() - start
    start = time.perf_counter()
    NLPPlanner(scenario.variant(1), model)  # same structure: the built solver is shared
    shared = time.perf_counter() - start
    sizes = planner.problem.sizes(planner.settings.encoding)
    print(
        f"\n== {scenario.name}: NLP {sizes['variables']} variables ({sizes['states']} states, "
        f"{sizes['inputs']} inputs, {sizes['auxiliaries']} STL auxiliaries, 1 margin), "
        f"{sizes['constraints']} constraints, KKT system {sizes['kkt_rows']} rows"
    )
    world = World(scenario, seed=0)
    request = PlanRequest(
        0, world.states, world.inputs, world.perceive().signals(scenario.n_samples)
    )
    times, plans = [], []
    for _ in range(repeats):
        planner._previous = None  # forget the last plan: every repeat is a first plan
        plans.append(planner.plan(request))
        times.append(plans[-1].planning_time)
    median = float(np.median(times))
    iterations = [p.info.get("iterations", 0) for p in plans]
    print(
        f"\n== {scenario.name}: nlp build {build:.2f} s, {shared:.2f} s for a variant in the same "
        f"process (solver shared; goal <= 1 s); first plan median {median:.3f} s of "
        f"{repeats} (min {min(times):.3f}, max {max(times):.3f}) = "
        f"{100 * median / CYCLE_S:.1f} % of the {CYCLE_S:g} s cycle (goal <= 5 %); "
        f"IPOPT iterations {iterations}; robustness {plans[-1].robustness:+.3f}"
    )


def geometry_ok(scenario, plan) -> str:
    report = check_trajectory(scenario, scenario.times, plan.x)
    return "ok" if report.ok else ("collision" if report.collision else "not ok")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="valet-a,valet-b")
    parser.add_argument("--repeats", type=int, default=5, help="first plans per scenario")
    parser.add_argument(
        "--solvers",
        default="ipopt,sqpmethod",
        help="NLP solvers to compare; fatrop is left out by default: in its general mode (the "
        "STL auxiliaries defeat its OCP structure detection) one valet-a plan takes minutes",
    )
    args = parser.parse_args()
    for name in args.scenarios.split(","):
        scenario = scenarios.load(name)
        model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
        first_plan(scenario, model, args.repeats)
        print(f"\n== {name}: single plan of the whole task from the start")
        print(f"{'planner':>8} {'time [s]':>9} {'robustness':>11} {'geometry':>9} {'evals':>6}")
        times = {}
        for planner_name in ("nlp", "paper"):
            planner = make_planner(planner_name, scenario, model)
            elapsed, plan = single_plan(planner, scenario)
            times[planner_name] = elapsed
            print(
                f"{planner_name:>8} {elapsed:>9.3f} {plan.robustness:>11.3f} "
                f"{geometry_ok(scenario, plan):>9} {plan.evaluations:>6}"
            )
        print(
            f"ratio paper / nlp planning time: {times['paper'] / times['nlp']:.1f}x (goal >= 50x)"
        )

        print("receding horizon, the paper's 4 cycles: planning time per cycle [s]")
        per_cycle = {}
        for planner_name in ("nlp", "paper"):
            result = run(scenario, make_planner(planner_name, scenario, model), RunSettings())
            per_cycle[planner_name] = np.array([c.optimization_time_s for c in result.cycles])
            print(
                f"{planner_name:>8} {np.array2string(per_cycle[planner_name], precision=3)} "
                f"spec {result.spec_robustness:+.3f} collision {result.geometry.collision}"
            )
        totals = {name: float(times.sum()) for name, times in per_cycle.items()}
        print(
            f"whole run: planning time paper {totals['paper']:.2f} s in "
            f"{len(per_cycle['paper'])} plans, nlp {totals['nlp']:.3f} s in "
            f"{len(per_cycle['nlp'])}: {totals['paper'] / totals['nlp']:.1f}x (goal >= 50x; "
            "a plan the loop rejects is planned again, and those plans count)"
        )
        if len(per_cycle["paper"]) == len(per_cycle["nlp"]):
            ratio = per_cycle["paper"] / per_cycle["nlp"]
            print(
                f"ratio paper / nlp per cycle: {np.array2string(ratio, precision=1)}; "
                f"median {np.median(ratio):.1f}x, replans (cycles 2-4) "
                f"{np.median(ratio[1:]):.1f}x (goal >= 50x)"
            )
        else:  # a rejected plan: the loop brakes and re-plans every retry period
            ratio = np.median(per_cycle["paper"]) / np.median(per_cycle["nlp"])
            print(
                f"ratio paper / nlp of the median planning time: {ratio:.1f}x (goal >= 50x; "
                f"{len(per_cycle['paper'])} vs {len(per_cycle['nlp'])} plans: retries while "
                "braking)"
            )

        planner = NLPPlanner(scenario, model)
        result = run(scenario, planner, RunSettings(mode="periodic", period=0.5))
        replans = np.array([c.optimization_time_s for c in result.cycles[1:]])
        stopped = sum(c.timed_out for c in result.cycles)
        over = sum(c.optimization_time_s > c.cycle_duration_s for c in result.cycles)
        print(
            f"periodic 0.5 s, budget a hard limit: {len(result.cycles)} rows, {stopped} stopped "
            f"by the budget, {over} over it (first plan {result.cycles[0].optimization_time_s:.3f}"
            f" s); warm re-plans: median {1e3 * np.median(replans):.1f} ms, p95 "
            f"{1e3 * np.percentile(replans, 95):.1f} ms (goal: median <= 20 ms, p95 <= 50 ms); "
            f"spec {result.spec_robustness:+.3f}, collision {result.geometry.collision}, "
            f"goal {result.geometry.reached_goal}"
        )

        print(f"{'solver':>10} {'time [s]':>9} {'robustness':>11} {'status'}")
        for solver in args.solvers.split(","):
            planner = NLPPlanner(scenario, model, NLPSettings(solver=solver))
            elapsed, plan = single_plan(planner, scenario)
            print(f"{solver:>10} {elapsed:>9.3f} {plan.robustness:>11.3f} {plan.status}")


if __name__ == "__main__":
    main()
