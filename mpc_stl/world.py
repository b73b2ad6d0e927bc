"""The simulated world: ego (its vehicle model), obstacles on their true motion, traffic lights, and a
range-limited sensor (optionally blocked by obstacles: ``Scenario.occlusion``) whose predictions
(each obstacle's ``Prediction``: constant velocity, known route or a reachable set) become the STL
signals.

Signal conventions follow ``docs/architecture.md``: sample ``i`` is time ``i * dt`` from the task
start; the ego exports its states and inputs (``x, y, theta, v`` and the model's own, e.g.
``omega`` or ``steer``) and its cover-disc centres ``x_discj, y_discj``;
each obstacle exports its footprint's AABB inflated by the ego's disc radius as
``ID_xlb, ID_xub, ID_ylb, ID_yub``: map-known obstacles at their true pose from the start,
the others once perceived (before that they sit ``FAR_AWAY``, 1e3 m off in x and y); each light
exports ``ID_red`` from its published schedule (dilated by one sample, see
``scenarios.model.Light.signal``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from mpc_stl.errors import SignalError
from scenarios.model import (
    BOUND_SUFFIXES,
    FAR_AWAY,
    Ego,
    Light,
    Obstacle,
    Scenario,
    bounds_from_poses,
    rectangles,
)


def _bounds_signals(
    ids: tuple[str, ...],
    bounds: np.ndarray,
    lights: tuple[Light, ...],
    times: np.ndarray,
    dt: float,
) -> dict[str, np.ndarray]:
    """``bounds`` is ``(n_obstacles, n, 4)``; returns the name -> array mapping."""
    out = {
        f"{oid}_{s}": bounds[j, :, c]
        for j, oid in enumerate(ids)
        for c, s in enumerate(BOUND_SUFFIXES)
    }
    out.update({f"{light.id}_red": light.signal(times, dt) for light in lights})
    return out


def true_signals(scenario: Scenario, n_samples: int | None = None) -> dict[str, np.ndarray]:
    """Ground-truth obstacle and light signals for samples ``0 .. n_samples - 1``."""
    n = scenario.n_samples if n_samples is None else int(n_samples)
    return track_signals(scenario, scenario_tracks(scenario, n), n)


def scenario_tracks(scenario: Scenario, n_samples: int) -> dict[str, np.ndarray]:
    """The obstacles' poses ``(n_samples, 3)`` by id on the scenario's own motion."""
    times = np.arange(int(n_samples)) * scenario.dt
    return {o.id: o.poses(times) for o in scenario.obstacles}


def track_signals(
    scenario: Scenario, tracks: dict[str, np.ndarray], n_samples: int
) -> dict[str, np.ndarray]:
    """Obstacle bound and light signals for samples ``0 .. n_samples - 1`` from obstacle poses
    ``id -> (n_samples, 3)``."""
    n = int(n_samples)
    times = np.arange(n) * scenario.dt
    radius = scenario.ego.disc_radius
    bounds = np.array(
        [bounds_from_poses(tracks[o.id], o.length, o.width, radius) for o in scenario.obstacles]
    ).reshape(-1, n, 4)
    ids = tuple(o.id for o in scenario.obstacles)
    return _bounds_signals(ids, bounds, scenario.lights, times, scenario.dt)


def ego_signals(trajectory: np.ndarray, ego: Ego) -> dict[str, np.ndarray]:
    """``(n, nx + nu)`` rows of states then inputs -> the ego's named signals, with the centres
    ``x_discj, y_discj`` of the discs that cover its footprint."""
    traj = np.asarray(trajectory, dtype=float)
    names = ego.vehicle.signal_names
    if traj.ndim != 2 or traj.shape[1] != len(names):
        raise SignalError(
            f"an ego trajectory must be (n, {len(names)}) {', '.join(names)}; got {traj.shape}"
        )
    out = {name: traj[:, i] for i, name in enumerate(names)}
    centres = ego.vehicle.disc_centres(traj)
    for j, (x_name, y_name) in enumerate(ego.disc_names()):
        out[x_name], out[y_name] = centres[:, j, 0], centres[:, j, 1]
    return out


def _along_route(route: np.ndarray, start: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Poses ``(n, 3)`` reached by driving ``distance`` along the polyline ``route`` from the
    point of it nearest to ``start`` (clamped at its end), heading along the route."""
    line = shapely.LineString(route)
    s = np.clip(line.project(shapely.Point(start)) + distance, 0.0, line.length)
    here = shapely.get_coordinates(shapely.line_interpolate_point(line, s))
    ahead = shapely.get_coordinates(shapely.line_interpolate_point(line, s + 1e-3))
    behind = shapely.get_coordinates(shapely.line_interpolate_point(line, s - 1e-3))
    heading = np.arctan2(*(ahead - behind)[:, ::-1].T)
    return np.column_stack([here, heading])


@dataclass(frozen=True, eq=False)
class Perception:
    """What the sensor has seen up to sample ``k``, and each obstacle's prediction.

    ``history`` is ``(n_obstacles, k + 1, 3)`` observed poses (NaN where not observed),
    ``visible`` flags obstacles in range now, ``seen`` those observed at least once,
    ``last_index``/``last_pose``/``last_velocity`` the latest observation of each. Obstacles
    with ``known`` set are map knowledge: exported at their true pose whatever the sensor saw.
    """

    k: int
    dt: float
    obstacles: tuple[Obstacle, ...]
    inflate: float
    lights: tuple[Light, ...]
    history: np.ndarray
    visible: np.ndarray
    seen: np.ndarray
    last_index: np.ndarray
    last_pose: np.ndarray
    last_velocity: np.ndarray
    horizon: float = 1.5  # s: reachable sets grow this long after the observation, then hold

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.obstacles)

    @property
    def sizes(self) -> np.ndarray:
        """``(n_obstacles, 2)``: length, width."""
        return np.array([[o.length, o.width] for o in self.obstacles]).reshape(-1, 2)

    @property
    def known(self) -> np.ndarray:
        """``(n_obstacles,)``: which obstacles are map knowledge."""
        return np.array([o.known for o in self.obstacles], dtype=bool)

    def poses(self, n_samples: int) -> np.ndarray:
        """Perceived poses ``(n_obstacles, n_samples, 3)``: true poses of map-known obstacles;
        for the others the observed past (last observation held), the predicted future, and
        far away where nothing is known yet."""
        n = int(n_samples)
        idx = np.arange(n)
        past = min(n, self.k + 1)
        n_obs = len(self.obstacles)
        observed = ~np.isnan(self.history[:, :past, 0])
        latest = np.maximum.accumulate(np.where(observed, idx[:past], -1), axis=1)
        out = np.take_along_axis(self.history[:, :past], np.maximum(latest, 0)[..., None], axis=1)
        out = np.concatenate([out, np.zeros((n_obs, n - past, 3))], axis=1)
        have = np.concatenate([latest >= 0, np.zeros((n_obs, n - past), bool)], axis=1)
        if n > past:
            ahead = (idx[past:] - self.last_index[:, None]) * self.dt
            out[:, past:, :2] = (
                self.last_pose[:, None, :2] + ahead[..., None] * self.last_velocity[:, None]
            )
            out[:, past:, 2] = self.last_pose[:, None, 2]
            have[:, past:] = self.seen[:, None]
            for j, obs in enumerate(self.obstacles):
                route = obs.route()
                if obs.prediction.model == "route" and route is not None and self.seen[j]:
                    speed = float(np.hypot(*self.last_velocity[j]))
                    out[j, past:] = _along_route(route, self.last_pose[j, :2], speed * ahead[j])
        out[~have] = (FAR_AWAY, FAR_AWAY, 0.0)
        times = idx * self.dt
        for j, obs in enumerate(self.obstacles):
            if obs.known:
                out[j] = obs.poses(times)
        return out

    def growth(self, n_samples: int) -> np.ndarray:
        """``(n_obstacles, n_samples)``: how far (m) each predicted footprint is grown around
        its predicted pose (``Prediction.growth``, for a velocity up to one sample old: a
        causal sensor's, such as IR-SIM's, at a change of motion; zero for observed samples,
        map-known obstacles and the point models)."""
        n = int(n_samples)
        out = np.zeros((len(self.obstacles), n))
        ahead = (np.arange(n) - self.last_index[:, None]) * self.dt
        speed = np.hypot(*self.last_velocity.T)
        for j, obs in enumerate(self.obstacles):
            if not obs.known and self.seen[j]:
                out[j] = obs.prediction.growth(ahead[j], speed[j], self.horizon, self.dt)
        return out

    def bounds(self, n_samples: int) -> np.ndarray:
        """``(n_obstacles, n_samples, 4)``: the predicted footprints' AABBs grown by the ego's
        disc radius (and, for reachable sets, around the disc that holds the footprint at any
        heading, grown by ``growth``)."""
        n = int(n_samples)
        poses = self.poses(n)
        out = bounds_from_poses(poses, self.sizes[:, 0:1], self.sizes[:, 1:2], self.inflate)
        growth = self.growth(n)
        for j, obs in enumerate(self.obstacles):
            if obs.prediction.model == "reachable" and not obs.known and self.seen[j]:
                half = obs.half_diagonal + self.inflate + growth[j]
                x, y = poses[j, :, 0], poses[j, :, 1]
                grown = np.stack([x - half, x + half, y - half, y + half], axis=-1)
                ahead = np.arange(n) > self.last_index[j]  # observed samples stay as seen
                out[j, ahead] = grown[ahead]
        return out

    def footprints(self, samples: np.ndarray) -> np.ndarray:
        """``(n_obstacles, len(samples))`` shapely polygons of the predicted footprints at
        absolute ``samples`` (for reachable sets: the disc that holds every footprint the
        obstacle can reach), the exact shapes behind ``bounds`` before the AABB and the disc
        radius."""
        samples = np.asarray(samples, dtype=int)
        n = int(samples.max(initial=0)) + 1
        poses, growth = self.poses(n)[:, samples], self.growth(n)[:, samples]
        out = np.empty((len(self.obstacles), samples.size), dtype=object)
        for j, obs in enumerate(self.obstacles):
            ahead = samples > self.last_index[j]
            out[j] = rectangles(poses[j], obs.length, obs.width)
            if obs.prediction.model == "reachable" and not obs.known and ahead.any():
                centres = shapely.points(poses[j, ahead, :2])
                out[j, ahead] = shapely.buffer(centres, obs.half_diagonal + growth[j, ahead])
        return out

    def signals(self, n_samples: int, bounds: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Obstacle bound and light signals for absolute samples ``0 .. n_samples - 1``
        (``bounds``: this perception's ``bounds(n_samples)`` when the caller has them)."""
        n = int(n_samples)
        bounds = self.bounds(n) if bounds is None else bounds
        return _bounds_signals(self.ids, bounds, self.lights, np.arange(n) * self.dt, self.dt)


class World:
    """The simulation: call ``step(u)`` every ``dt``; ``perceive()`` for the planner's view.

    This is the world interface the receding loop drives (``--world builtin``): the ego moved by
    its vehicle model, the obstacles on the scenario's motion. Another simulator implements it
    by overriding ``_advance`` (the ego's step), ``_truth`` (obstacle poses and velocities now),
    ``obstacle_tracks``, ``describe`` and ``finish``; sensing, noise, perception and the
    signals stay here (``mpc_stl.irsim.world.IrsimWorld``, ``--world irsim``).
    """

    def __init__(self, scenario: Scenario, *, seed: int | None = None) -> None:
        self.scenario = scenario
        self._vehicle = scenario.ego.vehicle
        self._rng = np.random.default_rng(seed)
        self._ids = tuple(o.id for o in scenario.obstacles)
        n_obs = len(self._ids)
        self._capacity = 0
        self._true = np.zeros((n_obs, 0, 3))
        self._true_velocity = np.zeros((n_obs, 0, 2))
        self._history = np.zeros((n_obs, 0, 3))
        self._last_index = np.full(n_obs, -1)
        self._last_pose = np.zeros((n_obs, 3))
        self._last_velocity = np.zeros((n_obs, 2))
        self._visible = np.zeros(n_obs, bool)
        self._k = 0
        self._state = np.array(scenario.ego.start, dtype=float)
        self._u = self._vehicle.rest()
        self._states = [self._state.copy()]
        self._inputs: list[np.ndarray] = []
        self._grow(scenario.n_samples)
        self._sense()

    def _grow(self, capacity: int) -> None:
        """Precompute true obstacle poses and velocities for samples ``0 .. capacity - 1``."""
        times = np.arange(capacity) * self.scenario.dt
        obstacles = self.scenario.obstacles
        n_obs = len(obstacles)
        self._true = np.array([o.poses(times) for o in obstacles]).reshape(n_obs, capacity, 3)
        self._true_velocity = np.array([o.motion.velocity(times) for o in obstacles]).reshape(
            n_obs, capacity, 2
        )
        history = np.full((n_obs, capacity, 3), np.nan)
        history[:, : self._history.shape[1]] = self._history
        self._history = history
        self._capacity = capacity

    def _reserve(self, k: int) -> None:
        """Make sample ``k`` of the precomputed true motion available."""
        while k >= self._capacity:
            self._grow(2 * self._capacity)

    def _truth(self) -> tuple[np.ndarray, np.ndarray]:
        """True obstacle poses ``(n_obstacles, 3)`` and velocities ``(n_obstacles, 2)`` now:
        here the scenario's motion; a world that simulates the obstacles reports its own."""
        self._reserve(self._k)
        return self._true[:, self._k], self._true_velocity[:, self._k]

    def _advance(self, u: np.ndarray) -> np.ndarray:
        """The ego's state one ``dt`` after applying the limited input ``u`` (here: the vehicle
        model's RK4 step; a world that simulates the ego integrates it its own way)."""
        return self._vehicle.dynamics.next_state(self._state, u)

    def _sense(self) -> None:
        k = self._k
        pose, true_velocity = self._truth()
        self._visible = np.hypot(*(pose[:, :2] - self._state[:2]).T) <= self.scenario.sensor_range
        if self.scenario.occlusion and self._visible.any():
            self._visible &= self._in_sight(pose)
        if not self._visible.any():
            return
        noisy = pose[self._visible].copy()
        velocity = true_velocity[self._visible].copy()
        if self.scenario.position_noise > 0:
            noisy[:, :2] += self._rng.normal(0.0, self.scenario.position_noise, noisy[:, :2].shape)
        if self.scenario.speed_noise > 0:
            velocity += self._rng.normal(0.0, self.scenario.speed_noise, velocity.shape)
        self._history[self._visible, k] = noisy
        self._last_index[self._visible] = k
        self._last_pose[self._visible] = noisy
        self._last_velocity[self._visible] = velocity

    def _in_sight(self, pose: np.ndarray) -> np.ndarray:
        """Which obstacles the sensor (at the ego's centre) sees past the others: some corner
        or the centre of the footprint has a line of sight that no other footprint crosses."""
        obstacles = self.scenario.obstacles
        boxes = np.array(
            [rectangles(pose[j : j + 1], o.length, o.width)[0] for j, o in enumerate(obstacles)]
        )
        eye = self._state[:2]
        out = np.zeros(len(obstacles), bool)
        for j, box in enumerate(boxes):
            targets = np.vstack([pose[j, :2], shapely.get_coordinates(box)[:4]])
            rays = shapely.linestrings([[eye, target] for target in targets])
            others = np.delete(boxes, j)
            blocked = shapely.intersects(rays[:, None], others[None, :]).any(axis=1)
            out[j] = not blocked.all()
        return out

    @property
    def k(self) -> int:
        """Samples simulated so far (the current sample index)."""
        return self._k

    @property
    def t(self) -> float:
        return self._k * self.scenario.dt

    @property
    def ego_state(self) -> np.ndarray:
        """Current state (the pose ``x, y, theta``)."""
        return self._state.copy()

    @property
    def states(self) -> np.ndarray:
        """Executed states ``(k + 1, nx)``."""
        return np.array(self._states)

    @property
    def inputs(self) -> np.ndarray:
        """Applied (limited) inputs ``(k, nu)``."""
        return np.array(self._inputs).reshape(-1, self._vehicle.nu)

    def trajectory(self) -> np.ndarray:
        """Executed ``(k + 1, nx + nu)`` rows of states then inputs (last input repeated)."""
        inputs = self.inputs
        last = inputs[-1:] if len(inputs) else self._vehicle.rest()[None, :]
        return np.hstack([self.states, np.vstack([inputs, last])])

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` (the model's inputs) for one ``dt``, clipped to the limits and rate limits."""
        u = np.asarray(u, dtype=float).reshape(-1)
        vehicle = self._vehicle
        if u.shape != (vehicle.nu,) or not np.all(np.isfinite(u)):
            raise SignalError(
                f"World.step needs a finite input ({', '.join(vehicle.input_names)}), got {u!r}"
            )
        self._u = vehicle.limit(u, self._u)
        self._state = np.asarray(self._advance(self._u), dtype=float)
        self._inputs.append(self._u.copy())
        self._states.append(self._state.copy())
        self._k += 1
        self._sense()
        return self._state.copy()

    def lights_red(self) -> dict[str, bool]:
        """Each light's state now (True = red)."""
        return {light.id: bool(light.is_red(self.t)[0]) for light in self.scenario.lights}

    def obstacle_poses(self) -> dict[str, np.ndarray]:
        """True obstacle poses ``(x, y, theta)`` now."""
        pose = self._truth()[0]
        return {oid: pose[j].copy() for j, oid in enumerate(self._ids)}

    def obstacle_tracks(self, n_samples: int) -> dict[str, np.ndarray]:
        """True obstacle poses ``(n_samples, 3)`` by id for samples ``0 .. n_samples - 1``."""
        return scenario_tracks(self.scenario, n_samples)

    def describe(self) -> dict:
        """What ``summary.json`` records about the world that ran (``world``)."""
        return {"name": "builtin"}

    def perceive(self) -> Perception:
        """A snapshot of what the sensor has seen so far, with each obstacle's prediction."""
        return Perception(
            k=self._k,
            dt=self.scenario.dt,
            obstacles=self.scenario.obstacles,
            inflate=self.scenario.ego.disc_radius,
            lights=self.scenario.lights,
            history=self._history[:, : self._k + 1].copy(),
            visible=self._visible.copy(),
            seen=self._last_index >= 0,
            last_index=self._last_index.copy(),
            last_pose=self._last_pose.copy(),
            last_velocity=self._last_velocity.copy(),
            horizon=self.scenario.prediction_horizon,
        )

    def true_signals(self, n_samples: int | None = None) -> dict[str, np.ndarray]:
        """Ground-truth obstacle and light signals (for verification and demonstrations)."""
        n = self.scenario.n_samples if n_samples is None else int(n_samples)
        return track_signals(self.scenario, self.obstacle_tracks(n), n)

    def finish(self) -> dict[str, bytes]:
        """End the simulation; the files it produced (name -> content) for the run's folder."""
        return {}
