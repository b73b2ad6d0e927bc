"""How fast may the ego pass an occluder if it must always keep a stop that no hidden agent can
reach? The measurement behind the ``nlp`` planner's fail-safe speed (docs/safety.md,
*Occlusion*).

For ego positions along its start lane, the hidden region is what the sensor (at the ego's
centre, within its range) cannot see behind the scenario's static obstacles
(``mpc_stl.occlusion.hidden_region``). A hidden agent there has the largest declared
``max_speed`` of the moving obstacles and their largest half-diagonal. A speed ``v`` is
fail-safe when, after one more step at ``v``, the vehicle's own brake keeps the ego clear of
everything such an agent can reach, at every sample until it stands (an agent walking into a
standing ego is the agent's doing, as in ``excuse_standing``). Two readings of "clear": the
ego's front face (the ego answers for what it drives into; the planner's reading) and its whole
disc cover (what the STL avoid predicates judge). Prints the largest fail-safe speed per
position by both readings (of speeds 0.05 m/s apart, every slower one fail-safe too), rolled out
here sample by sample, beside what the planner keeps there (``fail_safe_speed``: the front face
on distances tabulated 0.05 m apart, one speed step below its largest).

    python benchmarks/occlusion_failsafe.py [--scenario occluded] [--step 0.5]
"""

from __future__ import annotations

import argparse

import numpy as np
import shapely

import scenarios
from mpc_stl.occlusion import (
    fail_safe_speed,
    hidden_agent,
    hidden_region,
    occluders,
    stop_states,
)


def fail_safe_speeds(scenario, pose: np.ndarray, speeds: np.ndarray) -> tuple[float, float]:
    """The largest fail-safe speed at ``pose`` (every slower one fail-safe too), by the
    front-face and the disc-cover reading."""
    ego, vehicle = scenario.ego, scenario.ego.vehicle
    agent = hidden_agent(scenario)
    hidden = hidden_region(pose[:2], occluders(scenario), scenario.sensor_range, scenario.bounds)
    best = {"front": 0.0, "discs": 0.0}
    open_readings = set(best)  # readings whose speeds so far were all fail-safe
    for v in speeds[speeds > 0]:
        states = stop_states(vehicle, pose, float(v))
        reach = agent.radius + agent.speed * scenario.dt * np.arange(1, len(states) + 1)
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
            if clear[reading].all():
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
    planner = fail_safe_speed(scenario)
    if planner is None:
        raise SystemExit(f"{scenario.name}: nothing can hide (no occlusion or no occluder)")
    v_max = planner.v_max
    speeds = np.arange(0.0, v_max + 1e-9, 0.05)
    start = np.array(scenario.ego.start, dtype=float)
    xmax = max(b.bounds[2] for b in occluders(scenario)) + scenario.ego.length
    print(
        f"{scenario.name}: largest fail-safe speed (m/s, of {v_max:g}) along y = {start[1]:g} m, "
        "heading as at the start; hidden agent: the moving obstacles' largest max_speed and "
        "half-diagonal"
    )
    print(f"{'x [m]':>7} {'front face':>11} {'disc cover':>11} {'planner':>8}")
    for x in np.arange(start[0], xmax + 1e-9, args.step):
        pose = np.array([x, start[1], start[2]])
        front, discs = fail_safe_speeds(scenario, pose, speeds)
        kept = float(planner(pose[0], pose[1], pose[2]))
        print(f"{x:>7.1f} {front:>11.2f} {discs:>11.2f} {kept:>8.2f}")


if __name__ == "__main__":
    main()
