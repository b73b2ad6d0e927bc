"""Figures of docs/paper.md from ``benchmarks/paper_budget.py``'s output.

    python benchmarks/paper_figures.py [--data runs/paper-budget ...] [--out docs/images]

``paper-budget.png``: the plan's exact spec robustness against the evaluation budget (filled
markers: success) and the best reward of the search against the evaluations made.
``paper-crossing.png``: valet-a as written (seed 0): the ego's x over time for every candidate
of the largest search (grey) and the plan of each budget, over the band where an ego in the
aisle meets the crossing car; and when each candidate enters and leaves that band. Also printed:
the conflict in numbers (the band, the car's window, the HSMM's state means and nominal state
entry times, the fastest the vehicle can clear the band from rest).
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
from mpc_stl.references import fit_demonstrations
from mpc_stl.world import true_signals


def conflict(scenario) -> dict:
    """Where (ego centre x) and when an ego in the lane meets the crossing car."""
    signals = true_signals(scenario)
    t = scenario.times
    lane_y = scenario.ego.start[1]
    reach = float(np.max(np.abs(scenario.ego.vehicle.disc_offsets)))
    inside = (signals["crossing_ylb"] < lane_y) & (lane_y < signals["crossing_yub"])
    return {
        "window_s": [float(t[inside][0]), float(t[inside][-1])],
        "band_m": [
            float(np.min(signals["crossing_xlb"][inside])) - reach,
            float(np.max(signals["crossing_xub"][inside])) + reach,
        ],
    }


def conflict_analysis() -> dict:
    """valet-a's conflict in numbers: band, window, HSMM states, the fastest clearing."""
    scenario = scenarios.load("valet-a")
    out = conflict(scenario)
    model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
    start = scenario.ego.vehicle.features(scenario.ego.start[:3])
    seq = model.state_sequence(scenario.n_samples, start=start)
    entries = np.flatnonzero(np.diff(seq)) + 1
    vehicle, dt = scenario.ego.vehicle, scenario.dt
    x, u, k = scenario.ego.start[:3].copy(), vehicle.rest(), 0
    while x[0] <= out["band_m"][1]:  # full acceleration along the lane from rest
        u = vehicle.limit(np.array([vehicle.u_bounds[1][0], 0.0]), u)
        x, k = vehicle.dynamics.next_state(x, u), k + 1
    return out | {
        "state_mean_x_m": np.round(model.means_[:, 0], 2).tolist(),
        "state_duration_s": np.round(model.duration_means_ * dt, 2).tolist(),
        "state_entry_s": {int(seq[e]): round(float(e * dt), 1) for e in entries},
        "fastest_clear_s": round(k * dt, 1),
    }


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
    t = scenario.times
    where = conflict(scenario)
    window = where["window_s"]
    x_lo, x_hi = where["band_m"]
    xy = traces["valet-a_s0_xy"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    ax.fill_between(window, x_lo, x_hi, color="red", alpha=0.25, label="meets the crossing car")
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
    ax.axvspan(*window, color="red", alpha=0.2, label="crossing car in the aisle")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"candidates (of {len(xy)})")
    ax.legend(fontsize=8)
    fig.suptitle("valet-a: when the paper's reproductions reach the crossing car's path")
    fig.tight_layout()
    save_figure(fig, out / "paper-crossing.png", dpi=110)
    plt.close(fig)
    stats = {
        "entry_s": [float(np.nanmin(entry)), float(np.nanmax(entry))],
        "leave_s": [float(np.nanmin(leave)), float(np.nanmax(leave))],
        "clear_before": int(np.sum(leave < window[0])),
        "enter_after": int(np.sum(entry > window[-1])),
        "candidates": len(xy),
    }
    print(json.dumps(stats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, nargs="+", default=[Path("runs/paper-budget")])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    args = parser.parse_args()
    rows = [r for d in args.data for r in json.loads((d / "results.json").read_text())["rows"]]
    print(json.dumps(conflict_analysis()))
    traces = {k: v for d in args.data for k, v in np.load(d / "traces.npz").items()}
    budget_figure(rows, traces, args.out)
    if "valet-a_s0_xy" in traces:
        crossing_figure(rows, traces, args.out)


if __name__ == "__main__":
    main()
