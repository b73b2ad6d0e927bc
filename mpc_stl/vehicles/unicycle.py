"""The unicycle (differential drive): inputs speed ``v`` and turn rate ``omega``.

``x' = v cos theta``, ``y' = v sin theta``, ``theta' = omega``. ``[ego]`` keys: ``v`` (m/s),
``omega`` (rad/s), ``accel`` (m/s^2), ``omega_rate`` (rad/s^2).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_stl.dynamics import unicycle_rhs
from mpc_stl.vehicles.base import Parameter, VehicleModel


class UnicycleModel(VehicleModel):
    """Differential-drive ego; see the module docstring."""

    name = "unicycle"
    input_names = ("v", "omega")
    input_keys = ("v", "omega")
    rate_keys = ("accel", "omega_rate")
    parameters = (
        Parameter("v", "m/s"),
        Parameter("omega", "rad/s"),
        Parameter("accel", "m/s^2"),
        Parameter("omega_rate", "rad/s^2"),
    )

    def _rhs(self, state: ca.SX, control: ca.SX) -> ca.SX:
        return unicycle_rhs(state, control)

    def command(self, speed: float, curvature: float) -> np.ndarray:
        return np.array([speed, speed * curvature])

    def curve_speed(self, curvature: float) -> float:
        return float(self.limits.high[1] / max(abs(curvature), 1e-9))

    def inputs_along(self, poses: np.ndarray) -> np.ndarray:
        omega = np.diff(poses[:, 2]) / self.dt
        u = np.column_stack([self._speeds_along(poses, self.dt), omega])
        return np.clip(u, self.limits.low, self.limits.high)
