"""A scenario as an IR-SIM world file plus a sidecar TOML (``mpc-stl scenarios export``).

The world YAML holds what IR-SIM has a place for: the map bounds (``world``: width, height,
offset), the integration step ``dt / substeps``, the ego as a robot with the kinematics of its
model (``diff`` for the unicycle, ``acker`` in steer mode for the bicycle, the pose at the
footprint's centre as in this project), its input bounds, start and goal, and each obstacle as a
rectangle: static ones without kinematics, moving ones as ``omni_angular`` robots of IR-SIM's
``dash`` behaviour through their waypoints at their speed. The sidecar TOML holds the rest in
this project's scenario format (``docs/scenarios.md``): timing, sensor, regions, lights, spec,
the ego's rate limits and goal region, the demonstrator, randomisation, and per obstacle what
``dash`` cannot express (``[obstacles.ID]``: per-segment ``speeds``, ``start_time``,
``pauses``, ``known``, or ``motion = "constant_velocity"``). ``mpc_stl.irsim.scenario`` reads
the pair back; the world file loads with ``irsim.make`` on its own.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from mpc_stl.atomic import write_text
from mpc_stl.errors import ScenarioError
from mpc_stl.irsim import EGO, SUBSTEPS, require
from mpc_stl.validate import integer
from mpc_stl.vehicles import VehicleModel
from scenarios.model import Obstacle, Scenario
from scenarios.motion import ConstantVelocity, Static, Waypoints

YAW_RATE = 100.0
"""rad/s: the yaw-rate bound of moving obstacles. A scenario's obstacle turns at a waypoint at
once; IR-SIM's ``dash`` turns at most this fast, so it follows within a few milliseconds."""
WORLD_KEYS = ("map", "obstacles")
"""Top-level scenario tables that the world file holds instead of the sidecar."""


KINEMATICS = {"unicycle": "diff", "bicycle": "acker"}
"""Each vehicle model's IR-SIM kinematics (the same equations, see docs/irsim.md)."""


def kinematics(vehicle: VehicleModel) -> dict[str, Any]:
    """IR-SIM's ``kinematics`` block for a vehicle model."""
    name = KINEMATICS.get(vehicle.name)
    if name is None:
        raise ScenarioError(f"vehicle model {vehicle.name!r} has no IR-SIM counterpart")
    if name == "acker":
        return {"name": name, "mode": "steer", "wheelbase": float(vehicle.wheelbase)}
    return {"name": name}


def robot_state(vehicle: VehicleModel, pose: np.ndarray) -> list[float]:
    """IR-SIM's state of the ego at ``pose``: ``x, y, theta`` (and the steer angle 0 for
    ``acker``, whose state carries it)."""
    state = [float(v) for v in pose]
    return [*state, 0.0] if vehicle.name == "bicycle" else state


def _floats(values) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def _obstacle(obs: Obstacle, duration: float) -> dict[str, Any]:
    """One IR-SIM obstacle entry: a rectangle, static or driven by ``dash`` through its path."""
    entry: dict[str, Any] = {
        "name": obs.id,
        "shape": {"name": "rectangle", "length": float(obs.length), "width": float(obs.width)},
        "state": _floats(obs.poses(0.0)[0]),
    }
    motion = obs.motion
    if isinstance(motion, Static):
        return entry
    if isinstance(motion, ConstantVelocity):
        speed, goals = motion.speed, [motion.pose(duration)[0]]
    else:
        speed = float(np.max(motion.speeds))
        headings = np.arctan2(*np.diff(motion.points, axis=0)[:, ::-1].T)
        goals = [[*p, h] for p, h in zip(motion.points[1:], headings, strict=True)]
    v0 = motion.velocity(0.0)[0]
    theta = float(entry["state"][2])
    forward = v0[0] * np.cos(theta) + v0[1] * np.sin(theta)
    lateral = -v0[0] * np.sin(theta) + v0[1] * np.cos(theta)
    entry.update(
        kinematics={"name": "omni_angular"},
        behavior={"name": "dash"},
        goal=[_floats(g) for g in goals],
        vel_max=[float(speed), float(speed), YAW_RATE],
        vel_min=[-float(speed), -float(speed), -YAW_RATE],
        velocity=[float(forward), float(lateral), 0.0],
        plot={"show_trajectory": True},
    )
    return entry


def _extras(obs: Obstacle) -> dict[str, Any]:
    """What ``dash`` cannot hold about an obstacle's motion (the sidecar's ``[obstacles.ID]``)."""
    motion, out = obs.motion, {}
    if isinstance(motion, ConstantVelocity):
        out = {"motion": "constant_velocity", "speed": float(motion.speed)}
    elif isinstance(motion, Waypoints):
        if np.ptp(motion.speeds) > 0:
            out["speeds"] = _floats(motion.speeds)
        if motion.start_time > 0:
            out["start_time"] = float(motion.start_time)
        if len(motion.pauses):
            out["pauses"] = [_floats(p) for p in motion.pauses]
    if obs.known != obs.is_static:
        out["known"] = bool(obs.known)
    return out


def world_file(scenario: Scenario, sidecar: str, substeps: int = SUBSTEPS) -> dict[str, Any]:
    """The IR-SIM world (a dict for ``yaml.safe_dump``); ``sidecar`` is the TOML's file name,
    recorded under ``custom.mpc_stl`` so ``mpc-stl run world.yaml`` finds it."""
    integer(substeps, "substeps", minimum=1, maximum=1000)
    xmin, ymin, xmax, ymax = (float(v) for v in scenario.bounds.bounds)
    ego, vehicle = scenario.ego, scenario.ego.vehicle
    for obs in scenario.obstacles:
        if obs.id == EGO:
            raise ScenarioError(
                f"{scenario.path}: obstacle id {EGO!r} is the ego's name in IR-SIM; rename it"
            )
    low, high = vehicle.u_bounds
    robot = {
        "name": EGO,
        "kinematics": kinematics(vehicle),
        "shape": {"name": "rectangle", "length": float(ego.length), "width": float(ego.width)},
        "state": robot_state(vehicle, ego.start),
        "goal": _floats(ego.goal),
        "vel_min": _floats(low),
        "vel_max": _floats(high),
        "plot": {"show_trajectory": True, "show_goal": True},
    }
    return {
        "world": {
            "width": xmax - xmin,
            "height": ymax - ymin,
            "offset": [xmin, ymin],
            "step_time": scenario.dt / substeps,
            "sample_time": scenario.dt,
            "collision_mode": "unobstructed",
        },
        "robot": [robot],
        "obstacle": [_obstacle(o, scenario.duration) for o in scenario.obstacles],
        "custom": {"mpc_stl": {"spec": sidecar, "dt": scenario.dt, "substeps": substeps}},
    }


def sidecar(data: dict[str, Any], scenario: Scenario) -> dict[str, Any]:
    """The scenario file's tables without what the world file holds (``data`` is its TOML)."""
    out = {k: v for k, v in data.items() if k not in WORLD_KEYS}
    vehicle = scenario.ego.vehicle
    in_world = {"length", "width", "start", "goal", "model", *vehicle.input_keys}
    in_world |= {p.key for p in vehicle.parameters if not p.interval}
    out["ego"] = {k: v for k, v in data["ego"].items() if k not in in_world}
    extras = {o.id: _extras(o) for o in scenario.obstacles}
    if any(extras.values()):
        out["obstacles"] = {k: v for k, v in extras.items() if v}
    return out


def export(source: str | Path, out: Path, *, substeps: int = SUBSTEPS) -> tuple[Path, Path]:
    """Write ``NAME.yaml`` (the IR-SIM world) and ``NAME.toml`` (the sidecar) into ``out`` for a
    built-in name or a scenario TOML file; returns both paths."""
    import scenarios

    yaml = require("yaml", "IR-SIM export")
    tomli_w = require("tomli_w", "IR-SIM export")
    if str(source).endswith((".yaml", ".yml")):
        raise ScenarioError(f"{source}: already an IR-SIM world; export reads scenario TOML files")
    scenario = scenarios.load(source)
    data = tomllib.loads(Path(scenario.path).read_text(encoding="utf-8"))
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ScenarioError(f"--out {out}: cannot create the directory: {err}") from None
    world_path, side_path = out / f"{scenario.name}.yaml", out / f"{scenario.name}.toml"
    world = world_file(scenario, side_path.name, substeps)
    header = (
        f"# IR-SIM world of the mpc-stl scenario {scenario.name!r}: irsim.make('{world_path.name}')\n"
        f"# spec, regions, lights and timing are in {side_path.name} (mpc-stl run {world_path.name})\n"
    )
    try:
        write_text(
            world_path, header + yaml.safe_dump(world, sort_keys=False, default_flow_style=None)
        )
        write_text(side_path, tomli_w.dumps(sidecar(data, scenario)))
    except OSError as err:
        raise ScenarioError(f"--out {out}: cannot write the files: {err}") from None
    return world_path, side_path
