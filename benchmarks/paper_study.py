"""The paper-versus-nlp study of docs/paper.md: one table and one figure from its parts.

    python benchmarks/paper_study.py --budget runs/paper-budget/results.json [more.json]
        --single-nlp runs/single-nlp
        --cycles "runs/cycles-paper-1x=paper, cycles, x1" "runs/cycles-nlp=nlp, cycles" ...
        [--out docs/study-paper]

The single-cycle ``paper`` rows come from ``benchmarks/paper_budget.py``'s ``results.json`` files
(one seeded search per variant, read off at each budget: the plan the planner returns with that
budget; a (scenario, variant, budget) in two files counts once); every other
row from an ``mpc-stl compare`` study's ``results.csv`` (a multi-cycle study's command is in its
``report.md``), given as ``DIR=LABEL``. Writes ``OUT/summary.md`` (the table, also printed) and ``OUT/paper-study.png``
(success per configuration and the spread of the spec robustness).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mpc_stl.atomic import save_figure, write_text


def _flag(value: str | bool) -> bool:
    return value is True or value == "True"


def budget_rows(files: list[Path]) -> list[dict]:
    """Single-cycle ``paper`` runs: one per scenario x variant x budget."""
    found = {}
    for path in files:
        data = json.loads(path.read_text())
        per_eval = data["s_per_eval"]
        for r in data["rows"]:
            found[(r["scenario"], r["seed"], r["budget"])] = {
                "scenario": r["scenario"],
                "config": f"paper, single, {r['budget']} reproductions",
                "success": r["success"],
                "collision": r["collision"],
                "reached_goal": r["reached_goal"],
                "spec_robustness": r["spec_robustness"],
                "seconds": per_eval[f"{r['scenario']}_s{r['seed']}"] * r["budget"],
            }
    return list(found.values())


def study_rows(folder: Path, label: str | None = None) -> list[dict]:
    """The cells of a compare study (``results.csv``); an errored cell is a failure (no
    robustness or time of its own), as in the study's report."""
    with (folder / "results.csv").open() as f:
        cells = list(csv.DictReader(f))
    rows = []
    for c in cells:
        ok = c["status"] == "ok"
        rows.append(
            {
                "scenario": c["scenario"],
                "config": label or f"{c['planner']}, {c['mode']} ({folder.name})",
                "error": not ok,
                "success": ok and _flag(c["success"]),
                "collision": ok and _flag(c["collision"]),
                "reached_goal": ok and _flag(c["reached_goal"]),
                "spec_robustness": float(c["spec_robustness"]) if ok else np.nan,
                "seconds": float(c["planning_time_s"]) if ok else np.nan,
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    """Markdown: one line per scenario x configuration."""
    lines = [
        "| scenario | configuration | variants (errors) | success | collisions | goal reached "
        "| spec robustness: median [min, max] | planning time per run: median |",
        "|---|---|---:|---:|---:|---:|---|---:|",
    ]
    keys = list(dict.fromkeys((r["scenario"], r["config"]) for r in rows))
    for scenario, config in sorted(keys, key=lambda k: k[0]):
        mine = [r for r in rows if (r["scenario"], r["config"]) == (scenario, config)]
        n, errors = len(mine), sum(r.get("error", False) for r in mine)
        rob = np.array([r["spec_robustness"] for r in mine])
        rob, seconds = rob[np.isfinite(rob)], [r["seconds"] for r in mine if not r.get("error")]
        count = {key: sum(bool(r[key]) for r in mine) for key in ("success", "collision")}
        goal = sum(bool(r["reached_goal"]) for r in mine)
        lines.append(
            f"| {scenario} | {config} | {n} ({errors}) | {count['success']} / {n} "
            f"({100 * count['success'] / n:.0f} %) | {count['collision']} | {goal} "
            f"| {_spread(rob)} | {np.median(seconds) if seconds else np.nan:.1f} s |"
        )
    return "\n".join(lines)


def _spread(values: np.ndarray) -> str:
    """Median [min, max] of ``values``, or n/a when there are none."""
    if not values.size:
        return "n/a"
    return f"{np.median(values):+.3f} [{values.min():+.2f}, {values.max():+.2f}]"


def figure(rows: list[dict], out: Path) -> None:
    scenarios = sorted({r["scenario"] for r in rows})
    configs = list(dict.fromkeys(r["config"] for r in rows))
    fig, axes = plt.subplots(len(scenarios), 2, figsize=(13, 3.2 * len(scenarios)), squeeze=False)
    for i, scenario in enumerate(scenarios):
        success, spreads = [], []
        for config in configs:
            mine = [r for r in rows if (r["scenario"], r["config"]) == (scenario, config)]
            success.append(100 * np.mean([r["success"] for r in mine]) if mine else np.nan)
            spreads.append([r["spec_robustness"] for r in mine])
        y = np.arange(len(configs))
        axes[i, 0].barh(
            y, success, color=["C1" if c.startswith("paper") else "C0" for c in configs]
        )
        axes[i, 0].set_yticks(y, configs, fontsize=8)
        axes[i, 0].set_xlim(0, 100)
        axes[i, 0].set_xlabel("success (%)")
        axes[i, 0].set_title(scenario)
        for j, values in enumerate(spreads):
            jitter = np.random.default_rng(j).uniform(-0.2, 0.2, len(values))
            axes[i, 1].plot(
                values,
                j + jitter,
                ".",
                alpha=0.5,
                color="C1" if configs[j].startswith("paper") else "C0",
            )
        axes[i, 1].set_xscale("symlog", linthresh=0.1)
        axes[i, 1].axvline(0.0, color="k", lw=0.8)
        axes[i, 1].set_yticks(y, [""] * len(configs))
        axes[i, 1].set_xlabel("spec robustness of the run (space, exact; symlog)")
        axes[i, 1].grid(alpha=0.3)
    fig.suptitle("paper vs nlp on the randomized variants: success and robustness per run")
    fig.tight_layout()
    save_figure(fig, out / "paper-study.png", dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=Path, nargs="+", required=True)
    parser.add_argument("--single-nlp", type=Path, required=True)
    parser.add_argument("--cycles", nargs="*", default=[], metavar="DIR=LABEL")
    parser.add_argument("--out", type=Path, default=Path("docs/study-paper"))
    args = parser.parse_args()
    rows = budget_rows(args.budget) + study_rows(args.single_nlp, "nlp, single")
    for given in args.cycles:
        folder, _, label = given.partition("=")
        rows += study_rows(Path(folder), label or None)
    args.out.mkdir(parents=True, exist_ok=True)
    text = table(rows)
    write_text(args.out / "summary.md", text + "\n")
    figure(rows, args.out)
    print(text)


if __name__ == "__main__":
    main()
