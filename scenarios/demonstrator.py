"""The scripted demonstrator: a pure-pursuit driver of the ego's vehicle model, human-like.

Each demonstration drives from one declared start through the (jittered) via-points to the
goal, with a speed profile that reaches the goal around ``arrival_time``: it slows down in
curves (so the pure-pursuit turn rate stays within limits) and brakes into the goal, and its
speed wobbles slowly around the plan. Moving obstacles are ignored, as the paper recorded its
demonstrations without them. The pure-pursuit curvature and the speed become the model's inputs
(``VehicleModel.command``), pass through its limits (``VehicleModel.limit``) and are integrated
by its ``dynamics``, exactly as the world does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_stl.vehicles import VehicleModel

_SPACING = 0.05  # m between resampled path points
_STOP_DISTANCE = 0.05  # m from the goal at which the driver stops


def _resample(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense polyline points and their arc lengths."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, arc[-1], max(int(arc[-1] / _SPACING), 2) + 1)
    return np.column_stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])]), s


@dataclass(frozen=True)
class Demonstrator:
    """The scripted human driver: N starts, shared via-points, timing and noise levels."""

    starts: np.ndarray  # (N, 3)
    via: np.ndarray  # (K, 2)
    arrival_time: float
    lookahead: float
    seed: int
    start_position_noise: float
    start_heading_noise: float
    via_noise: float
    speed_noise: float

    def demonstrate(
        self, vehicle: VehicleModel, goal: np.ndarray, duration: float, n_samples: int, seed: int
    ) -> list[np.ndarray]:
        """One demonstration per declared start, ``(n_samples, nx + nu)``: states, inputs."""
        rng = np.random.default_rng(seed)
        out = []
        for start in self.starts:
            pose = start + np.concatenate(
                [
                    rng.normal(0.0, self.start_position_noise, 2),
                    rng.normal(0.0, self.start_heading_noise, 1),
                ]
            )
            via = self.via + rng.normal(0.0, self.via_noise, self.via.shape)
            arrival = min(self.arrival_time * (1.0 + rng.normal(0.0, self.speed_noise)), duration)
            wobble = (self.speed_noise, rng.uniform(4.0, 8.0), rng.uniform(0.0, 2 * np.pi))
            out.append(_drive(self, vehicle, goal, n_samples, pose, via, arrival, wobble))
        return out


def _drive(
    demo: Demonstrator,
    vehicle: VehicleModel,
    goal: np.ndarray,
    n: int,
    start: np.ndarray,
    via: np.ndarray,
    arrival: float,
    wobble: tuple[float, float, float],
) -> np.ndarray:
    dt = vehicle.dt
    heading = np.array([np.cos(goal[2]), np.sin(goal[2])])
    beyond = goal[:2] + 2.0 * demo.lookahead * heading
    path, arc = _resample(np.vstack([start[:2], via, goal[:2], beyond]))
    s_goal = arc[np.argmin(np.hypot(*(path - goal[:2]).T))]
    accel = vehicle.limits.rate_low[0] * dt, vehicle.limits.rate_high[0] * dt
    brake = 0.5 * abs(vehicle.limits.rate_low[0])
    v_max = vehicle.limits.high[0]
    amplitude, period, phase = wobble

    nx = vehicle.nx
    out = np.zeros((n, nx + vehicle.nu))
    state, u = start.astype(float), vehicle.rest()
    index = 0
    for k in range(n):
        out[k, :nx] = state
        t = k * dt
        window = slice(index, min(index + 200, len(path)))
        index += int(np.argmin(np.hypot(*(path[window] - state[:2]).T)))
        remaining = s_goal - arc[index]
        if remaining < _STOP_DISTANCE:
            target_v, curvature = 0.0, 0.0
        else:
            ahead = min(np.searchsorted(arc, arc[index] + demo.lookahead), len(path) - 1)
            dx, dy = path[ahead] - state[:2]
            alpha = np.arctan2(
                np.sin(np.arctan2(dy, dx) - state[2]), np.cos(np.arctan2(dy, dx) - state[2])
            )
            planned = 1.2 * remaining / max(arrival - t, 1.0)
            planned *= 1.0 + amplitude * np.sin(2 * np.pi * t / period + phase)
            curvature = 2 * np.sin(alpha) / demo.lookahead
            curve = vehicle.curve_speed(curvature)
            target_v = min(planned, curve, np.sqrt(2 * brake * remaining), v_max)
        v = np.clip(target_v, u[0] + accel[0], u[0] + accel[1])  # the speed it will have
        u = vehicle.limit(vehicle.command(v, curvature), u)
        out[k, nx:] = u
        if k + 1 < n:
            state = vehicle.dynamics.next_state(state, u)
    out[-1, nx:] = out[-2, nx:]
    return out
