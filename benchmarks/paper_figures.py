"""Figures of docs/paper.md from ``benchmarks/paper_budget.py``'s output.

    python benchmarks/paper_figures.py [--data runs/paper-budget] [--out docs/images]

``paper-budget.png``: the plan's exact spec robustness against the evaluation budget (filled
markers: success) and the best reward of the search against the evaluations made.
``paper-crossing.png``: valet-a as written (seed 0): the ego's x over time for every candidate
of the 640-reproduction search (grey) and the plan of each budget, over the band where an ego
in the aisle meets the crossing car; and when each candidate enters that band.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import scenarios
from mpc_stl.atomic import save_figure
from mpc_stl.world import true_signals


def budget_figure(rows: list[dict], traces, out: Path) -> None:
    names = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, name in enumerate(names):
        for seed in sorted({r["seed"] for r in rows if r["scenario"] == name}):
            mine = [r for r in rows if r["scenario"] == name and r["seed"] == seed]
            budgets = [r["budget"] for r in mine]
            rob = [r["spec_robustness"] for r in mine]
            colour = f"C{i}"
            axes[0].plot(budgets, rob, "-", color=colour, alpha=0.6)
            for r in mine:
                axes[0].plot(
                    r["budget"],
                    r["spec_robustness"],
                    "o",
                    color=colour,
                    mfc=colour if r["success"] else "white",
                )
            reward = traces[f"{name}_s{seed}_reward"]
            axes[1].plot(
                np.arange(1, reward.size + 1),
                np.maximum.accumulate(reward),
                color=colour,
                label=f"{name} variant {seed}",
                alpha=0.8,
            )
    for ax, label in zip(
        axes, ("plan's spec robustness (space)", "best reward (nu = 5)"), strict=True
    ):
        ax.set_xscale("log")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_xlabel("evaluation budget (reproductions)")
    axes[1].set_xlabel("evaluations made")
    axes[1].legend(fontsize=8)
    fig.suptitle("paper planner, single-cycle planning (true obstacle motion, open loop)")
    fig.tight_layout()
    save_figure(fig, out / "paper-budget.png", dpi=110)
    plt.close(fig)


def crossing_figure(rows: list[dict], traces, out: Path) -> None:
    scenario = scenarios.load("valet-a")
    signals = true_signals(scenario)
    t = scenario.times
    lane_y = scenario.ego.start[1]
    reach = float(np.max(np.abs(scenario.ego.vehicle.disc_offsets)))
    inside = (signals["crossing_ylb"] < lane_y) & (lane_y < signals["crossing_yub"])
    window = t[inside]
    x_lo = float(np.min(signals["crossing_xlb"][inside])) - reach
    x_hi = float(np.max(signals["crossing_xub"][inside])) + reach
    xy = traces["valet-a_s0_xy"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    ax.fill_between(
        [window[0], window[-1]], x_lo, x_hi, color="red", alpha=0.25, label="meets the crossing car"
    )
    for path in xy:
        ax.plot(t, path[:, 0], color="0.6", lw=0.3, alpha=0.3)
    for j, r in enumerate(r for r in rows if r["scenario"] == "valet-a" and r["seed"] == 0):
        ax.plot(
            t,
            traces[f"valet-a_s0_b{r['budget']}"][:, 0],
            color=f"C{j}",
            label=f"plan, budget {r['budget']} ({r['spec_robustness']:+.2f})",
        )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("ego x [m]")
    ax.set_ylim(0, 40)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    entry = np.array(
        [t[np.argmax(p[:, 0] >= x_lo)] if (p[:, 0] >= x_lo).any() else np.nan for p in xy]
    )
    leave = np.array(
        [t[np.argmax(p[:, 0] > x_hi)] if (p[:, 0] > x_hi).any() else np.nan for p in xy]
    )
    ax = axes[1]
    bins = np.arange(0, 20.25, 0.25)
    ax.hist(entry[np.isfinite(entry)], bins=bins, color="C0", alpha=0.7, label="enters the band")
    ax.hist(leave[np.isfinite(leave)], bins=bins, color="C1", alpha=0.7, label="leaves the band")
    ax.axvspan(window[0], window[-1], color="red", alpha=0.2, label="crossing car in the aisle")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"candidates (of {len(xy)})")
    ax.legend(fontsize=8)
    fig.suptitle("valet-a: when the paper's reproductions reach the crossing car's path")
    fig.tight_layout()
    save_figure(fig, out / "paper-crossing.png", dpi=110)
    plt.close(fig)
    stats = {
        "window_s": [float(window[0]), float(window[-1])],
        "band_m": [x_lo, x_hi],
        "entry_s": [float(np.nanmin(entry)), float(np.nanmax(entry))],
        "leave_s": [float(np.nanmin(leave)), float(np.nanmax(leave))],
        "clear_before": int(np.sum(leave < window[0])),
        "enter_after": int(np.sum(entry > window[-1])),
        "candidates": len(xy),
    }
    print(json.dumps(stats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("runs/paper-budget"))
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    args = parser.parse_args()
    rows = json.loads((args.data / "results.json").read_text())["rows"]
    traces = np.load(args.data / "traces.npz")
    budget_figure(rows, traces, args.out)
    if "valet-a_s0_xy" in traces:
        crossing_figure(rows, traces, args.out)


if __name__ == "__main__":
    main()
