"""Figures of one receding-horizon run (paper Figs. 4-5 and Table 1 as plots).

Every function takes a ``RunResult`` and returns a matplotlib ``Figure`` built without pyplot
(no global state, safe in threads and under the Agg backend). "Before optimisation" is
``RunResult.reference_trajectory`` (the planner's first candidate), "after" is the executed
trajectory; maps reuse ``draw_map``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon as PolygonPatch

from mpc_stl.plots.scenario import draw_map
from mpc_stl.receding import RunResult
from mpc_stl.verify import check_trajectory
from scenarios.model import Light, rectangles

_BEFORE = "#555555"
_AFTER = "#1f77b4"
_RED = "#d62728"
_GREEN = "#2ca02c"
_MAX_SNAPSHOTS = 6


def _map_size(result: RunResult, width: float) -> tuple[float, float]:
    minx, miny, maxx, maxy = result.scenario.bounds.bounds
    return width, max(3.0, width * (maxy - miny) / (maxx - minx)) + 0.9


def _outline(ax: Axes, polygon, colour: str, **style) -> None:
    ax.add_patch(
        PolygonPatch(
            np.asarray(polygon.exterior.coords), closed=True, fill=False, ec=colour, **style
        )
    )


def snapshot_samples(result: RunResult) -> np.ndarray:
    """Sample indices drawn on the map: the planning steps' starts and the end (at most six)."""
    n = result.times.size
    starts = [round(c.t_start / result.scenario.dt) for c in result.cycles]
    picked = np.unique(np.clip([*starts, n - 1], 0, n - 1))
    if picked.size > _MAX_SNAPSHOTS:
        picked = np.unique(np.linspace(0, n - 1, _MAX_SNAPSHOTS).round().astype(int))
    return picked


def _snapshots(ax: Axes, result: RunResult) -> None:
    """Ego and moving-obstacle footprints (outlines) at the snapshot times, labelled."""
    ego = result.scenario.ego
    for k in snapshot_samples(result)[1:]:  # t = 0 is drawn by draw_map
        pose = result.trajectory[k : k + 1, :3]
        _outline(ax, rectangles(pose, ego.length, ego.width)[0], _AFTER, lw=1.0, zorder=6)
        ax.annotate(
            f"{result.times[k]:g} s",
            pose[0, :2],
            xytext=(0, -11),
            textcoords="offset points",
            ha="center",
            fontsize=6,
            color=_AFTER,
            zorder=9,
        )
        for obs in result.scenario.obstacles:
            if obs.is_static:
                continue
            box = rectangles(result.obstacles[obs.id][k : k + 1], obs.length, obs.width)[0]
            _outline(ax, box, _RED, lw=0.8, ls="--", alpha=0.7, zorder=4)
            ax.annotate(
                f"{result.times[k]:g} s",
                result.obstacles[obs.id][k, :2],
                ha="center",
                va="center",
                fontsize=5.5,
                color=_RED,
                zorder=9,
            )


def _verdict(result: RunResult) -> str:
    spec = "satisfied" if result.spec_satisfied else "violated"
    geometry = result.geometry
    crash = (
        f"collision with {geometry.collision_obstacle} at {geometry.collision_time:g} s"
        if geometry.collision
        else f"min clearance {geometry.min_clearance_m:.2f} m"
    )
    return f"spec robustness {result.spec_robustness:+.3f} ({spec}), {crash}"


def map_figure(result: RunResult) -> Figure:
    """The map with the trajectory before (dotted) and after (solid) optimisation, and ego /
    moving-obstacle footprints at the start of every planning step."""
    fig = Figure(figsize=_map_size(result, 11.0), layout="constrained")
    ax = fig.add_subplot()
    draw_map(ax, result.scenario, t=0.0)
    ref, traj = result.reference_trajectory, result.trajectory
    ax.plot(ref[:, 0], ref[:, 1], ls=":", lw=1.6, color=_BEFORE, zorder=6, label="before opt.")
    ax.plot(traj[:, 0], traj[:, 1], lw=1.8, color=_AFTER, zorder=7, label="after opt. (executed)")
    _snapshots(ax, result)
    geometry = result.geometry
    if geometry.collision:
        k = int(np.argmin(np.abs(result.times - geometry.collision_time)))
        obs = result.scenario.obstacle(geometry.collision_obstacle)
        box = rectangles(result.obstacles[obs.id][k : k + 1], obs.length, obs.width)[0]
        _outline(ax, box, _RED, lw=1.6, zorder=9)
        ax.plot(*traj[k, :2], "X", ms=11, color=_RED, mec="black", zorder=10, label="collision")
    ax.plot([], [], ls="--", color=_RED, lw=0.8, label="moving obstacle at snapshot")
    ax.legend(loc="upper right", fontsize=7, ncols=2)
    ax.set_title(
        f"{result.scenario.name}, planner {result.planner}: {_verdict(result)}", fontsize=9
    )
    return fig


def distances_figure(result: RunResult) -> Figure:
    """Footprint distance to every obstacle over time, before (dotted) and after (solid)
    optimisation (paper Fig. 4); 0 m is a collision. Distances come from ``check_trajectory``."""
    scenario = result.scenario
    before = check_trajectory(scenario, result.times, result.reference_trajectory)
    after = result.geometry
    fig = Figure(figsize=(9.0, 4.2), layout="constrained")
    ax = fig.add_subplot()
    colours = matplotlib.colormaps["tab10"].colors
    handles = []
    for i, obs in enumerate(scenario.obstacles):
        colour = colours[i % len(colours)]
        ax.plot(before.times, before.clearance[obs.id], ls=":", lw=1.4, color=colour)
        ax.plot(after.times, after.clearance[obs.id], lw=1.6, color=colour)
        handles.append(Line2D([], [], color=colour, lw=1.6, label=obs.id))
    ax.axhline(0.0, color="black", lw=1.0)
    ax.axhspan(-1.0, 0.0, color=_RED, alpha=0.12, lw=0)
    ax.text(0.2, -0.5, "collision (distance 0 m)", fontsize=7, color=_RED, va="center")
    handles += [
        Line2D([], [], color="black", ls=":", lw=1.4, label="before opt."),
        Line2D([], [], color="black", lw=1.6, label="after opt."),
    ]
    nearest = min(
        (float(np.min(c)) for c in (*after.clearance.values(), *before.clearance.values())),
        default=0.0,
    )
    ax.set_ylim(-1.0, max(8.0, min(15.0, 3.0 * nearest)))
    ax.set_xlim(result.times[0], result.times[-1])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance ego footprint to obstacle [m]")
    ax.grid(alpha=0.3)
    ax.legend(handles=handles, loc="upper left", fontsize=7, ncols=2, bbox_to_anchor=(1.0, 1.0))
    ax.set_title(
        f"{scenario.name}: min clearance before {before.min_clearance_m:.2f} m, "
        f"after {after.min_clearance_m:.2f} m (y axis clipped)",
        fontsize=9,
    )
    return fig


def _light_track(ax: Axes, xy: np.ndarray, red: np.ndarray) -> None:
    """Plot a path red and dotted on segments that start while red, green and solid otherwise."""
    seg_red = red[:-1]
    on_red = np.append(seg_red, False) | np.insert(seg_red, 0, False)
    on_green = np.append(~seg_red, False) | np.insert(~seg_red, 0, False)
    ax.plot(*np.where(on_red[:, None], xy, np.nan).T, ls=":", lw=2.2, color=_RED, zorder=7)
    ax.plot(*np.where(on_green[:, None], xy, np.nan).T, lw=2.0, color=_GREEN, zorder=7)


def _light_panel(ax: Axes, result: RunResult, light: Light, poses: np.ndarray, title: str) -> None:
    """One map with ``poses`` (``(n, >=3)``) coloured by the light's state."""
    scenario = result.scenario
    red = light.is_red(result.times)
    xy = poses[:, :2]
    draw_map(ax, scenario, t=0.0)
    _light_track(ax, xy, red)
    turns = np.flatnonzero(red[:-1] & ~red[1:]) + 1
    for k in turns:
        ax.plot(*xy[k], "o", ms=6, color=_GREEN, mec="black", zorder=9)
        ax.annotate(
            f"green at {result.times[k]:g} s",
            xy[k],
            xytext=(0, 9),
            textcoords="offset points",
            ha="center",
            fontsize=7,
            zorder=9,
            bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 0.5},
        )
    spans = check_trajectory(scenario, result.times, poses).red_entries[light.id]
    verdict = (
        "enters " + light.region + " on red at " + ", ".join(f"{a:g}-{b:g} s" for a, b in spans)
        if spans
        else "never in " + light.region + " on red"
    )
    ax.set_title(f"{title}: {verdict}", fontsize=9)


def light_figure(result: RunResult) -> Figure | None:
    """Per traffic light, the ego path red (dotted) while the light is red and green (solid)
    while green, before (left) and after (right) optimisation (paper Fig. 5); ``None`` when
    the scenario has no lights."""
    lights = result.scenario.lights
    if not lights:
        return None
    width, height = _map_size(result, 7.0)
    fig = Figure(figsize=(2 * width, height * len(lights)), layout="constrained")
    axes = fig.subplots(len(lights), 2, squeeze=False)
    for row, light in zip(axes, lights, strict=True):
        _light_panel(row[0], result, light, result.reference_trajectory, "before opt.")
        _light_panel(row[1], result, light, result.trajectory, "after opt.")
    legend = [
        Line2D([], [], color=_RED, ls=":", lw=2.2, label="ego while the light is red"),
        Line2D([], [], color=_GREEN, lw=2.0, label="ego while the light is green"),
    ]
    fig.legend(handles=legend, loc="outside lower center", ncols=2, fontsize=8)
    return fig


def _symlog_if_wide(ax: Axes, values: np.ndarray) -> None:
    """Symmetric log scale when robustness values span orders of magnitude."""
    finite = values[np.isfinite(values)]
    if finite.size and np.abs(finite).max() > 20.0:
        ax.set_yscale("symlog", linthresh=1.0)


def robustness_figure(result: RunResult) -> Figure:
    """Per planning step: initial vs optimised robustness (left) and planning time against
    its budget (right); failed solves (robustness -inf) are marked at the bottom."""
    cycles = result.cycles
    index = np.array([c.cycle for c in cycles])
    initial = np.array([c.initial_robustness for c in cycles], dtype=float)
    optimised = np.array([c.optimized_robustness for c in cycles], dtype=float)
    fig = Figure(figsize=(10.0, 3.8), layout="constrained")
    left, right = fig.subplots(1, 2)
    left.axhline(0.0, color="black", lw=0.8)
    left.plot(index, initial, "o:", color=_BEFORE, label="initial")
    left.plot(index, optimised, "s-", color=_AFTER, label="optimised")
    failed = ~np.isfinite(optimised)
    if failed.any():
        low = np.nanmin(np.where(np.isfinite(initial), initial, np.nan), initial=0.0)
        left.plot(index[failed], np.full(failed.sum(), low), "x", ms=9, color=_RED, label="failed")
    _symlog_if_wide(left, np.concatenate([initial, optimised]))
    left.set_xlabel("planning step (cycle)")
    left.set_ylabel("spec robustness (exact)")
    left.set_title(f"whole-task robustness executed: {result.spec_robustness:+.3f}", fontsize=9)
    left.legend(fontsize=8)
    left.grid(alpha=0.3)

    spent = np.array([c.optimization_time_s for c in cycles])
    budget = np.array([c.cycle_duration_s for c in cycles])
    over = spent > budget
    right.bar(index, spent, color=np.where(over, _RED, _AFTER), label="planning time (red: over)")
    right.hlines(budget, index - 0.4, index + 0.4, color="black", lw=1.5, label="budget")
    for i, s, b in zip(index, spent, budget, strict=True):
        right.annotate(
            f"{100 * s / b:.0f}%",
            (i, s),
            xytext=(0, 2),
            textcoords="offset points",
            ha="center",
            fontsize=7,
        )
    right.set_xlabel("planning step (cycle)")
    right.set_ylabel("time [s]")
    right.set_title(f"worst share of the budget: {100 * result.worst_cycle_share:.0f}%", fontsize=9)
    right.legend(fontsize=8)
    right.grid(alpha=0.3, axis="y")
    for ax in (left, right):
        ax.set_xticks(index if index.size <= 20 else index[:: max(1, index.size // 10)])
    return fig


def write_animation(result: RunResult, path: Path, *, every: int = 4, dpi: int = 55) -> None:
    """``run.gif``: the map redrawn every ``every`` samples with obstacles at that time and the
    executed path so far, played in real time (Pillow writer)."""
    fig = Figure(figsize=_map_size(result, 8.0), layout="constrained")
    ax = fig.add_subplot()
    frames = np.unique(np.append(np.arange(0, result.times.size, every), result.times.size - 1))
    ego = result.scenario.ego
    traj = result.trajectory

    def draw(k: int) -> None:
        ax.clear()
        draw_map(ax, result.scenario, t=float(result.times[k]))
        ax.plot(*result.reference_trajectory[:, :2].T, ls=":", lw=1.2, color=_BEFORE, zorder=6)
        ax.plot(*traj[: k + 1, :2].T, lw=1.8, color=_AFTER, zorder=7)
        box = rectangles(traj[k : k + 1, :3], ego.length, ego.width)[0]
        ax.add_patch(PolygonPatch(np.asarray(box.exterior.coords), fc=_AFTER, ec="black", zorder=8))
        ax.set_title(
            f"{result.scenario.name}, planner {result.planner}: t = {result.times[k]:.1f} s"
        )

    animation = FuncAnimation(fig, draw, frames=frames)
    animation.save(path, writer=PillowWriter(fps=1.0 / (every * result.scenario.dt)), dpi=dpi)
