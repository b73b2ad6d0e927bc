"""Geometric verification of an executed trajectory with shapely polygons.

Independent of the STL path on purpose (no signals, no inflation, no robustness): the ego
rectangle at every pose, sub-stepped between samples, is compared with the obstacle rectangles
on their true motion at the same times and with the map regions. A spec that holds must imply a
clean report here; any disagreement is a bug in one of the two paths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from mpc_stl.errors import SignalError
from scenarios.model import Scenario, rectangles


@dataclass(frozen=True, eq=False)
class GeometryReport:
    """Outcome of ``check_trajectory``; times are seconds from the task start.

    ``clearance[id]`` is the footprint distance to each obstacle at every checked time
    (0 when touching or overlapping); ``forbidden_entries[region]`` and ``red_entries[light]``
    are ``(start, end)`` intervals of checked times with the ego overlapping a forbidden region,
    or the light's region while the light is red. ``ok``: no collision, no entry, goal reached.
    """

    times: np.ndarray
    collision: bool
    collision_time: float | None
    collision_obstacle: str | None
    clearance: dict[str, np.ndarray]
    min_clearance_m: float
    forbidden_entries: dict[str, list[tuple[float, float]]]
    red_entries: dict[str, list[tuple[float, float]]]
    reached_goal: bool
    goal_covered: bool = True  # the final footprint lies inside the goal region
    goal_heading_error: float = 0.0  # radians, final heading - goal heading, in [-pi, pi]

    def goal_verdict(self, heading_tolerance: float, region: str) -> str:
        """``yes``, or ``no`` with the goal condition(s) that failed."""
        if self.reached_goal:
            return "yes"
        reasons = []
        if not self.goal_covered:
            reasons.append(f"footprint not inside {region!r}")
        if abs(self.goal_heading_error) > heading_tolerance:
            reasons.append(
                f"heading off by {np.degrees(abs(self.goal_heading_error)):.1f} deg "
                f"> {np.degrees(heading_tolerance):.1f} deg tolerance"
            )
        return "no" + (f" ({'; '.join(reasons)})" if reasons else "")

    @property
    def ok(self) -> bool:
        entries = any(self.forbidden_entries.values()) or any(self.red_entries.values())
        return not self.collision and not entries and self.reached_goal

    def collides_with(self, obstacle_id: str) -> bool:
        return bool(np.any(self.clearance[obstacle_id] <= 0.0))

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-time arrays)."""
        return {
            "ok": self.ok,
            "collision": self.collision,
            "collision_time": self.collision_time,
            "collision_obstacle": self.collision_obstacle,
            "min_clearance_m": self.min_clearance_m,
            "min_clearance_per_obstacle_m": {k: float(v.min()) for k, v in self.clearance.items()},
            "forbidden_entries": self.forbidden_entries,
            "red_entries": self.red_entries,
            "reached_goal": self.reached_goal,
            "goal_covered": self.goal_covered,
            "goal_heading_error_deg": float(np.degrees(self.goal_heading_error)),
        }


def _intervals(times: np.ndarray, flags: np.ndarray) -> list[tuple[float, float]]:
    """Maximal runs of True as ``(first time, last time)``."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(times[a]), float(times[b])) for a, b in zip(starts, ends, strict=True)]


def substep(times: np.ndarray, states: np.ndarray, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``x, y`` and unwrapped ``theta`` at ``substeps`` per interval."""
    frac = np.arange(substeps) / substeps
    fine = (times[:-1, None] + np.diff(times)[:, None] * frac).ravel()
    fine = np.append(fine, times[-1])
    poses = np.column_stack([states[:, 0], states[:, 1], np.unwrap(states[:, 2])])
    return fine, np.column_stack([np.interp(fine, times, poses[:, i]) for i in range(3)])


def clearance_to(ego, states: np.ndarray, footprints: np.ndarray) -> np.ndarray:
    """``(n_obstacles, m)`` distances (m, 0 on contact) between the ego footprint at poses
    ``states[:, :3]`` ``(m, >= 3)`` and obstacle shapes ``footprints`` ``(n_obstacles, m)``."""
    footprint = rectangles(np.asarray(states, dtype=float)[:, :3], ego.length, ego.width)
    return shapely.distance(footprint[None, :], footprints)


def check_trajectory(
    scenario: Scenario, times: np.ndarray, states: np.ndarray, *, substeps: int = 4
) -> GeometryReport:
    """Check ego poses ``states[:, :3]`` at ``times`` against obstacles, regions and the goal."""
    times = np.asarray(times, dtype=float)
    states = np.asarray(states, dtype=float)
    if times.ndim != 1 or states.ndim != 2 or states.shape[0] != times.size or states.shape[1] < 3:
        raise SignalError(
            f"check_trajectory needs times (n,) and states (n, >=3); got {times.shape} and {states.shape}"
        )
    if times.size < 2 or np.any(np.diff(times) <= 0) or not np.all(np.isfinite(states[:, :3])):
        raise SignalError("check_trajectory needs >= 2 increasing times and finite states")
    if substeps < 1:
        raise SignalError(f"substeps must be >= 1, got {substeps}")
    ego = scenario.ego
    fine, poses = substep(times, states[:, :3], substeps)
    footprint = rectangles(poses, ego.length, ego.width)

    clearance = {
        obs.id: shapely.distance(footprint, rectangles(obs.poses(fine), obs.length, obs.width))
        for obs in scenario.obstacles
    }
    hit = np.array(list(clearance.values())).reshape(len(clearance), fine.size) <= 0.0
    collision = bool(hit.any())
    first = int(np.argmax(hit.any(axis=0))) if collision else None

    forbidden = {
        name: _intervals(fine, shapely.intersects(footprint, scenario.regions[name]))
        for name, kind in scenario.region_kinds.items()
        if kind == "forbidden"
    }
    red = {
        light.id: _intervals(
            fine, shapely.intersects(footprint, scenario.regions[light.region]) & light.is_red(fine)
        )
        for light in scenario.lights
    }
    final = rectangles(states[-1:, :3], ego.length, ego.width)[0]
    heading_error = float(np.angle(np.exp(1j * (states[-1, 2] - ego.goal[2]))))
    covered = bool(scenario.regions[ego.goal_region].covers(final))
    reached = covered and abs(heading_error) <= ego.heading_tolerance
    return GeometryReport(
        times=fine,
        collision=collision,
        collision_time=None if first is None else float(fine[first]),
        collision_obstacle=None
        if first is None
        else scenario.obstacles[int(np.argmax(hit[:, first]))].id,
        clearance=clearance,
        min_clearance_m=float(min((c.min() for c in clearance.values()), default=np.inf)),
        forbidden_entries=forbidden,
        red_entries=red,
        reached_goal=reached,
        goal_covered=covered,
        goal_heading_error=heading_error,
    )
