"""True obstacle motion: pure, vectorised functions of time (what the world simulates).

Every model maps an array of times (seconds from the task start) to poses ``(n, 3)``
(``x, y, theta``) and velocities ``(n, 2)`` (``vx, vy``). The planner never sees these models:
it perceives poses and velocities and predicts them (``scenarios.model.Prediction``: constant
velocity by default), so a model that turns or stops makes a point prediction wrong, as in real
traffic.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


def _times(times: np.ndarray | float) -> np.ndarray:
    return np.atleast_1d(np.asarray(times, dtype=float))


@dataclass(frozen=True)
class Static:
    """An obstacle that never moves."""

    x: float
    y: float
    theta: float
    kind: str = field(default="static", init=False)

    def pose(self, times: np.ndarray | float) -> np.ndarray:
        t = _times(times)
        return np.tile([self.x, self.y, self.theta], (t.size, 1))

    def velocity(self, times: np.ndarray | float) -> np.ndarray:
        return np.zeros((_times(times).size, 2))

    def shifted(self, dx: float, dy: float) -> Static:
        return replace(self, x=self.x + dx, y=self.y + dy)

    def scaled(self, factor: float) -> Static:
        return self


@dataclass(frozen=True)
class ConstantVelocity:
    """Straight-line motion from pose ``(x, y, theta)`` at t = 0 with ``speed`` along theta."""

    x: float
    y: float
    theta: float
    speed: float
    kind: str = field(default="constant_velocity", init=False)

    def velocity(self, times: np.ndarray | float) -> np.ndarray:
        v = self.speed * np.array([np.cos(self.theta), np.sin(self.theta)])
        return np.tile(v, (_times(times).size, 1))

    def pose(self, times: np.ndarray | float) -> np.ndarray:
        t = _times(times)
        out = np.empty((t.size, 3))
        out[:, 0] = self.x + self.speed * np.cos(self.theta) * t
        out[:, 1] = self.y + self.speed * np.sin(self.theta) * t
        out[:, 2] = self.theta
        return out

    def shifted(self, dx: float, dy: float) -> ConstantVelocity:
        return replace(self, x=self.x + dx, y=self.y + dy)

    def scaled(self, factor: float) -> ConstantVelocity:
        return replace(self, speed=self.speed * factor)


@dataclass(frozen=True, eq=False)
class Waypoints:
    """Polyline motion with a speed per segment; stop-and-go through ``pauses``.

    The obstacle stands at the first point until ``start_time``, stands still during every
    pause interval ``[t0, t1]``, drives each segment at its speed heading along it, and stays at
    the last point afterwards.
    """

    points: np.ndarray  # (k, 2)
    speeds: np.ndarray  # (k - 1,)
    start_time: float = 0.0
    pauses: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (p, 2)
    kind: str = field(default="waypoints", init=False)

    def __post_init__(self) -> None:
        seg = np.diff(self.points, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        object.__setattr__(self, "_headings", np.arctan2(seg[:, 1], seg[:, 0]))
        object.__setattr__(self, "_arc", np.concatenate([[0.0], np.cumsum(lengths)]))
        durations = lengths / self.speeds
        object.__setattr__(self, "_clock", np.concatenate([[0.0], np.cumsum(durations)]))

    def _moving_time(self, t: np.ndarray) -> np.ndarray:
        """Seconds spent driving up to each time (waiting and pauses excluded)."""
        tau = np.maximum(t - self.start_time, 0.0)
        if len(self.pauses):
            a = np.maximum(self.pauses[:, 0], self.start_time)
            b = np.maximum(self.pauses[:, 1], self.start_time)
            paused = np.clip(t[:, None] - a[None, :], 0.0, (b - a)[None, :]).sum(axis=1)
            tau = tau - paused
        return tau

    def _segment(self, tau: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._clock, tau, side="right") - 1, 0, len(self.speeds) - 1)

    def pose(self, times: np.ndarray | float) -> np.ndarray:
        tau = self._moving_time(_times(times))
        s = np.interp(tau, self._clock, self._arc)
        out = np.empty((tau.size, 3))
        out[:, 0] = np.interp(s, self._arc, self.points[:, 0])
        out[:, 1] = np.interp(s, self._arc, self.points[:, 1])
        out[:, 2] = self._headings[self._segment(tau)]
        return out

    def velocity(self, times: np.ndarray | float) -> np.ndarray:
        t = _times(times)
        tau = self._moving_time(t)
        seg = self._segment(tau)
        moving = (t >= self.start_time) & (tau < self._clock[-1])
        if len(self.pauses):
            in_pause = (t[:, None] >= self.pauses[:, 0]) & (t[:, None] < self.pauses[:, 1])
            moving &= ~in_pause.any(axis=1)
        speed = np.where(moving, self.speeds[seg], 0.0)
        heading = self._headings[seg]
        return np.column_stack([speed * np.cos(heading), speed * np.sin(heading)])

    def shifted(self, dx: float, dy: float) -> Waypoints:
        return Waypoints(
            self.points + np.array([dx, dy]), self.speeds, self.start_time, self.pauses
        )

    def scaled(self, factor: float) -> Waypoints:
        return Waypoints(self.points, self.speeds * factor, self.start_time, self.pauses)


Motion = Static | ConstantVelocity | Waypoints
