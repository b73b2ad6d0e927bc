"""Occlusion-aware speed: how fast the ego may drive where static obstacles hide the road.

A sensor at the ego's centre (``Scenario.occlusion``) cannot see behind the static obstacles
(shapely shadows within its range, the obstacles excluded): an agent may stand there unseen. The
hidden agent has the scenario's largest declared moving-obstacle ``max_speed`` and half-diagonal.
A speed ``v`` at a pose is *fail-safe* when one more step at ``v``, then the vehicle's own brake
(its rate limits, straight on), keeps the ego's front face clear of every point such an agent
can reach from the hidden region until the ego stands. Keeping every planned ``(pose, v)``
fail-safe is an invariant: an agent first seen at sample ``k + 1`` was hidden at ``k``, so a
brake from ``k + 1`` would stay clear of it (what the loop does then is the runtime monitor's
replan or brake on the agent's own prediction). An agent that walks into the standing ego is
the agent's doing (as ``excuse_standing`` judges it).

:class:`FailSafeSpeed` works out a fail-safe speed at given poses, each with its own
hidden region (milliseconds per pose near an occluder, nothing elsewhere). The ``nlp`` planner
reads it along a plan's path into a spline of arc length
(:class:`mpc_stl.problem.ArcLengthLimit`), which its NLP keeps as an input limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from scenarios.model import Scenario, rectangles

FACE_STEP = 0.05  # m: the front face's distance to the hidden region is tabulated this finely
SPEED_STEP = 0.05  # m/s: the speeds tried
# poses this close (m, rad) share a worked-out speed: a re-plan reads the poses of the plan
# before it, a few IPOPT tolerances away
MEMO = 1e-6
MEMO_SIZE = 200_000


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
    eye: np.ndarray,
    blockers: list[shapely.Polygon],
    sensor_range: float,
    bounds: shapely.Geometry,
    within: float | None = None,
) -> shapely.Geometry:
    """The part of ``bounds`` within ``sensor_range`` of ``eye`` that ``blockers`` hide from it
    (the blockers themselves excluded); with ``within``, only its part in the square of that
    half-side around ``eye`` (much less work near a pose)."""
    far = 2.0 * sensor_range
    area = bounds
    if within is not None:
        area = bounds.intersection(shapely.box(*(eye - within), *(eye + within)))
    if within is None or sensor_range < within * np.sqrt(2.0):
        area = area.intersection(shapely.Point(eye).buffer(sensor_range))
    hidden = shapely.union_all([shadow(eye, b, far) for b in blockers]).intersection(area)
    return hidden.difference(shapely.union_all(blockers))


def stop_states(vehicle, pose: np.ndarray, v: float) -> np.ndarray:
    """The states ``(m, nx)`` after one more step at speed ``v`` from ``pose``, then after each
    step of the vehicle's brake straight on until it stands (sample ``i`` is ``(i + 1) dt``
    from now; the ego moves into every one of them when ``v > 0``)."""
    u = vehicle.command(v, 0.0)
    state = np.concatenate([np.asarray(pose, dtype=float)[:3], u])[: vehicle.nx]
    states = [vehicle.dynamics.next_state(state, u)]
    if v > 0:
        for command in vehicle.brake(u, 1000):
            if abs(command[0]) < 1e-9:
                break
            states.append(vehicle.dynamics.next_state(states[-1], command))
    return np.array(states)


def stop_profile(vehicle, v: float) -> tuple[np.ndarray, np.ndarray]:
    """Distances travelled (m) at the samples of :func:`stop_states` and their seconds from
    now."""
    s = stop_states(vehicle, np.zeros(3), v)[:, 0]
    return s, vehicle.dt * np.arange(1, len(s) + 1)


class FailSafeSpeed:
    """A fail-safe speed at poses of a scenario whose sensor is occluded, worked out pose by
    pose: the pose's own hidden region (shapely), then the front face's clearance along each
    tried speed's stop (``SPEED_STEP`` apart); the speed one step below the largest that it
    and every slower tried one keep (so that speeds up to the largest are covered too). A
    pose farther from every occluder than the ego's stop plus the hidden agent's reach can be
    (no hidden point can then come near) reads ``v_max`` without that work. Milliseconds per
    pose near an occluder."""

    def __init__(self, scenario: Scenario, agent: HiddenAgent, blockers: list) -> None:
        ego, vehicle = scenario.ego, scenario.ego.vehicle
        self.scenario, self.blockers = scenario, blockers
        self.v_max = float(vehicle.u_bounds[1][0])
        self.speeds = np.arange(0.0, self.v_max + 1e-9, SPEED_STEP)
        profiles = [stop_profile(vehicle, float(v)) for v in self.speeds]
        reach_max = max(s[-1] for s, _ in profiles)
        self.faces = np.arange(0.0, reach_max + FACE_STEP, FACE_STEP)
        longest = max(len(s) for s, _ in profiles)
        self.index = np.zeros((len(self.speeds), longest), int)
        self.reach = np.full((len(self.speeds), longest), -np.inf)
        for row, (s, t) in enumerate(profiles):
            face = np.rint(s / FACE_STEP).astype(int)
            self.index[row, : len(s)] = np.minimum(face, len(self.faces) - 1)
            self.reach[row, : len(s)] = agent.radius + agent.speed * t
        # a hidden point lies behind an occluder, so a pose farther than this from every
        # occluder is farther than the stop and the agent's reach from every hidden point
        self.influence = np.hypot(ego.length / 2, ego.width / 2) + reach_max + self.reach.max()
        self._occluders = shapely.union_all(blockers)
        shapely.prepare(self._occluders)
        self._known: dict[tuple[int, int, int], float] = {}  # pose (in MEMO units) -> speed

    def __call__(self, x, y, theta) -> np.ndarray:
        """The fail-safe speed at poses (arrays of one shape, or scalars)."""
        x, y, theta = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, theta)))
        shape = x.shape
        x, y, theta = (np.ravel(a) for a in (x, y, theta))
        out = np.full(x.shape, self.v_max)
        eyes = np.stack([x, y], axis=-1)
        near = shapely.distance(shapely.points(eyes), self._occluders) <= self.influence
        keys = np.rint(np.column_stack([x, y, theta]) / MEMO).astype(np.int64)
        if len(self._known) > MEMO_SIZE:
            self._known.clear()
        for at in np.flatnonzero(near):
            key = tuple(keys[at])
            if key not in self._known:
                self._known[key] = self._at(eyes[at], float(theta[at]))
            out[at] = self._known[key]
        return out.reshape(shape)

    def _at(self, eye: np.ndarray, theta: float) -> float:
        """The fail-safe speed at one pose (see the class docstring)."""
        ego, sc = self.scenario.ego, self.scenario
        if self._occluders.contains(shapely.Point(eye)):
            return self.v_max  # no pose of the ego
        window = self.influence + 1.0  # hidden points farther away cannot matter
        hidden = hidden_region(eye, self.blockers, sc.sensor_range, sc.bounds, within=window)
        if hidden.is_empty:
            return self.v_max
        heading = np.array([np.cos(theta), np.sin(theta)])
        side = 0.5 * ego.width * np.array([-heading[1], heading[0]])
        ahead = eye + (0.5 * ego.length + self.faces[:, None]) * heading  # face centres
        shapely.prepare(hidden)
        faces = shapely.linestrings(np.stack([ahead - side, ahead + side], axis=1))
        # 1-Lipschitz: a face between two tabulated ones is at least this far from hidden points
        clearance = shapely.distance(faces, hidden) - FACE_STEP / 2
        # each speed's stop: its faces (by index; padded entries reach -inf) clear of the agent
        safe = np.all(clearance[self.index] > self.reach, axis=-1) | (self.speeds == 0)
        kept = int(np.cumprod(safe).sum())  # speeds[:kept] are all fail-safe
        if kept == len(self.speeds):
            return self.v_max
        # one step below the largest: the speeds between two fail-safe steps share the upper
        # one's number of brake samples and stop short of it, so a plan a little above the
        # returned speed (FAIL_SAFE_TOL, the penalty's slack) is still fail-safe. At the
        # largest itself that fails: just above a multiple of the brake's step (0.3 m/s per
        # sample here) the stop takes one more, creeping sample, and the agent 0.1 s more.
        return float(self.speeds[max(kept - 2, 0)])


def fail_safe_speed(scenario: Scenario) -> FailSafeSpeed | None:
    """The fail-safe speed of a scenario whose sensor is occluded, ``None`` when nothing can
    hide (no occlusion, no static obstacle or no moving agent with a ``max_speed``)."""
    agent = hidden_agent(scenario)
    blockers = occluders(scenario)
    if not scenario.occlusion or agent is None or not blockers:
        return None
    return FailSafeSpeed(scenario, agent, blockers)
