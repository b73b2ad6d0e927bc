"""The project's ``nlp`` planner against the paper's method, on the paper's two scenarios.

For each scenario, in one run: a single plan of the whole 20 s task from the start (true
obstacle motion as the known signals) by each planner: planning time, the ratio paper / nlp,
the exact space robustness of the plan and the geometric check. Then the receding-horizon case:
the median and p95 of warm-started re-plans of the whole task while the vehicle drives (every
0.5 s, new perception each time). Last, the NLP solvers side by side on the same single plan.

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
from mpc_stl.world import true_signals


def single_plan(planner, scenario) -> tuple[float, object]:
    request = PlanRequest(0, scenario.ego.start[None, :], np.zeros((0, 2)), true_signals(scenario))
    start = time.perf_counter()
    plan = planner.plan(request)
    return time.perf_counter() - start, plan


def geometry_ok(scenario, plan) -> str:
    report = check_trajectory(scenario, scenario.times, plan.x)
    return "ok" if report.ok else ("collision" if report.collision else "not ok")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="valet-a,valet-b")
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
        ratio = per_cycle["paper"] / per_cycle["nlp"]
        print(
            f"ratio paper / nlp per cycle: {np.array2string(ratio, precision=1)}; "
            f"median {np.median(ratio):.1f}x, replans (cycles 2-4) "
            f"{np.median(ratio[1:]):.1f}x (goal >= 50x)"
        )

        planner = NLPPlanner(scenario, model)
        result = run(scenario, planner, RunSettings(mode="periodic", period=0.5))
        replans = np.array([c.optimization_time_s for c in result.cycles[1:]])
        print(
            f"warm-started re-plans of the whole task every 0.5 s ({replans.size}): median "
            f"{1e3 * np.median(replans):.1f} ms, p95 {1e3 * np.percentile(replans, 95):.1f} ms "
            f"(goal: median <= 50 ms); run spec robustness {result.spec_robustness:.3f}, "
            f"collision {result.geometry.collision}"
        )

        print(f"{'solver':>10} {'time [s]':>9} {'robustness':>11} {'status'}")
        for solver in args.solvers.split(","):
            planner = NLPPlanner(scenario, model, NLPSettings(solver=solver))
            elapsed, plan = single_plan(planner, scenario)
            print(f"{solver:>10} {elapsed:>9.3f} {plan.robustness:>11.3f} {plan.status}")


if __name__ == "__main__":
    main()
