"""The kinematic bicycle (the car model of IR-SIM's Ackermann robots): inputs speed ``v`` and
steering angle ``steer``.

``x' = v cos theta``, ``y' = v sin theta``, ``theta' = v tan(steer) / wheelbase``, with the pose
at the footprint's centre. ``[ego]`` keys: ``wheelbase`` (m), ``v`` (m/s), ``steer`` (rad),
``accel`` (m/s^2), ``steer_rate`` (rad/s). Steering is bounded below 90 degrees, so the
tangent stays finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.validate import number
from mpc_stl.vehicles.base import Parameter, VehicleModel

MAX_STEER = 1.5  # rad: below pi / 2, where tan(steer) is infinite


@dataclass(frozen=True, eq=False)
class BicycleModel(VehicleModel):
    """Car-like ego; see the module docstring."""

    name = "bicycle"
    input_names = ("v", "steer")
    input_keys = ("v", "steer")
    rate_keys = ("accel", "steer_rate")
    parameters = (
        Parameter("wheelbase", "m", interval=False),
        Parameter("v", "m/s"),
        Parameter("steer", "rad", largest=MAX_STEER),
        Parameter("accel", "m/s^2"),
        Parameter("steer_rate", "rad/s"),
    )

    wheelbase: float = 2.7

    def __post_init__(self) -> None:
        number(self.wheelbase, "wheelbase", positive=True, unit="m")
        super().__post_init__()
        if np.max(np.abs([self.limits.low[1], self.limits.high[1]])) > MAX_STEER:
            raise ProblemError(f"bicycle: steering must stay within +-{MAX_STEER} rad")

    def _rhs(self, state: ca.SX, control: ca.SX) -> ca.SX:
        theta, v, steer = state[2], control[0], control[1]
        return ca.vertcat(v * ca.cos(theta), v * ca.sin(theta), v * ca.tan(steer) / self.wheelbase)

    def brake_target(self, u_prev: np.ndarray) -> np.ndarray:
        """Stop with the wheels held where they are, so the car stays on its current arc."""
        return np.array([0.0, float(np.asarray(u_prev)[1])])

    def command(self, speed: float, curvature: float) -> np.ndarray:
        return np.array([speed, np.arctan(self.wheelbase * curvature)])

    def curve_speed(self, curvature: float) -> float:
        """Turning at standstill is impossible; speed is only limited by how fast the wheels
        reach the curvature's angle from straight: the time to steer covers 1 m of path."""
        angle = abs(np.arctan(self.wheelbase * curvature))
        return float(self.limits.rate_high[1] / max(angle, 1e-9))

    @property
    def max_curvature(self) -> float:
        """``tan(steer) / wheelbase`` at the smaller steering bound (so both turning directions
        reach it): 1 / the turning radius."""
        steer = min(abs(self.limits.low[1]), abs(self.limits.high[1]))
        return float(np.tan(steer) / self.wheelbase)

    def inputs_along(self, poses: np.ndarray) -> np.ndarray:
        v = self._speeds_along(poses, self.dt)
        step = v * self.dt
        turn = np.diff(poses[:, 2])
        steer = np.arctan2(self.wheelbase * turn * np.sign(step), np.abs(step))
        u = np.column_stack([v, steer])
        return np.clip(u, self.limits.low, self.limits.high)
