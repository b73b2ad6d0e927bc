"""How often does one plan of the whole task succeed, and what does the timing search add?

On randomized variants of each scenario (``Scenario.variant(seed)``: obstacle offsets and
speeds, start offsets, within the ranges the scenario file declares), one ``nlp`` plan of the
whole task from the start, with the true obstacle motion as known signals, (a) from the nominal
HSMM reference only, (b) with the Bayesian timing search when (a) misses the margin, and (c)
with ``Problem.solve``'s generic global search (cross-entropy sampling) instead of (b).
Success = exact robustness > 0 and the shapely check finds no collision, no forbidden entry and
the goal reached. Also the objective's trade-off: robustness weight / margin against tracking.

    python benchmarks/planner_success.py [--scenarios valet-a,valet-b] [--variants 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import scenarios
from mpc_stl.planners import NLPPlanner, NLPSettings, PlanRequest
from mpc_stl.references import fit_demonstrations
from mpc_stl.verify import check_trajectory
from mpc_stl.world import true_signals


def plan_once(scenario, model, settings: NLPSettings):
    planner = NLPPlanner(scenario, model, settings)
    request = PlanRequest(0, scenario.ego.start[None, :], np.zeros((0, 2)), true_signals(scenario))
    start = time.perf_counter()
    plan = planner.plan(request)
    elapsed = time.perf_counter() - start
    report = check_trajectory(scenario, scenario.times, plan.x)
    return plan, report, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="valet-a,valet-b")
    parser.add_argument("--variants", type=int, default=20)
    parser.add_argument("--tradeoff-only", action="store_true", help="skip the success rates")
    args = parser.parse_args()
    configs = {
        "nominal only": NLPSettings(screen_budget=1, solve_budget=1),
        "with timing search": NLPSettings(),
        "with generic search": NLPSettings(search="sampling"),
    }
    for name in [] if args.tradeoff_only else args.scenarios.split(","):
        base = scenarios.load(name)
        print(f"\n== {name}: {args.variants} randomized variants, one whole-task plan each")
        print(
            f"{'configuration':>20} {'success':>8} {'robust>0':>9} {'geometry ok':>12} "
            f"{'median [s]':>11} {'p95 [s]':>8} {'median rho':>11}"
        )
        for label, settings in configs.items():
            ok = robust = geo = 0
            times, rhos = [], []
            for seed in range(args.variants):
                scenario = base.variant(seed) if seed else base
                model = fit_demonstrations(scenario.demonstrations(seed=seed), 8, seed=seed)
                plan, report, elapsed = plan_once(scenario, model, settings)
                robust += plan.robustness > 0
                geo += report.ok
                ok += plan.robustness > 0 and report.ok
                times.append(elapsed)
                rhos.append(plan.robustness)
            n = args.variants
            print(
                f"{label:>20} {ok / n:>8.0%} {robust / n:>9.0%} {geo / n:>12.0%} "
                f"{np.median(times):>11.3f} {np.percentile(times, 95):>8.3f} "
                f"{np.median(rhos):>11.3f}"
            )

    scenario = scenarios.load(args.scenarios.split(",")[0])
    model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
    print(f"\n== objective trade-off on {scenario.name} (one plan from the start, with search)")
    print(f"{'rob. weight':>11} {'margin':>7} {'robustness':>11} {'tracking':>9} {'time [s]':>9}")
    for weight in (10.0, 100.0, 1000.0):
        for margin in (0.05, 0.1, 0.3):
            settings = NLPSettings(robustness_weight=weight, margin=margin)
            plan, _, elapsed = plan_once(scenario, model, settings)
            print(
                f"{weight:>11g} {margin:>7g} {plan.robustness:>11.3f} "
                f"{plan.info['tracking_cost']:>9.3f} {elapsed:>9.3f}"
            )


if __name__ == "__main__":
    main()
