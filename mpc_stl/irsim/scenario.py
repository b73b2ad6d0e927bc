"""An IR-SIM world file plus a spec file (``docs/irsim.md``) -> a validated ``Scenario``.

The world YAML gives the map (``world``: width, height, offset), the ego (the one robot:
``diff`` -> unicycle, ``acker`` in steer mode -> bicycle; a rectangle centred on its state;
``state``, ``goal``, ``vel_min`` / ``vel_max`` -> the input bounds, ``acce`` -> symmetric rate
limits unless the spec file sets them) and the obstacles (rectangles; no kinematics or
``static`` -> static, a driven one with the ``dash`` behaviour -> waypoints from its state
through its goals at ``vel_max[0]``). The spec file is a scenario TOML without ``[map]`` and
``[[obstacles]]``: timing, sensor, regions, lights, spec, demonstrator, the ego's remaining keys,
and ``[obstacles.ID]`` for what ``dash`` cannot hold (the keys of an ``[[obstacles]]`` entry's
motion). Anything IR-SIM can do that this project cannot represent is refused in one line that
names the file and the entry.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from mpc_stl.errors import ScenarioError
from mpc_stl.irsim import require
from mpc_stl.irsim.export import KINEMATICS
from mpc_stl.validate import MAX_SCENARIO_BYTES
from mpc_stl.vehicles import MODELS as VEHICLES
from scenarios.loader import from_data
from scenarios.model import Scenario

TOP_KEYS = {"world", "gui", "robot", "obstacle", "custom"}
VISUAL = {"color", "plot", "description", "group_name", "goal_threshold", "arrive_mode"}
"""Object keys that change only IR-SIM's drawing or its own goal bookkeeping: accepted, unused."""
ROBOT_KEYS = {"name", "kinematics", "shape", "state", "goal", "vel_min", "vel_max", "acce"}
ROBOT_KEYS |= {"sensors"}  # the ego's lidar is IR-SIM's; the planner perceives object states
OBSTACLE_KEYS = {"name", "kinematics", "shape", "state", "goal", "vel_min", "vel_max", "acce"}
OBSTACLE_KEYS |= {"behavior", "velocity"}
MODELS = {irsim: model for model, irsim in KINEMATICS.items()}
"""IR-SIM's robot kinematics -> this project's vehicle model (the inverse of the export's)."""


def _read(path: Path, what: str) -> str:
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise ScenarioError(
                f"{path}: {size} bytes; a {what} may have at most {MAX_SCENARIO_BYTES}"
            )
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read the {what}: {err}") from None


def read_world(path: Path) -> dict[str, Any]:
    """The world file's top-level mapping (under an optional ``irsim`` key, as IR-SIM reads it)."""
    yaml = require("yaml", "reading an IR-SIM world")
    try:
        data = yaml.safe_load(_read(path, "world file"))
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ScenarioError(f"{path}: YAML syntax error{where}: {problem}") from None
    if isinstance(data, dict) and isinstance(data.get("irsim"), dict):
        data = data["irsim"]
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: an IR-SIM world is a mapping of world, robot, obstacle, ...")
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ScenarioError(
            f"{path}: {unknown[0]}: not an IR-SIM world section ({', '.join(sorted(TOP_KEYS))})"
        )
    return data


class _Entry:
    """One robot or obstacle entry being read, for errors that name the file and the entry."""

    def __init__(self, path: Path, section: str, index: int, data: Any, keys: set[str]) -> None:
        self.label = f"{path}: {section}[{index}]"
        if not isinstance(data, dict):
            raise ScenarioError(f"{self.label}: expected a mapping, got {type(data).__name__}")
        self.data = data
        if "name" in data:
            self.label += f" {data['name']!r}"
        if data.get("number", 1) != 1 or "distribution" in data:
            self.fail("groups (number > 1, distribution) are not supported; list each object")
        for key in sorted(set(data) - keys - VISUAL - {"number"}):
            self.fail(
                f"{key}: not supported by mpc-stl's import (supported: {', '.join(sorted(keys))})"
            )

    def fail(self, message: str) -> None:
        raise ScenarioError(f"{self.label}: {message}")

    def numbers(self, key: str, length: int | None = None, default: Any = None) -> list[float]:
        value = self.data.get(key, default)
        ok = isinstance(value, list) and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        )
        if not ok or (length is not None and len(value) < length):
            self.fail(
                f"{key}: expected a list of {length or 'some'} finite numbers, got {value!r:.60}"
            )
        return [float(v) for v in value]

    def rectangle(self) -> tuple[float, float]:
        shape = self.data.get("shape")
        if not isinstance(shape, dict) or shape.get("name") != "rectangle":
            name = shape.get("name") if isinstance(shape, dict) else shape
            self.fail(f"shape {name!r} is not supported: mpc-stl's objects are rectangles")
        if "wheelbase" in shape:
            self.fail(
                "shape.wheelbase puts the state at the rear axle; mpc-stl's pose is the "
                "footprint's centre: drop shape.wheelbase (the kinematics keep it)"
            )
        extra = sorted(set(shape) - {"name", "length", "width"})
        if extra:
            self.fail(f"shape.{extra[0]}: not supported (a rectangle has length and width)")
        length, width = shape.get("length", 1.0), shape.get("width", 1.0)
        for key, value in (("length", length), ("width", width)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                self.fail(f"shape.{key}: expected a positive number in m, got {value!r:.40}")
        return float(length), float(width)

    def kinematics(self) -> dict[str, Any]:
        kin = self.data.get("kinematics") or {}
        if not isinstance(kin, dict):
            self.fail(f"kinematics: expected a mapping, got {kin!r:.40}")
        if kin.get("noise"):
            self.fail("kinematics.noise is not supported: the loop verifies plans by its own model")
        return kin


def pose(values: list[float]) -> dict[str, float]:
    """An IR-SIM ``[x, y, theta]`` as a scenario pose table (degrees)."""
    return {"x": values[0], "y": values[1], "heading_deg": math.degrees(values[2])}


def _ego(entry: _Entry, spec_ego: dict[str, Any], spec: Path) -> dict[str, Any]:
    kin = entry.kinematics()
    model = MODELS.get(kin.get("name"))
    if model is None:
        entry.fail(
            f"kinematics {kin.get('name')!r} is not supported for the ego "
            f"(supported: {', '.join(MODELS)})"
        )
    if model == "bicycle" and kin.get("mode", "steer") != "steer":
        entry.fail(f"kinematics.mode {kin.get('mode')!r}: only 'steer' is supported")
    length, width = entry.rectangle()
    ego = {"model": model, "length": length, "width": width}
    ego["start"] = pose(entry.numbers("state", 3))
    if "goal" not in entry.data:
        entry.fail("goal: missing (the ego's goal pose [x, y, theta])")
    goal = entry.data["goal"]
    if isinstance(goal, list) and goal and isinstance(goal[0], list):
        entry.data = entry.data | {"goal": goal[-1]}  # a list of goals: the task ends at the last
    ego["goal"] = pose(entry.numbers("goal", 3))
    low = entry.numbers("vel_min", 2, [-1.0, -1.0])
    high = entry.numbers("vel_max", 2, [1.0, 1.0])
    vehicle = VEHICLES[model]
    for i, key in enumerate(vehicle.input_keys):
        ego[key] = [low[i], high[i]]
    if "acce" in entry.data:
        acce = entry.numbers("acce", 2)
        for i, key in enumerate(vehicle.rate_keys):
            if math.isfinite(acce[i]):
                ego[key] = [-acce[i], acce[i]]
    scalars = [p.key for p in vehicle.parameters if not p.interval]  # the bicycle's wheelbase
    for key in scalars:
        ego[key] = kin.get(key, 1.0)  # IR-SIM's default wheelbase
    if not isinstance(spec_ego, dict):
        raise ScenarioError(f"{spec}: ego: expected a table, got {type(spec_ego).__name__}")
    for key in ("model", "length", "width", "start", "goal", *vehicle.input_keys, *scalars):
        if key in spec_ego:
            raise ScenarioError(f"{spec}: ego.{key}: the world file sets it; remove it here")
    return ego | spec_ego


def _obstacle(entry: _Entry, extras: dict[str, Any]) -> dict[str, Any]:
    name = entry.data.get("name")
    if not isinstance(name, str):
        entry.fail("name: every obstacle needs a name (it becomes its id in the spec)")
    length, width = entry.rectangle()
    state = entry.numbers("state", 3)
    out: dict[str, Any] = {"id": name, "length": length, "width": width}
    kin = entry.kinematics()
    behavior = entry.data.get("behavior")
    if kin.get("name") in (None, "static") or not behavior:
        if behavior:
            entry.fail("behavior without kinematics: the obstacle cannot move")
        out |= {"motion": "static", "pose": pose(state)}
    else:
        if kin.get("name") not in ("omni", "omni_angular", "diff"):
            entry.fail(
                f"kinematics {kin.get('name')!r} is not supported for obstacles (omni, omni_angular, diff)"
            )
        if not isinstance(behavior, dict) or behavior.get("name") != "dash":
            shown = behavior.get("name") if isinstance(behavior, dict) else behavior
            entry.fail(f"behavior {shown!r} is not supported: only 'dash' (to its goals)")
        goals = entry.data.get("goal")
        goals = (
            goals if isinstance(goals, list) and goals and isinstance(goals[0], list) else [goals]
        )
        points = [state[:2]]
        for i, goal in enumerate(goals):
            ok = isinstance(goal, list) and len(goal) >= 2
            if not ok or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in goal
            ):
                entry.fail(f"goal[{i}]: expected [x, y] or [x, y, theta], got {goal!r:.40}")
            points.append([float(goal[0]), float(goal[1])])
        speed = entry.numbers("vel_max", 1, [1.0])[0]
        out |= {"motion": "waypoints", "points": points, "speeds": [speed]}
        if extras.get("motion") == "constant_velocity":
            del out["points"], out["speeds"]
            out |= {"pose": pose(state)}
    return out | extras


def load_world(world: Path | str, spec: Path | str | None = None) -> Scenario:
    """The scenario of an IR-SIM world file and its spec file (default: the file named under
    ``custom.mpc_stl.spec`` in the world, as ``mpc-stl scenarios export`` writes it)."""
    world = Path(world)
    data = read_world(world)
    if spec is None:
        named = ((data.get("custom") or {}).get("mpc_stl") or {}).get("spec")
        if not isinstance(named, str):
            raise ScenarioError(
                f"{world}: no spec file given (--spec) and none named under custom.mpc_stl.spec"
            )
        spec = world.parent / named
    spec = Path(spec)
    try:
        tables = tomllib.loads(_read(spec, "spec file"))
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{spec}: TOML syntax error: {err}") from None
    for key in ("map",):
        if key in tables:
            raise ScenarioError(
                f"{spec}: [{key}]: the world file sets it (remove it from the spec file)"
            )
    extras = tables.pop("obstacles", {})
    if not isinstance(extras, dict) or not all(isinstance(v, dict) for v in extras.values()):
        raise ScenarioError(
            f"{spec}: obstacles: expected [obstacles.ID] tables (what dash cannot hold)"
        )
    env = data.get("world") or {}
    if not isinstance(env, dict):
        raise ScenarioError(f"{world}: world: expected a mapping")
    for key in ("obstacle_map",):
        if env.get(key):
            raise ScenarioError(
                f"{world}: world.{key}: grid-map obstacles are not supported (rectangles only)"
            )
    size = {k: env.get(k, 10) for k in ("width", "height")}  # IR-SIM's defaults
    for key, value in size.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ScenarioError(
                f"{world}: world.{key}: expected a positive number in m, got {value!r:.40}"
            )
    offset = env.get("offset", [0.0, 0.0])
    if not (
        isinstance(offset, list)
        and len(offset) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in offset)
    ):
        raise ScenarioError(f"{world}: world.offset: expected [x, y] in m, got {offset!r:.40}")
    x0, y0 = (float(v) for v in offset)
    robots = data.get("robot") or []
    robots = robots if isinstance(robots, list) else [robots]
    if len(robots) != 1:
        raise ScenarioError(
            f"{world}: robot: expected exactly one robot (the ego), got {len(robots)}"
        )
    obstacles = data.get("obstacle") or []
    obstacles = obstacles if isinstance(obstacles, list) else [obstacles]
    entries = [_Entry(world, "obstacle", i, o, OBSTACLE_KEYS) for i, o in enumerate(obstacles)]
    names = {e.data.get("name") for e in entries}
    for oid in extras:
        if oid not in names:
            raise ScenarioError(f"{spec}: obstacles.{oid}: no obstacle of that name in {world}")
    tables["map"] = {
        "bounds": {"xmin": x0, "xmax": x0 + size["width"], "ymin": y0, "ymax": y0 + size["height"]}
    }
    tables["ego"] = _ego(
        _Entry(world, "robot", 0, robots[0], ROBOT_KEYS), tables.get("ego", {}), spec
    )
    tables["obstacles"] = [_obstacle(e, extras.get(e.data.get("name"), {})) for e in entries]
    tables.setdefault("name", world.stem)
    scenario = from_data(tables, Path(f"{world} + {spec.name}"))
    return replace(scenario, path=world)
