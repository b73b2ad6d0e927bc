"""What every vehicle model shares: pose state, input limits, footprint disc cover, features.

A ``VehicleModel`` is the one object that knows the ego's kinematics. The scenario builds it
(``[ego] model = ...``) and every later stage asks it, never the number of inputs: the world
and the planners step its ``dynamics``, clip with ``limit``, stop with ``brake``; the HSMM
learns in its ``features`` space; the NLP reads its disc centres as outputs. A model's state
is the pose ``x, y, theta`` of the footprint's centre; its inputs are its own (``input_names``)
and are named, bounded and rate-limited in the order of ``input_keys`` / ``rate_keys``. The
first input of every model is the speed ``v`` (m/s), its first rate the acceleration.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from types import ModuleType
from typing import ClassVar

import casadi as ca
import numpy as np

from hsmm import features_to_pose, pose_to_features
from mpc_stl.dynamics import Dynamics, rk4
from mpc_stl.errors import ProblemError
from mpc_stl.validate import integer, number

STATE_NAMES = ("x", "y", "theta")
DISC_SIGNALS = ("x_disc{}", "y_disc{}")  # centre of cover disc j


@dataclass(frozen=True)
class Parameter:
    """One ``[ego]`` key of a model: an interval ``[low, high]`` (an input or its rate, which
    must contain 0 because the ego starts at rest) or a positive number."""

    key: str
    unit: str
    interval: bool = True
    largest: float | None = None  # largest magnitude allowed (None: the unit's)


@dataclass(frozen=True, eq=False)
class InputLimits:
    """Box bounds on the inputs and on their rates of change (per second), input order."""

    low: np.ndarray
    high: np.ndarray
    rate_low: np.ndarray
    rate_high: np.ndarray

    def apply(self, u: np.ndarray, u_prev: np.ndarray, dt: float) -> np.ndarray:
        """Clip ``u`` to the rate limits from ``u_prev``, then to the input bounds.

        With ``u_prev`` inside the bounds and 0 inside the rate ranges, the result satisfies
        both limits.
        """
        step = np.clip(np.asarray(u, dtype=float) - u_prev, self.rate_low * dt, self.rate_high * dt)
        return np.clip(u_prev + step, self.low, self.high)


def pose_features_casadi(x: ca.SX) -> ca.SX:
    """``(x, y, cos theta, sin theta)`` of a state ``(x, y, theta, ...)`` (CasADi)."""
    return ca.vertcat(x[0], x[1], ca.cos(x[2]), ca.sin(x[2]))


def disc_centre(x, y, theta, offset: float, lib: ModuleType):
    """Centre of the cover disc ``offset`` ahead of the pose along its heading; ``lib`` is
    ``numpy`` or ``casadi``, so the numeric and the symbolic cover are this one formula."""
    return x + offset * lib.cos(theta), y + offset * lib.sin(theta)


@dataclass(frozen=True, eq=False)
class VehicleModel(ABC):
    """A vehicle: sampled dynamics, input limits and a ``length`` x ``width`` footprint.

    The footprint is covered by ``discs`` equal discs centred on its long axis (the standard
    disc cover): disc ``j`` sits ``disc_offsets[j]`` ahead of the centre along the heading, all
    have radius ``disc_radius``, and every point of the rectangle lies in at least one of them.
    Keeping each disc centre out of an obstacle box grown by ``disc_radius`` therefore keeps
    the whole rectangle out of the obstacle.

    Subclasses set ``name``, ``input_names``, ``input_keys``, ``rate_keys``, ``parameters``
    and implement ``_rhs`` (continuous-time), ``command``, ``curve_speed`` and ``inputs_along``.
    """

    name: ClassVar[str]
    input_names: ClassVar[tuple[str, ...]]
    input_keys: ClassVar[tuple[str, ...]]  # [ego] keys of the input bounds, input order
    rate_keys: ClassVar[tuple[str, ...]]  # [ego] keys of the rate bounds, input order
    parameters: ClassVar[tuple[Parameter, ...]]  # every [ego] key the model reads
    state_names: ClassVar[tuple[str, ...]] = STATE_NAMES

    dt: float
    length: float
    width: float
    limits: InputLimits
    discs: int = 3
    dynamics: Dynamics = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt", number(self.dt, "dt", positive=True, unit="s"))
        number(self.length, "length", positive=True, unit="m")
        number(self.width, "width", positive=True, unit="m")
        integer(self.discs, "discs", minimum=1, maximum=1000)
        nu = len(self.input_names)
        for name in ("low", "high", "rate_low", "rate_high"):
            value = np.asarray(getattr(self.limits, name), dtype=float)
            if value.shape != (nu,) or not np.all(np.isfinite(value)):
                raise ProblemError(
                    f"{self.name}: limits.{name} must be {nu} finite numbers "
                    f"({', '.join(self.input_names)}), got {value}"
                )
        object.__setattr__(self, "dynamics", self._discretise())

    # ------------------------------------------------------------------ kinematics
    @property
    def nx(self) -> int:
        return self.dynamics.nx

    @property
    def nu(self) -> int:
        return self.dynamics.nu

    @property
    def signal_names(self) -> tuple[str, ...]:
        """States then inputs: the columns of a trajectory row."""
        return self.state_names + self.input_names

    @abstractmethod
    def _rhs(self, state: ca.SX, control: ca.SX) -> ca.SX:
        """Continuous-time ``d state / dt``."""

    def _discretise(self) -> Dynamics:
        """RK4 over ``dt`` of ``_rhs``, as one CasADi function (as ``dynamics.unicycle``)."""
        nx, nu = len(self.state_names), len(self.input_names)
        step = rk4(self._rhs, nx, nu, self.dt, 1, self.name)
        return Dynamics(self.state_names, self.input_names, self.dt, step)

    def describe(self) -> str:
        """One line for people: the model, its scalar parameters and input bounds."""
        units = {p.key: p.unit for p in self.parameters}
        scalars = [
            f"{p.key} {getattr(self, p.key):g} {p.unit}" for p in self.parameters if not p.interval
        ]
        bounds = [
            f"{name} in [{low:g}, {high:g}] {units[key]}"
            for name, key, low, high in zip(
                self.input_names, self.input_keys, self.limits.low, self.limits.high, strict=True
            )
        ]
        return ", ".join([self.name, *scalars, *bounds])

    # ------------------------------------------------------------------ limits
    @property
    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.limits.low.copy(), self.limits.high.copy()

    @property
    def du_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-step input change bounds (rate limits times ``dt``)."""
        return self.limits.rate_low * self.dt, self.limits.rate_high * self.dt

    def limit(self, u: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """``u`` as the vehicle applies it one ``dt`` after ``u_prev`` (rate limits, bounds)."""
        return self.limits.apply(u, u_prev, self.dt)

    def rest(self) -> np.ndarray:
        """The inputs at rest, where every run starts."""
        return np.zeros(self.nu)

    def brake_target(self, u_prev: np.ndarray) -> np.ndarray:
        """The inputs a stop aims for (default: all zero)."""
        return self.rest()

    def brake(self, u_prev: np.ndarray, n: int) -> np.ndarray:
        """``(n, nu)`` inputs that stop the vehicle as fast as the limits allow."""
        out = np.zeros((n, self.nu))
        u, target = np.array(u_prev, dtype=float), self.brake_target(u_prev)
        for i in range(n):
            u = out[i] = self.limit(target, u)
        return out

    @abstractmethod
    def command(self, speed: float, curvature: float) -> np.ndarray:
        """The inputs that drive at ``speed`` along a path of ``curvature`` (1/m)."""

    @abstractmethod
    def curve_speed(self, curvature: float) -> float:
        """The highest speed at which the vehicle follows ``curvature`` within its limits."""

    @property
    def max_curvature(self) -> float:
        """The largest path curvature (1/m) the vehicle can follow at some speed > 0; ``inf``
        (the default) for a vehicle that turns on the spot. The demonstrator drives paths
        within it."""
        return np.inf

    @abstractmethod
    def inputs_along(self, poses: np.ndarray) -> np.ndarray:
        """Inputs ``(n - 1, nu)`` that move along poses ``(n, 3)`` (clipped to the bounds)."""

    @staticmethod
    def _speeds_along(poses: np.ndarray, dt: float) -> np.ndarray:
        """Signed speeds along the heading that move between consecutive poses."""
        delta = np.diff(poses[:, :2], axis=0)
        heading = poses[:-1, 2]
        return (delta[:, 0] * np.cos(heading) + delta[:, 1] * np.sin(heading)) / dt

    # ------------------------------------------------------------------ features (HSMM)
    features: ClassVar[Callable[[np.ndarray], np.ndarray]] = staticmethod(pose_to_features)
    """States ``(..., 3)`` -> the HSMM's features ``(x, y, cos theta, sin theta)``."""
    features_casadi: ClassVar[Callable[[ca.SX], ca.SX]] = staticmethod(pose_features_casadi)
    """The same map on a CasADi state, for the NLP's and iLQR's soft reference."""
    pose: ClassVar[Callable[[np.ndarray], np.ndarray]] = staticmethod(features_to_pose)
    """The inverse: features ``(..., 4)`` -> poses ``(..., 3)``."""

    # ------------------------------------------------------------------ footprint cover
    @property
    def radius(self) -> float:
        """Circumscribed radius: every point of the footprint lies within it of the centre."""
        return float(np.hypot(self.length, self.width) / 2)

    @property
    def disc_offsets(self) -> np.ndarray:
        """``(discs,)``: ``d_j = -L/2 + L/(2n) + j L/n``, the disc centres along the heading."""
        n = self.discs
        return self.length * (2 * np.arange(n) + 1 - n) / (2 * n)  # the same, exact 0 mid-car

    @property
    def disc_radius(self) -> float:
        """``sqrt((L/(2n))^2 + (W/2)^2)``: each disc covers its ``L/n`` slice of the footprint."""
        return float(np.hypot(self.length / (2 * self.discs), self.width / 2))

    def disc_names(self) -> tuple[tuple[str, str], ...]:
        """Signal names ``(x_discj, y_discj)`` of each disc centre."""
        return tuple(
            (DISC_SIGNALS[0].format(j), DISC_SIGNALS[1].format(j)) for j in range(self.discs)
        )

    def disc_centres(self, states: np.ndarray) -> np.ndarray:
        """Disc centres ``(n, discs, 2)`` of states ``(n, >= 3)``."""
        s = np.asarray(states, dtype=float)
        x, y = disc_centre(
            s[:, None, 0], s[:, None, 1], s[:, None, 2], self.disc_offsets[None, :], np
        )
        return np.stack([x, y], axis=-1)

    def disc_outputs(self) -> dict[str, Callable[[ca.SX, ca.SX], ca.SX]]:
        """The disc centres as NLP outputs ``name -> f(x, u)`` (see ``Problem(outputs=...)``)."""
        out = {}
        for (x_name, y_name), d in zip(self.disc_names(), self.disc_offsets, strict=True):
            out[x_name] = lambda x, u, d=float(d): disc_centre(x[0], x[1], x[2], d, ca)[0]
            out[y_name] = lambda x, u, d=float(d): disc_centre(x[0], x[1], x[2], d, ca)[1]
        return out
