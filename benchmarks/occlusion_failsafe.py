"""How fast may the ego pass an occluder if it must always keep a stop that no hidden agent can
reach? A design measurement for an occlusion-aware planner (docs/safety.md, *Occlusion*).

For ego positions along its start lane, the hidden region is what the sensor (at the ego's
centre, within its range) cannot see behind the scenario's static obstacles (shapely shadows,
minus the obstacles themselves). A hidden agent there has the largest declared ``max_speed`` of
the moving obstacles and their largest half-diagonal. A speed ``v`` is fail-safe when, after one
more step at ``v``, the vehicle's own brake (its rate limits, from ``Vehicle.brake``) keeps the
ego clear of everything such an agent can reach, at every sample until it stands (an agent
walking into a standing ego is the agent's doing, as in ``excuse_standing``). Two readings of
"clear": the ego's front face (the ego answers for what it drives into) and its whole disc
cover (what the STL avoid predicates judge). Prints the largest fail-safe speed per position.

    python benchmarks/occlusion_failsafe.py [--scenario occluded] [--step 0.5]
"""

from __future__ import annotations

import argparse

import numpy as np
import shapely

import scenarios
from scenarios.model import rectangles


def shadow(eye: np.ndarray, occluder: shapely.Polygon, far: float) -> shapely.Geometry:
    """What ``occluder`` hides from ``eye`` out to ``far`` metres (the occluder excluded)."""
    corners = np.asarray(occluder.exterior.coords)[:-1]
    rays = corners - eye
    ends = eye + rays / np.linalg.norm(rays, axis=1)[:, None] * far
    return shapely.MultiPoint(np.vstack([corners, ends])).convex_hull.difference(occluder)


def _stop(vehicle, pose: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray]:
    """States after one more step at speed ``v`` from ``pose``, then the vehicle's brake until
    it stands, and whether the ego moved into each."""
    u = vehicle.command(v, 0.0)
    state = np.concatenate([pose, u])[: vehicle.nx]
    states, moved = [vehicle.dynamics.next_state(state, u)], [v > 0]
    for command in vehicle.brake(u, 200):
        if abs(command[0]) < 1e-9:
            break
        states.append(vehicle.dynamics.next_state(states[-1], command))
        moved.append(True)
    return np.array(states), np.array(moved)


def fail_safe_speeds(scenario, x: float, speeds: np.ndarray) -> tuple[float, float]:
    """The largest fail-safe speed at ego position ``x`` (start lane and heading), by the
    front-face and the disc-cover reading."""
    ego, vehicle = scenario.ego, scenario.ego.vehicle
    start = np.array(ego.start, dtype=float)
    pose = np.array([x, start[1], start[2]])
    static = [o for o in scenario.obstacles if o.is_static]
    agents = [o for o in scenario.obstacles if not o.is_static]
    agent_speed = max(o.prediction.max_speed or 0.0 for o in agents)
    agent_radius = max(o.half_diagonal for o in agents)
    occluders = [rectangles(o.poses(0.0), o.length, o.width)[0] for o in static]
    eye = pose[:2]
    sight = shapely.Point(eye).buffer(scenario.sensor_range).intersection(scenario.bounds)
    far = 2.0 * scenario.sensor_range
    hidden = shapely.union_all([shadow(eye, occ, far) for occ in occluders]).intersection(sight)
    hidden = hidden.difference(shapely.union_all(occluders))
    best = {"front": 0.0, "discs": 0.0}
    open_readings = set(best)  # readings whose speeds so far were all fail-safe
    for v in speeds:
        states, moved = _stop(vehicle, pose, float(v))
        reach = agent_radius + agent_speed * scenario.dt * np.arange(1, len(states) + 1)
        heading = states[:, 2]
        centre = states[:, :2] + 0.5 * ego.length * np.column_stack(
            [np.cos(heading), np.sin(heading)]
        )
        side = 0.5 * ego.width * np.column_stack([-np.sin(heading), np.cos(heading)])
        faces = shapely.linestrings(np.stack([centre - side, centre + side], axis=1))
        discs = vehicle.disc_centres(states)  # (m, discs, 2)
        clear = {
            "front": shapely.distance(faces, hidden) > reach,
            "discs": shapely.distance(shapely.points(discs), hidden).min(axis=1)
            > reach + ego.disc_radius,
        }
        for reading in list(open_readings):
            if clear[reading][moved].all():
                best[reading] = float(v)
            else:
                open_readings.discard(reading)
        if not open_readings:
            break
    return best["front"], best["discs"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="occluded")
    parser.add_argument("--step", type=float, default=0.5, help="ego positions every STEP m")
    args = parser.parse_args()
    scenario = scenarios.load(args.scenario)
    vehicle = scenario.ego.vehicle
    v_max = float(vehicle.u_bounds[1][0])
    speeds = np.arange(0.0, v_max + 1e-9, 0.05)
    static = [o for o in scenario.obstacles if o.is_static]
    xmax = max(o.poses(0.0)[0, 0] + o.length for o in static) + scenario.ego.length
    print(
        f"{scenario.name}: largest fail-safe speed (m/s, of {v_max:g}) along y = "
        f"{scenario.ego.start[1]:g} m; hidden agent: the moving obstacles' largest max_speed "
        "and half-diagonal"
    )
    print(f"{'x [m]':>7} {'front face':>11} {'disc cover':>11}")
    for x in np.arange(scenario.ego.start[0], xmax + 1e-9, args.step):
        front, discs = fail_safe_speeds(scenario, float(x), speeds)
        print(f"{x:>7.1f} {front:>11.2f} {discs:>11.2f}")


if __name__ == "__main__":
    main()
