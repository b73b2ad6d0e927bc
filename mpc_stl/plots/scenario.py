"""The scenario map (paper Fig. 3 style): regions, obstacles with motion, start, goal, demos.

``draw_map(ax, scenario, t)`` draws on any axes so that run plots can overlay trajectories;
``scenario_figure`` is the stand-alone figure written by ``mpc-stl scenarios show``.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch

from scenarios.model import Scenario, rectangles

# kind -> (face colour, edge colour, hatch, z-order)
_REGION_STYLE = {
    "lane": ("#eeeeee", "#bbbbbb", None, 0),
    "forbidden": ("#fbe3e3", "#d62728", "//", 1),
    "junction": ("none", "#d62728", "xx", 2),
    "waiting": ("none", "#2ca02c", "\\\\", 2),
    "slot": ("#e6f0fa", "#1f77b4", None, 1),
    "crosswalk": ("#ffffff", "#888888", "||", 1),
}
_EGO = "#1f77b4"
_OBSTACLE = "#d62728"


def _patch(ax: Axes, polygon, **style) -> None:
    ax.add_patch(PolygonPatch(np.asarray(polygon.exterior.coords), closed=True, **style))


def draw_map(ax: Axes, scenario: Scenario, t: float | None = None) -> None:
    """Regions, obstacles at time ``t`` (default 0) with motion arrows and paths, lights,
    the ego's start footprint and the goal diamond; sets limits and equal aspect."""
    t = 0.0 if t is None else float(t)
    for name, polygon in scenario.regions.items():
        face, edge, hatch, z = _REGION_STYLE[scenario.region_kinds[name]]
        _patch(ax, polygon, facecolor=face, edgecolor=edge, hatch=hatch, lw=0.8, zorder=z)
        if scenario.region_kinds[name] != "lane":
            minx, _, _, maxy = polygon.bounds
            ax.annotate(
                name,
                (minx, maxy),
                xytext=(3, -3),
                textcoords="offset points",
                ha="left",
                va="top",
                fontsize=7,
                color=edge,
                zorder=6,
                bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 0.5},
            )
    times = scenario.times
    for obs in scenario.obstacles:
        pose = obs.poses(t)
        box = rectangles(pose, obs.length, obs.width)[0]
        _patch(ax, box, facecolor=_OBSTACLE, edgecolor="black", lw=0.6, alpha=0.85, zorder=4)
        ax.annotate(
            obs.id,
            pose[0, :2],
            xytext=(0, 7),
            textcoords="offset points",
            ha="center",
            fontsize=7,
            zorder=7,
        )
        if obs.is_static:
            continue
        path = obs.poses(times)
        ax.plot(path[:, 0], path[:, 1], ls=":", color=_OBSTACLE, lw=1.0, zorder=3)
        upcoming = obs.motion.velocity(times[times >= t])
        moving = np.flatnonzero(np.hypot(*upcoming.T) > 0)
        if moving.size:  # arrow: the next velocity it will have, scaled to 1.5 s of travel
            ax.annotate(
                "",
                xy=pose[0, :2] + 1.5 * upcoming[moving[0]],
                xytext=pose[0, :2],
                zorder=5,
                arrowprops={"arrowstyle": "-|>", "color": _OBSTACLE, "lw": 1.5},
            )
    for light in scenario.lights:
        minx, miny, _, maxy = scenario.regions[light.region].bounds
        colour = "#d62728" if light.is_red(t)[0] else "#2ca02c"
        ax.plot(minx, maxy + 0.8, "o", ms=8, color=colour, mec="black", zorder=7)
        spans = ", ".join(f"{a:g}-{b:g} s" for a, b in light.red)
        ax.annotate(
            f"{light.id}: red {spans}",
            (minx, maxy + 0.8),
            xytext=(6, -3),
            textcoords="offset points",
            fontsize=7,
            zorder=7,
            bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 0.5},
        )
    ego = scenario.ego
    start = rectangles(ego.start[None, :], ego.length, ego.width)[0]
    _patch(ax, start, facecolor=_EGO, edgecolor="black", lw=0.6, alpha=0.9, zorder=5)
    goal = rectangles(ego.goal[None, :], ego.length, ego.width)[0]
    _patch(ax, goal, facecolor="none", edgecolor=_EGO, ls="--", lw=0.8, zorder=5)
    ax.plot(*ego.goal[:2], "D", ms=8, color="gold", mec="black", zorder=8, label="goal")
    minx, miny, maxx, maxy = scenario.bounds.bounds
    ax.set_xlim(minx, maxx)
    ax.set_ylim(miny, maxy)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def scenario_figure(
    scenario: Scenario, demonstrations: Sequence[np.ndarray] | None = None, t: float | None = None
) -> Figure:
    """The map with the demonstrations (paper Fig. 3 style)."""
    minx, miny, maxx, maxy = scenario.bounds.bounds
    width = 11.0
    fig, ax = plt.subplots(figsize=(width, max(3.0, width * (maxy - miny) / (maxx - minx)) + 0.8))
    draw_map(ax, scenario, t)
    for i, demo in enumerate(demonstrations or ()):
        ax.plot(
            demo[:, 0],
            demo[:, 1],
            color=_EGO,
            lw=1.0,
            alpha=0.8,
            zorder=6,
            label="demonstrations" if i == 0 else None,
        )
        ax.plot(*demo[0, :2], "o", ms=3, color=_EGO, zorder=6)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{scenario.name}: {scenario.description}", fontsize=9)
    fig.tight_layout()
    return fig
