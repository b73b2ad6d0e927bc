"""The paper's method in single-cycle planning: success against the evaluation budget.

The paper's single-cycle planning (Sec. 3 and 4, Fig. 4): one plan at t = 0 with the
obstacles' true motion, executed open loop (``mpc-stl run --mode single``). Its Bayesian
optimisation is sequential and seeded, so the search with a budget of b reproductions is the
first b evaluations of the search with budget 640: one search per variant gives every budget.
For b in ``--budgets`` this script takes the plan the ``paper`` planner returns with budget b
(the best candidate by (reward, robustness) among the first b, stopping early at the
planner's ``target`` like the planner does), drives it open loop (its rollout is what the
world executes: the reproduction is rate-aware and the signals are the true ones) and checks it
with shapely. Also per candidate: the robustness of each top-level conjunct of the spec, so the
binding requirement is visible.

    python benchmarks/paper_budget.py [--scenarios valet-a,valet-b] [--seeds 0,1,2,3]
        [--budgets 10,40,160,640] [--jobs 2] [--out runs/paper-budget]

Writes ``OUT/results.json`` (one row per scenario x seed x budget), ``OUT/traces.npz`` (every
candidate's reward, robustness, conjunct robustness and positions; each budget's plan)
and prints the table. Each finished search is also kept in ``OUT/cases/`` and not run again,
so an interrupted run resumes where it stopped and a study grows seed range by seed range
(a kept search is used when it has a row for every one of ``--budgets``).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

import scenarios
from mpc_stl.atomic import replacing, write_text
from mpc_stl.planners.base import PlanRequest
from mpc_stl.planners.paper import PaperPlanner, PaperSettings
from mpc_stl.references import fit_demonstrations
from mpc_stl.stl.semantics import robustness
from mpc_stl.verify import check_trajectory
from mpc_stl.world import ego_signals, true_signals


def search(name: str, seed: int, settings: PaperSettings, budgets: list[int]) -> dict:
    """One search of ``max(budgets)`` reproductions on variant ``seed``; the plans of each
    budget, checked."""
    base = scenarios.load(name)
    scenario = base.variant(seed) if seed else base
    name = base.name  # a file path becomes the scenario's name
    model = fit_demonstrations(scenario.demonstrations(seed=seed), 8, seed=seed)
    planner = PaperPlanner(
        scenario, model, replace(settings, budget=max(budgets), target=None, seed=seed)
    )
    signals = true_signals(scenario)
    formula = scenario.formula()
    conjuncts = formula.children() if type(formula).__name__ == "And" else (formula,)
    candidates = []
    evaluate = planner._evaluate

    def recording(*args):
        candidate = evaluate(*args)
        candidates.append(candidate)
        return candidate

    planner._evaluate = recording
    request = PlanRequest(0, scenario.ego.start[None, :3], np.zeros((0, 2)), signals)
    started = time.perf_counter()
    planner.plan(request)
    elapsed = time.perf_counter() - started
    rewards = np.array([c.reward for c in candidates])
    robust = np.array([c.robustness for c in candidates])
    parts = np.array(
        [
            [
                robustness(
                    part,
                    dict(signals)
                    | ego_signals(np.hstack([c.x, np.vstack([c.u, c.u[-1:]])]), scenario.ego),
                    scenario.dt,
                )
                for part in conjuncts
            ]
            for c in candidates
        ]
    )
    rows, plans = [], {}
    for budget in budgets:
        best, stop = 0, min(budget, len(candidates))
        for j in range(1, stop):
            if settings.target is not None and candidates[best].reward >= settings.target:
                break
            if candidates[j].score > candidates[best].score:
                best = j
        chosen = candidates[best]
        trajectory = np.hstack([chosen.x, np.vstack([chosen.u, chosen.u[-1:]])])
        report = check_trajectory(scenario, scenario.times, trajectory)
        rows.append(
            {
                "scenario": name,
                "seed": seed,
                "budget": budget,
                "best_index": best,
                "reward": chosen.reward,
                "spec_robustness": chosen.robustness,
                "conjuncts": parts[best].tolist(),
                "collision": bool(report.collision),
                "collision_obstacle": report.collision_obstacle,
                "forbidden": sorted(k for k, v in report.forbidden_entries.items() if v),
                "reached_goal": bool(report.reached_goal),
                "success": bool(
                    report.reached_goal and not report.collision and chosen.robustness > 0
                ),
                "delta": planner._readable(chosen.delta),
            }
        )
        plans[f"{name}_s{seed}_b{budget}"] = chosen.x
    return {
        "rows": rows,
        "seconds_per_evaluation": elapsed / len(candidates),
        "trace": {
            f"{name}_s{seed}_reward": rewards,
            f"{name}_s{seed}_robustness": robust,
            f"{name}_s{seed}_conjuncts": parts,
            f"{name}_s{seed}_xy": np.array([c.x[:, :2] for c in candidates]),
        }
        | plans,
    }


def kept_search(
    folder: Path, name: str, seed: int, settings: PaperSettings, budgets: list[int]
) -> dict:
    """``search``, read from ``folder`` when it was already run with a large enough budget."""
    path = folder / f"{Path(name).stem}_s{seed}_{settings.skips}.pkl"
    if path.exists():
        with path.open("rb") as f:
            found = pickle.load(f)
        if set(budgets) <= {row["budget"] for row in found["rows"]}:
            return found | {"rows": [r for r in found["rows"] if r["budget"] in budgets]}
    started = time.perf_counter()
    found = search(name, seed, settings, budgets)
    with replacing(path) as tmp, tmp.open("wb") as f:
        pickle.dump(found, f)
    print(f"{name} seed {seed}: {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="valet-a,valet-b")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--budgets", default="10,40,160,640")
    parser.add_argument("--skips", choices=("true", "false"), default="true")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/paper-budget"))
    args = parser.parse_args()
    budgets = sorted(int(b) for b in args.budgets.split(","))
    settings = PaperSettings(skips=args.skips == "true")
    cases = [(n, int(s)) for n in args.scenarios.split(",") for s in args.seeds.split(",")]
    kept = args.out / "cases"
    kept.mkdir(parents=True, exist_ok=True)
    done = Parallel(n_jobs=args.jobs, return_as="generator")(
        delayed(kept_search)(kept, name, seed, settings, budgets) for name, seed in cases
    )
    done = list(done)
    rows = [row for d in done for row in d["rows"]]
    timing = {
        f"{d['rows'][0]['scenario']}_s{d['rows'][0]['seed']}": d["seconds_per_evaluation"]
        for d in done
    }
    write_text(
        args.out / "results.json",
        json.dumps({"settings": str(settings), "rows": rows, "s_per_eval": timing}, indent=1),
    )
    with replacing(args.out / "traces.npz") as tmp, open(tmp, "wb") as f:
        np.savez(f, **{k: v for d in done for k, v in d["trace"].items()})
    print("scenario  seed  budget  success  collision  goal  spec_rob  reward  conjuncts")
    for r in rows:
        print(
            f"{r['scenario']:8}  {r['seed']:4}  {r['budget']:6}  {r['success']!s:7}  "
            f"{(r['collision_obstacle'] or '-'):9}  {r['reached_goal']!s:5}  "
            f"{r['spec_robustness']:+.3f}  {r['reward']:+.3f}  "
            + " ".join(f"{c:+.2f}" for c in r["conjuncts"])
        )
    print("s per evaluation:", {k: round(v, 3) for k, v in timing.items()})


if __name__ == "__main__":
    main()
