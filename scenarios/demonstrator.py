"""The scripted demonstrator: a pure-pursuit driver of the ego's vehicle model, human-like.

Each demonstration drives from one declared start through the (jittered) via-points to the
goal, with a speed profile that reaches the goal around ``arrival_time``: it slows down in
curves (so the pure-pursuit turn rate stays within limits) and brakes into the goal, and its
speed wobbles slowly around the plan. Moving obstacles are ignored, as the paper recorded its
demonstrations without them. The pure-pursuit curvature and the speed become the model's inputs
(``VehicleModel.command``), pass through its limits (``VehicleModel.limit``) and are integrated
by its ``dynamics``, exactly as the world does. A vehicle with a turning radius
(``VehicleModel.max_curvature`` finite, the bicycle) pursues instead the closest path to the
via-points that it can follow, clear of the static obstacles (``_within_curvature``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_stl.errors import ScenarioError
from mpc_stl.vehicles import VehicleModel

_SPACING = 0.05  # m between resampled path points
_STOP_DISTANCE = 0.05  # m from the goal at which the driver stops
_SEGMENTS_PER_M = 2  # resolution of a curvature-limited path
_CURVATURE_SHARE = 0.8  # of the vehicle's largest curvature, room for the pursuit's error
_GOAL_WEIGHT = 10.0  # 1/m^2: end pose vs fit
_BEND_WEIGHT = 1.0  # m^2: squared curvature change against fit, spreads the steering
_SHARPNESS = 20.0  # 1/m: of the smooth max that keeps disc centres out of static obstacles


def _within_curvature(
    points: np.ndarray,
    start_heading: float,
    goal_heading: float,
    vehicle: VehicleModel,
    keep_out: np.ndarray,
    segments: int,
) -> np.ndarray:
    """The path closest to the polyline ``points`` (start ... goal) that ``vehicle`` can
    follow: ``segments`` equal segments whose heading changes by at most
    ``_CURVATURE_SHARE * vehicle.max_curvature`` per metre, leaving the start along
    ``start_heading``; each node as close as possible to the polyline point at the same share
    of its length, the end near the goal and along ``goal_heading`` (least squares, IPOPT),
    with every footprint disc centre at the path's nodes (every ``1 / _SEGMENTS_PER_M`` m)
    outside the ``keep_out`` boxes ``(k, 4)`` (``xlb, xub, ylb, yub``, already grown by the disc
    radius).

    Via-points drawn for a vehicle that turns on the spot ask a car for turns it cannot make;
    pursued anyway they end nose-first in the kerb, and the closest curvature-limited path
    alone cuts the corner of the obstacles they were drawn around. A vehicle that turns on
    the spot (``max_curvature`` inf) gets ``points`` unchanged.
    """
    curvature = vehicle.max_curvature
    if not np.isfinite(curvature):
        return points
    n = segments
    dense, arc = _resample(points)
    share = np.linspace(0.0, arc[-1], n + 1)
    target = np.column_stack(
        [np.interp(share, arc, dense[:, 0]), np.interp(share, arc, dense[:, 1])]
    )
    step = np.diff(target, axis=0)
    guess = np.unwrap(np.concatenate([[start_heading], np.arctan2(step[:, 1], step[:, 0])]))[1:]
    # the goal heading on the guess's branch: (goal - phi)^2 must not see a 2 pi turn
    goal_heading = guess[-1] + float(np.angle(np.exp(1j * (goal_heading - guess[-1]))))
    offsets = tuple(float(d) for d in vehicle.disc_offsets)
    boxes = tuple(tuple(float(v) for v in box) for box in keep_out)
    solver, bounds = _path_solver(n, _CURVATURE_SHARE * curvature, offsets, boxes)
    result = solver(
        x0=np.concatenate([target[1:, 0], target[1:, 1], guess, [arc[-1] / n]]),
        p=np.concatenate([target[:, 0], target[:, 1], [start_heading, goal_heading]]),
        **bounds,
    )
    if not solver.stats()["success"]:
        raise ScenarioError(
            f"demonstrator: no path along the via-points within the ego's {curvature:.3g} 1/m "
            f"curvature and clear of the static obstacles ({solver.stats()['return_status']})"
        )
    solution = np.asarray(result["x"]).ravel()
    return np.vstack([points[0], np.column_stack([solution[:n], solution[n : 2 * n]])])


@functools.lru_cache(maxsize=8)
def _path_solver(
    n: int, curvature: float, offsets: tuple[float, ...], boxes: tuple[tuple[float, ...], ...]
) -> tuple[ca.Function, dict]:
    """The NLP of ``_within_curvature`` (built once per size, vehicle and obstacles) and its
    bounds. Parameters: the target polyline points ``(n + 1)`` x then y (the first is the
    start), the start and the goal headings; the goal is the last target point."""
    # nodes p_i and segment headings phi_i are variables, so every constraint is local
    px, py, phi, ds = (
        ca.SX.sym(name, size) for name, size in (("x", n), ("y", n), ("phi", n), ("ds", 1))
    )
    target = ca.SX.sym("target", 2 * (n + 1))
    start_heading, goal_heading = ca.SX.sym("start_heading"), ca.SX.sym("goal_heading")
    tx, ty = target[: n + 1], target[n + 1 :]
    xs, ys = ca.vertcat(tx[0], px), ca.vertcat(ty[0], py)
    links = ca.vertcat(ca.diff(xs) - ds * ca.cos(phi), ca.diff(ys) - ds * ca.sin(phi))
    fit = (ca.sumsqr(xs - tx) + ca.sumsqr(ys - ty)) / (n + 1)
    fit += _GOAL_WEIGHT * (
        (xs[-1] - tx[-1]) ** 2 + (ys[-1] - ty[-1]) ** 2 + (goal_heading - phi[-1]) ** 2
    )
    turn = ca.vertcat(phi[0] - start_heading, ca.diff(phi))
    limit = curvature * ds * ca.vertcat(0.5, ca.DM.ones(n - 1))
    bend = _BEND_WEIGHT * ca.sumsqr(ca.diff(turn)) / ds**2
    clear = []  # per disc centre and box: the smooth max of the four sides' distances
    for offset in offsets:
        cx, cy = px + offset * ca.cos(phi), py + offset * ca.sin(phi)
        for xlb, xub, ylb, yub in boxes:
            sides = [xlb - cx, cx - xub, ylb - cy, cy - yub]
            top = ca.fmax(ca.fmax(sides[0], sides[1]), ca.fmax(sides[2], sides[3]))
            total = sum(ca.exp(_SHARPNESS * (side - top)) for side in sides)
            clear.append(top + ca.log(total) / _SHARPNESS)  # log-sum-exp, overflow-free
    constraints = ca.vertcat(links, turn - limit, -turn - limit, *clear)
    n_clear = constraints.shape[0] - 4 * n
    solver = ca.nlpsol(
        "path",
        "ipopt",
        {
            "x": ca.vertcat(px, py, phi, ds),
            "p": ca.vertcat(target, start_heading, goal_heading),
            "f": fit + bend,
            "g": constraints,
        },
        {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"},
    )
    # the smooth max exceeds the max by at most log(4) / k: asking that much more is sound
    bounds = {
        "lbg": np.concatenate(
            [np.zeros(2 * n), np.full(2 * n, -np.inf), np.full(n_clear, np.log(4) / _SHARPNESS)]
        ),
        "ubg": np.concatenate([np.zeros(4 * n), np.full(n_clear, np.inf)]),
        "lbx": np.concatenate([np.full(3 * n, -np.inf), [1e-3]]),
    }
    return solver, bounds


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
        self,
        vehicle: VehicleModel,
        goal: np.ndarray,
        duration: float,
        n_samples: int,
        seed: int,
        keep_out: np.ndarray | None = None,
    ) -> list[np.ndarray]:
        """One demonstration per declared start, ``(n_samples, nx + nu)``: states, inputs.
        ``keep_out`` ``(k, 4)``: static obstacle boxes (grown by the disc radius) that a
        curvature-limited vehicle's path keeps its discs out of (see ``_within_curvature``)."""
        keep_out = np.zeros((0, 4)) if keep_out is None else np.asarray(keep_out, dtype=float)
        nominal = [np.vstack([start[:2], self.via, goal[:2]]) for start in self.starts]
        length = max(float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in nominal)
        segments = max(int(length * _SEGMENTS_PER_M), 4)  # one size: one NLP for all demos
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
            out.append(
                _drive(
                    self, vehicle, goal, n_samples, pose, via, arrival, wobble, keep_out, segments
                )
            )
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
    keep_out: np.ndarray,
    segments: int,
) -> np.ndarray:
    dt = vehicle.dt
    heading = np.array([np.cos(goal[2]), np.sin(goal[2])])
    beyond = goal[:2] + 2.0 * demo.lookahead * heading
    drivable = _within_curvature(
        np.vstack([start[:2], via, goal[:2]]), start[2], goal[2], vehicle, keep_out, segments
    )
    path, arc = _resample(np.vstack([drivable, beyond]))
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
