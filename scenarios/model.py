"""The scenario as immutable data: map regions, ego, obstacles, lights, spec, demonstrator.

Units: metres, seconds, radians inside the program (the TOML files write angles in degrees).
``Scenario`` is what every later stage reads; build it with ``scenarios.load``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely

from mpc_stl.vehicles import VehicleModel
from scenarios.demonstrator import Demonstrator
from scenarios.motion import Motion

if TYPE_CHECKING:
    from mpc_stl.stl.ast import Formula

BOUND_SUFFIXES = ("xlb", "xub", "ylb", "yub")
REGION_KINDS = ("lane", "forbidden", "junction", "waiting", "slot", "crosswalk")
FAR_AWAY = 1e3  # metres: where obstacles that were never perceived are exported
PREDICTIONS = ("constant_velocity", "route", "reachable")
"""How the world predicts a perceived obstacle (docs/safety.md says what each guarantees)."""


@dataclass(frozen=True)
class Prediction:
    """How a perceived obstacle is predicted, and the limits the ``reachable`` model assumes.

    ``constant_velocity``: the last observed pose moves on with the last observed velocity.
    ``route``: the last observed speed carried along the obstacle's known route (its waypoint
    polyline; a straight line for other motions). ``reachable``: the constant-velocity centre,
    grown by every displacement that the declared ``max_speed`` and ``max_accel`` allow since
    the observation (up to the scenario's prediction horizon, then held), around the disc
    that holds the footprint at any heading."""

    model: str = "constant_velocity"
    max_speed: float | None = None  # m/s, reachable only
    max_accel: float | None = None  # m/s^2, reachable only

    def growth(
        self, ahead: np.ndarray, speed: np.ndarray, horizon: float, lag: float = 0.0
    ) -> np.ndarray:
        """Radius (m) of the set around the nominal centre ``ahead`` seconds after the
        observation: ``min(max_accel (tau^2 / 2 + lag tau), (max_speed + |v0|) tau)`` with
        ``tau`` capped at ``horizon``; zero for the point models.

        ``lag`` (s) is how old the observed velocity ``v0`` may be (a sensor that reports the
        velocity of the step just executed sees a change one sample late): the true velocity
        then differs from ``v0`` by at most ``max_accel lag``, which adds ``max_accel lag tau``.
        The speed bound holds whatever ``v0`` is."""
        if self.model != "reachable":
            return np.zeros(np.broadcast(ahead, speed).shape)
        tau = np.clip(ahead, 0.0, horizon)
        drift = self.max_accel * (0.5 * tau**2 + lag * tau)
        return np.minimum(drift, (self.max_speed + np.abs(speed)) * tau)


def aabb_half_extents(
    length: float, width: float, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes in x and y of the axis-aligned box around a rotated rectangle."""
    c, s = np.abs(np.cos(theta)), np.abs(np.sin(theta))
    return 0.5 * (length * c + width * s), 0.5 * (length * s + width * c)


def bounds_from_poses(
    poses: np.ndarray, length: float | np.ndarray, width: float | np.ndarray, inflate: float
) -> np.ndarray:
    """``(..., 4)``: ``xlb, xub, ylb, yub`` of the footprints' AABBs grown by ``inflate``.

    ``poses`` is ``(..., 3)``; ``length`` and ``width`` broadcast against ``poses[..., 0]``.
    """
    hx, hy = aabb_half_extents(length, width, poses[..., 2])
    hx, hy = hx + inflate, hy + inflate
    x, y = poses[..., 0], poses[..., 1]
    return np.stack([x - hx, x + hx, y - hy, y + hy], axis=-1)


def rectangles(poses: np.ndarray, length: float, width: float) -> np.ndarray:
    """Shapely polygons (vectorised) of rectangles of the given size at poses ``(n, 3)``."""
    local = 0.5 * np.array([[length, width], [-length, width], [-length, -width], [length, -width]])
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    xs = poses[:, 0:1] + c * local[:, 0] - s * local[:, 1]
    ys = poses[:, 1:2] + s * local[:, 0] + c * local[:, 1]
    return shapely.polygons(np.stack([xs, ys], axis=-1))


@dataclass(frozen=True)
class Ego:
    """The controlled vehicle: its model (kinematics, limits, footprint and its disc cover, see
    ``mpc_stl.vehicles``), start and goal poses ``(x, y, theta)`` and the goal's tolerances."""

    vehicle: VehicleModel
    start: np.ndarray
    goal: np.ndarray
    goal_region: str
    heading_tolerance: float

    @property
    def length(self) -> float:
        return self.vehicle.length

    @property
    def width(self) -> float:
        return self.vehicle.width

    @property
    def discs(self) -> int:
        return self.vehicle.discs

    @property
    def radius(self) -> float:
        return self.vehicle.radius

    @property
    def disc_radius(self) -> float:
        return self.vehicle.disc_radius

    def disc_names(self) -> tuple[tuple[str, str], ...]:
        return self.vehicle.disc_names()

    def signal_names(self) -> tuple[str, ...]:
        """The ego's signals: states, inputs, then ``x_disc0, y_disc0, ...``."""
        discs = tuple(name for pair in self.disc_names() for name in pair)
        return self.vehicle.signal_names + discs


@dataclass(frozen=True)
class Obstacle:
    """A rectangle of ``length`` x ``width`` whose centre and heading follow ``motion``.

    ``known`` obstacles are map knowledge (parked cars on a valet-parking map): the planner
    gets their true pose from the start, whatever the sensor range. The others are only known
    once perceived, and predicted by ``prediction``. Default (``None``): known if static.
    """

    id: str
    length: float
    width: float
    motion: Motion
    known: bool | None = None
    prediction: Prediction = field(default_factory=Prediction)

    def __post_init__(self) -> None:
        if self.known is None:
            object.__setattr__(self, "known", self.is_static)

    @property
    def is_static(self) -> bool:
        return self.motion.kind == "static"

    @property
    def half_diagonal(self) -> float:
        """Radius of the disc around the centre that holds the footprint at any heading."""
        return 0.5 * float(np.hypot(self.length, self.width))

    def route(self) -> np.ndarray | None:
        """The known route ``(k, 2)`` (waypoint motion), or ``None``."""
        return getattr(self.motion, "points", None)

    def poses(self, times: np.ndarray | float) -> np.ndarray:
        return self.motion.pose(times)

    def bounds(self, times: np.ndarray | float, inflate: float) -> np.ndarray:
        """Inflated AABB ``(n, 4)`` at the true poses."""
        return bounds_from_poses(self.motion.pose(times), self.length, self.width, inflate)

    def signal_names(self) -> tuple[str, ...]:
        return tuple(f"{self.id}_{s}" for s in BOUND_SUFFIXES)


@dataclass(frozen=True)
class Light:
    """A traffic light guarding ``region``; red during each ``[start, end)`` of ``red``."""

    id: str
    region: str
    red: tuple[tuple[float, float], ...]

    def is_red(self, times: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(times, dtype=float))[:, None]
        red = np.asarray(self.red, dtype=float).reshape(-1, 2)
        return ((t >= red[:, 0]) & (t < red[:, 1])).any(axis=1)

    def signal(self, times: np.ndarray | float, dt: float) -> np.ndarray:
        """``ID_red`` samples: 1.0 when red at any time in ``(t - dt, t + dt)``, else 0.0.

        The one-sample dilation makes the sampled rule sound between samples: if the light is
        red anywhere between two samples, both samples read red.
        """
        t = np.atleast_1d(np.asarray(times, dtype=float))[:, None]
        red = np.asarray(self.red, dtype=float).reshape(-1, 2)
        eps = 1e-9 * dt  # sample times carry rounding errors
        hit = (red[:, 0] < t + dt - eps) & (red[:, 1] > t - dt + eps)
        return hit.any(axis=1).astype(float)


@dataclass(frozen=True)
class Randomize:
    """Uniform ranges ``(low, high)`` for ``Scenario.variant``: ego start and obstacles."""

    start: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # x, y, heading
    obstacles: Mapping[str, Mapping[str, tuple[float, float]]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded, validated scenario. ``definitions`` holds the automatic and the file's own
    named sub-formulas (text); ``formula()`` parses the spec with all of them."""

    name: str
    description: str
    path: Path | None
    dt: float
    duration: float
    cycles: int
    sensor_range: float
    position_noise: float
    speed_noise: float
    bounds: shapely.Polygon
    ego: Ego
    regions: Mapping[str, shapely.Polygon]
    region_kinds: Mapping[str, str]
    obstacles: tuple[Obstacle, ...]
    lights: tuple[Light, ...]
    spec_text: str
    definitions: Mapping[str, str]
    demonstrator: Demonstrator
    randomize: Randomize = field(default_factory=Randomize)
    prediction_horizon: float = 1.5  # s: how far the reachable sets grow before they are held
    occlusion: bool = False  # obstacles block the sensor's line of sight

    @property
    def n_samples(self) -> int:
        return round(self.duration / self.dt) + 1

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_samples) * self.dt

    def obstacle(self, obstacle_id: str) -> Obstacle:
        for obs in self.obstacles:
            if obs.id == obstacle_id:
                return obs
        raise KeyError(obstacle_id)

    def signal_names(self) -> list[str]:
        """Every signal a spec may read: ego (with disc centres), obstacle bounds, lights."""
        names = list(self.ego.signal_names())
        for obs in self.obstacles:
            names.extend(obs.signal_names())
        names.extend(f"{light.id}_red" for light in self.lights)
        return names

    def formula(self, name: str | None = None) -> Formula:
        """The parsed spec (or the named definition ``name``) with every definition expanded."""
        from mpc_stl.stl import parse

        if name is None:
            return parse(self.spec_text, self.definitions)
        if name not in self.definitions:
            from mpc_stl.errors import ScenarioError

            raise ScenarioError(
                f"scenario {self.name!r} has no formula named {name!r}; "
                f"known: {', '.join(sorted(self.definitions))}"
            )
        return parse(self.definitions[name], self.definitions)

    def demonstrations(self, seed: int | None = None) -> list[np.ndarray]:
        """N scripted demonstrations ``(n_samples, nx + nu)``: the vehicle's states, inputs."""
        seed = self.demonstrator.seed if seed is None else seed
        vehicle = self.ego.vehicle
        static = [o.bounds(0.0, vehicle.disc_radius)[0] for o in self.obstacles if o.is_static]
        return self.demonstrator.demonstrate(
            vehicle, self.ego.goal, self.duration, self.n_samples, seed, np.reshape(static, (-1, 4))
        )

    def variant(self, seed: int) -> Scenario:
        """A copy with ego start and obstacles drawn from the ``randomize`` ranges."""
        rng = np.random.default_rng(seed)

        def draw(ranges: Mapping[str, tuple[float, float]], key: str, default: float) -> float:
            return float(rng.uniform(*ranges[key])) if key in ranges else default

        offset = np.array(
            [
                draw(self.randomize.start, "x", 0.0),
                draw(self.randomize.start, "y", 0.0),
                np.deg2rad(draw(self.randomize.start, "heading_deg", 0.0)),
            ]
        )
        start = self.ego.start + offset
        obstacles = []
        for obs in self.obstacles:
            ranges = self.randomize.obstacles.get(obs.id, {})
            motion = obs.motion.shifted(draw(ranges, "x", 0.0), draw(ranges, "y", 0.0))
            motion = motion.scaled(draw(ranges, "speed_scale", 1.0))
            obstacles.append(replace(obs, motion=motion))
        return replace(
            self,
            name=f"{self.name}~{seed}",
            ego=replace(self.ego, start=start),
            obstacles=tuple(obstacles),
        )
