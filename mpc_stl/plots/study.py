"""Figures of a comparison study: success rates, planning-time and robustness distributions.

Each function takes the study's cell records (``mpc_stl.study`` format) and returns a
matplotlib ``Figure`` built without pyplot. One panel per scenario, one box / bar per
``planner:solver`` in grid order, so the figures read like the report's tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from scipy.stats import binomtest

from mpc_stl.atomic import save_figure

FIGURES = ("success_rate", "planning_time", "robustness")
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")


def _grouped(records: Sequence[dict]) -> dict[str, dict[str, list[dict]]]:
    """scenario -> config -> records, both in first-seen order."""
    out: dict[str, dict[str, list[dict]]] = {}
    for record in records:
        row = record["row"]
        config = f"{row['planner']}:{row['solver']}"
        out.setdefault(row["scenario"], {}).setdefault(config, []).append(record)
    return out


def _configs(groups: dict[str, dict[str, list[dict]]]) -> list[str]:
    return list(dict.fromkeys(c for per_scenario in groups.values() for c in per_scenario))


def _panels(
    records: Sequence[dict], height: float = 3.6
) -> tuple[Figure, list[str], list[tuple[Axes, dict[str, list[dict]]]]]:
    """A figure with one titled panel per scenario, the configurations in grid order, and
    each panel with its scenario's records per configuration."""
    groups = _grouped(records)
    n = len(groups)
    fig = Figure(figsize=(max(4.5, 3.8 * n), height), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, scenario in zip(axes, groups, strict=True):
        ax.set_title(scenario)
    return fig, _configs(groups), list(zip(axes, groups.values(), strict=True))


def success_figure(records: Sequence[dict]) -> Figure:
    """Success rate per configuration with 95 % Wilson intervals (errored runs count as
    failures); the run count is printed on each bar."""
    fig, configs, panels = _panels(records)
    for ax, per_config in panels:
        for i, config in enumerate(configs):
            group = per_config.get(config, [])
            if not group:
                continue
            k = sum(bool(r["row"]["success"]) for r in group)
            rate = k / len(group)
            ci = binomtest(k, len(group)).proportion_ci(method="wilson")
            colour = _COLOURS[i % len(_COLOURS)]
            ax.bar(i, rate, color=colour, alpha=0.8)
            ax.errorbar(
                i, rate, yerr=[[rate - ci.low], [ci.high - rate]], color="k", capsize=4, lw=1
            )
            ax.text(i, 0.02, f"{k}/{len(group)}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(len(configs)), configs, rotation=20, ha="right")
        ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    fig.axes[0].set_ylabel("success rate (95 % Wilson CI)")
    return fig


def _boxes(ax: Axes, data: list[np.ndarray], configs: list[str], jitter_seed: int = 0) -> None:
    """Box plots with the individual values overlaid (small studies hide nothing)."""
    rng = np.random.default_rng(jitter_seed)
    present = [i for i, values in enumerate(data) if values.size]
    if present:
        ax.boxplot(
            [data[i] for i in present],
            positions=present,
            widths=0.5,
            showfliers=False,
            medianprops={"color": "k"},
        )
    for i in present:
        colour = _COLOURS[i % len(_COLOURS)]
        x = i + rng.uniform(-0.15, 0.15, data[i].size)
        ax.scatter(x, data[i], s=9, color=colour, alpha=0.6, zorder=3)
    ax.set_xticks(range(len(configs)), configs, rotation=20, ha="right")
    ax.set_xlim(-0.6, len(configs) - 0.4)


def planning_time_figure(records: Sequence[dict]) -> Figure:
    """Per-cycle planning time of every completed run (log scale), with the cycle budget."""
    fig, configs, panels = _panels(records)
    for ax, per_config in panels:
        data = [
            np.concatenate([r["cycle_times_s"] for r in per_config.get(c, [])] or [[]])
            for c in configs
        ]
        _boxes(ax, data, configs)
        budgets = np.concatenate(
            [r["cycle_budgets_s"] for group in per_config.values() for r in group] or [[]]
        )
        if budgets.size:
            ax.axhline(np.median(budgets), color="#d62728", ls="--", lw=1, label="cycle budget")
            ax.legend(loc="lower right", fontsize=8)
        ax.set_yscale("log")
        ax.grid(axis="y", which="both", alpha=0.3)
    fig.axes[0].set_ylabel("planning time per cycle [s]")
    return fig


def robustness_figure(records: Sequence[dict]) -> Figure:
    """Whole-task spec robustness of every completed run; > 0 means the spec holds."""
    fig, configs, panels = _panels(records)
    for ax, per_config in panels:
        data = [
            np.array(
                [
                    r["row"]["spec_robustness"]
                    for r in per_config.get(c, [])
                    if r["row"]["status"] == "ok"
                ],
                dtype=float,
            )
            for c in configs
        ]
        _boxes(ax, data, configs)
        ax.axhline(0.0, color="#d62728", lw=1)
        ax.grid(axis="y", alpha=0.3)
    fig.axes[0].set_ylabel("spec robustness (space)")
    return fig


def save_study_figures(records: Sequence[dict], directory: Path) -> dict[str, Path]:
    """Write the three figures as PNG into ``directory``; returns name -> path."""
    directory.mkdir(parents=True, exist_ok=True)
    makers = {
        "success_rate": success_figure,
        "planning_time": planning_time_figure,
        "robustness": robustness_figure,
    }
    paths = {}
    for name in FIGURES:
        path = directory / f"{name}.png"
        save_figure(makers[name](records), path, dpi=120)  # never a half-written figure
        paths[name] = path
    return paths
