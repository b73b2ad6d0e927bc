"""Occlusion-aware speed: how fast the ego may drive where static obstacles hide the road.

A sensor at the ego's centre (``Scenario.occlusion``) cannot see behind the static obstacles
(shapely shadows within its range, the obstacles excluded): an agent may stand there unseen. The
hidden agent has the scenario's largest declared moving-obstacle ``max_speed`` and half-diagonal.
A speed ``v`` at a pose is *fail-safe* when one more step at ``v``, then the vehicle's own brake
(its rate limits, straight on), keeps the ego's front face clear of every point such an agent
can reach from the hidden region until the ego stands. Keeping every planned ``(pose, v)``
fail-safe is an invariant: an agent first seen at sample ``k + 1`` was hidden at ``k``, so the
brake from ``k + 1`` (which the runtime monitor triggers) stays clear of it. An agent that walks
into the standing ego is the agent's doing (as ``excuse_standing`` judges it).

:func:`fail_safe_field` tabulates the largest fail-safe speed over positions and headings near
the occluders (each position's own hidden region), and :class:`FailSafeField` hands it to the
NLP as a CasADi interpolant over ``(x, y, theta)``, as a speed limit (``Problem(limits=...)``).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np
import shapely

from mpc_stl.atomic import replacing
from scenarios.model import Scenario, rectangles

FIELD_VERSION = 1  # bump when the field's computation changes: cached fields then recompute
FACE_STEP = 0.05  # m: the front face's distance to the hidden region is tabulated this finely
SPEED_STEP = 0.05  # m/s: the speeds tried


@dataclass(frozen=True)
class HiddenAgent:
    """What may hide behind an occluder: its top speed (m/s) and radius (m)."""

    speed: float
    radius: float


def hidden_agent(scenario: Scenario) -> HiddenAgent | None:
    """The scenario's moving obstacles' largest ``max_speed`` and half-diagonal (None without a
    moving obstacle that declares a ``max_speed``)."""
    agents = [o for o in scenario.obstacles if not o.is_static and o.prediction.max_speed]
    if not agents:
        return None
    return HiddenAgent(
        max(float(o.prediction.max_speed) for o in agents),
        max(o.half_diagonal for o in agents),
    )


def occluders(scenario: Scenario) -> list[shapely.Polygon]:
    """The static obstacles' footprints (the map-known occluders)."""
    return [
        rectangles(o.poses(0.0), o.length, o.width)[0] for o in scenario.obstacles if o.is_static
    ]


def shadow(eye: np.ndarray, occluder: shapely.Polygon, far: float) -> shapely.Geometry:
    """What ``occluder`` hides from ``eye`` out to ``far`` metres (the occluder excluded)."""
    corners = np.asarray(occluder.exterior.coords)[:-1]
    rays = corners - eye
    ends = eye + rays / np.linalg.norm(rays, axis=1)[:, None] * far
    return shapely.MultiPoint(np.vstack([corners, ends])).convex_hull.difference(occluder)


def hidden_region(
    eye: np.ndarray, blockers: list[shapely.Polygon], sensor_range: float, bounds: shapely.Geometry
) -> shapely.Geometry:
    """The part of ``bounds`` within ``sensor_range`` of ``eye`` that ``blockers`` hide from it
    (the blockers themselves excluded)."""
    sight = shapely.Point(eye).buffer(sensor_range).intersection(bounds)
    far = 2.0 * sensor_range
    hidden = shapely.union_all([shadow(eye, b, far) for b in blockers]).intersection(sight)
    return hidden.difference(shapely.union_all(blockers))


def stop_profile(vehicle, v: float) -> tuple[np.ndarray, np.ndarray]:
    """Distances travelled (m) at each sample of one more step at ``v``, then the vehicle's
    brake straight on, until it stands; and the seconds from now of each sample."""
    u = vehicle.command(v, 0.0)
    state = np.concatenate([np.zeros(3), u])[: vehicle.nx]
    states = [vehicle.dynamics.next_state(state, u)]
    if v > 0:
        for command in vehicle.brake(u, 1000):
            if abs(command[0]) < 1e-9:
                break
            states.append(vehicle.dynamics.next_state(states[-1], command))
    s = np.array(states)[:, 0]
    return s, vehicle.dt * np.arange(1, len(s) + 1)


@dataclass(frozen=True, eq=False)
class FailSafeField:
    """The largest fail-safe speed on a grid ``(x, y, theta)``; ``theta`` spans ``[-pi, pi]``
    with both ends equal. Linear between grid points (so exact at them and an approximation at
    the grid's resolution between them); outside the grid (no occluder near): ``v_max``."""

    xs: np.ndarray
    ys: np.ndarray
    thetas: np.ndarray
    values: np.ndarray  # (len(xs), len(ys), len(thetas))
    v_max: float

    def __call__(self, x, y, theta) -> np.ndarray:
        """The speed limit at poses (numpy arrays of one shape)."""
        poses = np.vstack([np.ravel(x), np.ravel(y), np.ravel(theta)])
        if not poses.shape[1]:
            return np.zeros(np.shape(x))
        values = self._function.map(poses.shape[1])(poses)
        return np.asarray(values, dtype=float).reshape(np.shape(x))

    @cached_property
    def _function(self) -> ca.Function:
        table = ca.interpolant(
            "fail_safe_speed",
            "linear",
            [self.xs, self.ys, self.thetas],
            self.values.ravel(order="F"),
        )
        pose = ca.SX.sym("pose", 3)
        x = ca.fmin(ca.fmax(pose[0], self.xs[0]), self.xs[-1])
        y = ca.fmin(ca.fmax(pose[1], self.ys[0]), self.ys[-1])
        theta = ca.atan2(ca.sin(pose[2]), ca.cos(pose[2]))
        return ca.Function("speed_limit", [pose], [table(ca.vertcat(x, y, theta))])

    def limit(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """``limit(x, u) >= 0`` when the speed ``u[0]`` is fail-safe at pose ``x[:3]``, for
        ``Problem(limits=...)``."""
        return self._function(x[:3]) - u[0]


def cache_folder() -> Path:
    """Where computed fields are kept: ``$MPC_STL_CACHE``, else ``$XDG_CACHE_HOME/mpc-stl``,
    else ``~/.cache/mpc-stl``."""
    if os.environ.get("MPC_STL_CACHE"):
        return Path(os.environ["MPC_STL_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mpc-stl"


_FIELDS: dict[str, FailSafeField] = {}  # this process's fields by key


def fail_safe_field(
    scenario: Scenario, spacing: float = 0.25, headings: int = 32
) -> FailSafeField | None:
    """The fail-safe speed field of a scenario whose sensor is occluded, ``None`` when nothing
    can hide (no occlusion, no static obstacle or no moving agent). Seconds to compute; kept
    per process and in :func:`cache_folder`, keyed by everything it depends on (a folder
    that cannot be written only costs the recomputation)."""
    agent = hidden_agent(scenario)
    blockers = occluders(scenario)
    if not scenario.occlusion or agent is None or not blockers:
        return None
    key = _key(scenario, agent, blockers, spacing, headings)
    if key in _FIELDS:
        return _FIELDS[key]
    path = cache_folder() / f"fail-safe-{key}.npz"
    try:
        with np.load(path) as data:
            field = FailSafeField(*(data[n] for n in FIELD_ARRAYS), float(data["v_max"]))
    except (OSError, KeyError, ValueError):
        field = _compute(scenario, agent, blockers, spacing, headings)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with replacing(path) as tmp, tmp.open("wb") as handle:
                np.savez(handle, v_max=field.v_max, **{n: getattr(field, n) for n in FIELD_ARRAYS})
        except OSError:
            pass
    _FIELDS[key] = field
    return field


FIELD_ARRAYS = ("xs", "ys", "thetas", "values")


def _key(scenario, agent, blockers, spacing, headings) -> str:
    """A digest of everything the field depends on (and of this module's version of it)."""
    ego, vehicle = scenario.ego, scenario.ego.vehicle
    lim = vehicle.limits
    parts = [
        FIELD_VERSION,
        type(vehicle).__name__,
        repr(vehicle.describe()),
        [np.round(np.asarray(b.exterior.coords), 9).tolist() for b in blockers],
        np.round(np.asarray(scenario.bounds.exterior.coords), 9).tolist(),
        [scenario.sensor_range, scenario.dt, ego.length, ego.width, spacing, headings],
        [agent.speed, agent.radius],
        [lim.low.tolist(), lim.high.tolist(), lim.rate_low.tolist(), lim.rate_high.tolist()],
    ]
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:20]


def _compute(scenario, agent, blockers, spacing, headings) -> FailSafeField:
    """The field itself (see :func:`fail_safe_field`)."""
    ego, vehicle = scenario.ego, scenario.ego.vehicle
    v_max = float(vehicle.u_bounds[1][0])
    speeds = np.arange(0.0, v_max + 1e-9, SPEED_STEP)
    profiles = [stop_profile(vehicle, float(v)) for v in speeds]
    reach_max = max(s[-1] for s, _ in profiles)
    faces = np.arange(0.0, reach_max + FACE_STEP, FACE_STEP)
    longest = max(len(s) for s, _ in profiles)
    index = np.zeros((len(speeds), longest), int)
    reach = np.full((len(speeds), longest), -np.inf)
    for row, (s, t) in enumerate(profiles):
        index[row, : len(s)] = np.minimum(np.rint(s / FACE_STEP).astype(int), len(faces) - 1)
        reach[row, : len(s)] = agent.radius + agent.speed * t
    # a pose farther than this from every hidden point is fail-safe at v_max
    influence = np.hypot(ego.length / 2, ego.width / 2) + reach_max + reach.max() + spacing
    xmin, ymin, xmax, ymax = shapely.union_all(blockers).buffer(influence + 8.0).bounds
    bxmin, bymin, bxmax, bymax = scenario.bounds.bounds
    xs = np.arange(max(xmin, bxmin), min(xmax, bxmax) + 1e-9, spacing)
    ys = np.arange(max(ymin, bymin), min(ymax, bymax) + 1e-9, spacing)
    thetas = np.linspace(-np.pi, np.pi, headings + 1)
    values = np.full((len(xs), len(ys), headings + 1), v_max)
    inside = shapely.union_all(blockers)
    heading = np.column_stack([np.cos(thetas[:-1]), np.sin(thetas[:-1])])  # (H, 2)
    side = 0.5 * ego.width * np.column_stack([-heading[:, 1], heading[:, 0]])
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            eye = np.array([x, y])
            if inside.contains(shapely.Point(eye)):
                values[i, j] = np.inf  # no pose of the ego
                continue
            hidden = hidden_region(eye, blockers, scenario.sensor_range, scenario.bounds)
            hidden = hidden.intersection(shapely.box(*(eye - influence), *(eye + influence)))
            if hidden.is_empty or shapely.distance(shapely.Point(eye), hidden) > influence:
                continue
            values[i, j, :-1] = _largest_speeds(
                eye, hidden, heading, side, ego.length, faces, speeds, index, reach
            )
    values[:, :, -1] = values[:, :, 0]
    values[np.isinf(values)] = v_max
    return FailSafeField(xs, ys, thetas, values, v_max)


def _largest_speeds(eye, hidden, heading, side, length, faces, speeds, index, reach):
    """Per heading: the largest speed such that it and every slower one are fail-safe.
    ``index[v]`` / ``reach[v]``: the tabulated face each sample of speed ``v``'s stop reaches
    and the hidden agent's reach then (padded with a face at rest and reach 0)."""
    centre = eye + 0.5 * length * heading  # (H, 2) front-face centres at rest
    ahead = centre[:, None, :] + faces[None, :, None] * heading[:, None, :]  # (H, F, 2)
    ends = np.stack([ahead - side[:, None, :], ahead + side[:, None, :]], axis=2)
    shapely.prepare(hidden)
    # 1-Lipschitz: a face between two tabulated ones is at least this close to hidden points
    clearance = shapely.distance(shapely.linestrings(ends), hidden) - FACE_STEP / 2
    safe = np.all(clearance[:, index] > reach, axis=-1)  # (H, speeds)
    safe &= np.asarray(speeds) > 0  # standing is the other agent's doing, never a limit
    prefix = np.cumprod(safe | (np.asarray(speeds) == 0), axis=1).astype(bool)
    return np.where(prefix, speeds, 0.0).max(axis=1)


def path_limit(
    field: FailSafeField, x: np.ndarray, step: int, dt: float, ds: float = 0.1
) -> np.ndarray:
    """A speed limit per sample for a plan near states ``x`` (a plan's or start point's; the
    samples before ``step`` are history): each sample's limit is the lowest fail-safe speed
    on the stretch of ``x``'s path the ego may be on then, from where ``x`` itself is to where
    a copy of ``x`` slowed to the limit would be (driven at ``x``'s own speed where the limit
    allows). A limit read at ``x``'s poses alone would slow the wrong samples once the plan
    is slower than ``x``: it reaches the occluder later."""
    path = np.asarray(x[step:, :3], dtype=float)
    length = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path[:, :2], axis=0).T))])
    along = np.arange(0.0, length[-1] + ds, ds)
    heading = np.unwrap(path[:, 2])
    limit = field(*(np.interp(along, length, c) for c in (path[:, 0], path[:, 1], heading)))
    wanted = np.diff(length) / dt  # x's own speed along its path, per step
    slowed = np.zeros(len(path))
    for k, v in enumerate(wanted):
        here = limit[min(int(slowed[k] / ds), len(along) - 1)]
        slowed[k + 1] = min(slowed[k] + min(v, here) * dt, length[-1])
    first = np.floor(slowed / ds).astype(int)
    last = np.minimum(np.ceil(length / ds).astype(int), len(along) - 1)
    ahead = [limit[a : max(b, a) + 1].min() for a, b in zip(first, last, strict=True)]
    return np.concatenate([field(x[:step, 0], x[:step, 1], x[:step, 2]), ahead])
