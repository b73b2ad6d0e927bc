"""TOML scenario files -> validated ``Scenario`` (every error names the file and the key).

The format is documented in ``docs/scenarios.md``. Numbers are plain SI values (m, s, m/s,
rad/s, m/s^2, rad/s^2); angles are written in degrees under keys ending in ``_deg``.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from mpc_stl.errors import ScenarioError, SpecError
from mpc_stl.validate import (
    MAX_SCENARIO_BYTES,
    MAX_SEED,
    MAX_SPEC_CHARS,
    MAX_STEPS,
)
from mpc_stl.vehicles import DEFAULT_MODEL, MODELS, InputLimits, VehicleModel
from scenarios import motion as mo
from scenarios.demonstrator import Demonstrator
from scenarios.model import (
    PREDICTIONS,
    REGION_KINDS,
    Ego,
    Light,
    Obstacle,
    Prediction,
    Randomize,
    Scenario,
    rectangles,
)
from scenarios.spec import automatic_definitions

_MISSING = object()
_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
NAME_PATTERN = re.compile(r"[A-Za-z][A-Za-z0-9_.-]{0,63}\Z")
"""A scenario name: it becomes part of file and folder names (``runs/NAME-nlp-seed0``,
``scenario_NAME.png``), so letters, digits, ``_ . -``, starting with a letter, at most 64."""
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")

# Largest magnitude of a number by unit: generous for any road scene, and far from where
# floating point or the geometry library lose their meaning.
MAX_MAGNITUDE = {
    "m": 1e6,
    "s": 1e6,
    "m/s": 1e3,
    "rad/s": 1e3,
    "m/s^2": 1e4,
    "rad/s^2": 1e4,
    "deg": 360.0,
    "1 (relative)": 10.0,
    "1 (factor)": 100.0,
}
MAX_ITEMS = 1000
"""Most entries of any array or table in a scenario file (obstacles, regions, points, ...)."""
MAX_DISCS = 32
"""Most discs covering the ego footprint."""
MAX_DEMONSTRATIONS = 100
"""Most demonstrations (each is simulated, and all are learnt from)."""
MAX_SIGNAL_BYTES = 2**30
"""Memory the scenario's signals and demonstrations may take (samples x signals x 8 bytes)."""
_UNITS = "plain numbers in SI units (m, s, m/s, rad/s); angles in degrees under *_deg keys"


def builtin_dir() -> Path:
    return Path(str(resources.files("scenarios") / "builtin"))


def names() -> list[str]:
    """Names of the built-in scenarios (the file stems under ``scenarios/builtin``)."""
    return sorted(p.stem for p in builtin_dir().glob("*.toml"))


def load(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or any scenario file by path, and validate it."""
    if not isinstance(name_or_path, str | Path):
        raise ScenarioError(
            f"a scenario is a built-in name or a file path, got {type(name_or_path).__name__}"
        )
    shown = _show(str(name_or_path))
    if "\x00" in str(name_or_path):
        raise ScenarioError(f"{shown}: a scenario name or path cannot contain a NUL character")
    path = Path(name_or_path)
    if str(name_or_path) in names():
        path = builtin_dir() / f"{name_or_path}.toml"
    else:
        try:
            is_file = path.is_file()
        except OSError:
            is_file = False
        if not is_file:
            raise ScenarioError(
                f"{shown}: no such scenario file or built-in name (built-in: {', '.join(names())})"
            )
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise ScenarioError(
                f"{path}: {size} bytes; a scenario file may have at most {MAX_SCENARIO_BYTES}"
            )
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: TOML syntax error: {err}") from None
    except RecursionError:  # tomllib reads nested arrays / inline tables recursively
        raise ScenarioError(f"{path}: TOML arrays or tables nested too deeply") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read: {err}") from None
    return _build(data, path)


def from_data(data: dict, file: Path) -> Scenario:
    """Validate parsed scenario tables as ``load`` does; errors name ``file`` and the key. Used
    by readers of other formats (``mpc_stl.irsim.scenario``: an IR-SIM world + a spec file)."""
    return _build(data, Path(file))


def _show(value: Any, width: int = 60) -> str:
    """``repr`` of a value from a file, cut to ``width`` characters for messages."""
    text = repr(value)
    return text if len(text) <= width else text[: width - 4] + "...'"


def check_name(name: Any, what: str = "name", hint: str = "") -> str:
    """A valid scenario name (see ``NAME_PATTERN``), else :class:`ScenarioError`."""
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise ScenarioError(
            f"{what}: {_show(name)} is not a valid scenario name: 1 to 64 letters, digits, "
            "'_', '.' or '-', starting with a letter (it becomes part of file and folder "
            f"names){hint}"
        )
    return name


class _Table:
    """One TOML table being read: typed getters that name the key, and an unknown-key check."""

    def __init__(self, data: Any, where: str, file: Path) -> None:
        self.file = file
        self.where = where
        if not isinstance(data, dict):
            self.fail(f"expected a table, got {type(data).__name__}")
        self.data = data
        self.used: set[str] = set()

    def fail(self, message: str, key: str | None = None) -> None:
        place = f"{self.where}.{key}" if key and self.where else (key or self.where)
        raise ScenarioError(
            f"{self.file}: {place}: {message}" if place else f"{self.file}: {message}"
        )

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            self.fail("missing required key", key)
        return default

    def number(
        self,
        key: str,
        unit: str,
        default: Any = _MISSING,
        *,
        positive: bool = False,
        nonnegative: bool = False,
    ) -> float:
        value = self.raw(key, default)
        return self.check_number(value, key, unit, positive=positive, nonnegative=nonnegative)

    def check_number(
        self, value: Any, key: str, unit: str, *, positive: bool = False, nonnegative: bool = False
    ) -> float:
        if isinstance(value, str):
            self.fail(
                f"expected a number in {unit}, got the string {_show(value)} (write {_UNITS})", key
            )
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(
                f"expected a number in {unit}, got {type(value).__name__} {_show(value)}", key
            )
        value = float(value)
        if not math.isfinite(value):
            self.fail(f"must be finite, got {value}", key)
        limit = MAX_MAGNITUDE.get(unit)
        if limit is not None and abs(value) > limit:
            self.fail(f"{value:g} {unit} is out of range: at most {limit:g} in magnitude", key)
        if positive and value <= 0:
            self.fail(f"must be positive, got {value:g} {unit}", key)
        if nonnegative and value < 0:
            self.fail(f"must not be negative, got {value:g} {unit}", key)
        return value

    def integer(
        self, key: str, default: Any = _MISSING, *, minimum: int = 1, maximum: int = MAX_STEPS
    ) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(f"expected an integer, got {type(value).__name__} {_show(value)}", key)
        if value < minimum:
            self.fail(f"must be >= {minimum}, got {value}", key)
        if value > maximum:
            shown = str(value) if value < 10**15 else f"{value:.3g}"
            self.fail(f"must be <= {maximum}, got {shown}", key)
        return value

    def string(self, key: str, default: Any = _MISSING, *, longest: int = 1000) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            self.fail(f"expected a string, got {type(value).__name__} {_show(value)}", key)
        if len(value) > longest:
            self.fail(f"a string of {len(value)} characters; at most {longest}", key)
        if _CONTROL.search(value):
            self.fail(f"{_show(value)} contains a control character", key)
        return value

    def table(self, key: str, default: Any = _MISSING) -> _Table:
        value = self.raw(key, default)
        return _Table(value, f"{self.where}.{key}" if self.where else key, self.file)

    def tables(self, key: str) -> list[_Table]:
        value = self.raw(key, [])
        if not isinstance(value, list):
            self.fail(f"expected an array of tables ([[{key}]]), got {type(value).__name__}", key)
        self.count(key, value)
        return [_Table(item, f"{key}[{i}]", self.file) for i, item in enumerate(value)]

    def count(self, key: str, items: Any) -> None:
        """Refuse more than ``MAX_ITEMS`` entries before reading any of them."""
        if len(items) > MAX_ITEMS:
            self.fail(f"{len(items)} entries; at most {MAX_ITEMS}", key)

    def numbers(self, key: str, unit: str, length: int | None = None) -> np.ndarray:
        value = self.raw(key)
        if not isinstance(value, list) or not value:
            self.fail(f"expected a non-empty array of numbers in {unit}", key)
        self.count(key, value)
        out = np.array([self.check_number(v, key, unit) for v in value])
        if length is not None and out.size != length:
            self.fail(f"expected {length} numbers, got {out.size}", key)
        return out

    def interval(self, key: str, unit: str, default: Any = _MISSING) -> tuple[float, float]:
        if default is not _MISSING and key not in self.data:
            self.used.add(key)
            return default
        low, high = self.numbers(key, unit, 2)
        if low > high:
            self.fail(f"expected [low, high] with low <= high, got [{low:g}, {high:g}]", key)
        return float(low), float(high)

    def points(self, key: str, minimum: int) -> np.ndarray:
        value = self.raw(key)
        ok = isinstance(value, list) and all(isinstance(p, list) and len(p) == 2 for p in value)
        if not ok or len(value) < minimum:
            self.fail(f"expected an array of at least {minimum} [x, y] points in m", key)
        self.count(key, value)
        return np.array([[self.check_number(c, key, "m") for c in p] for p in value])

    def pose(self, key: str) -> np.ndarray:
        tab = self.table(key)
        pose = np.array(
            [
                tab.number("x", "m"),
                tab.number("y", "m"),
                math.radians(tab.number("heading_deg", "deg")),
            ]
        )
        tab.finish()
        return pose

    def identifier(self, key: str) -> str:
        value = self.string(key)
        if not _IDENT.match(value) or len(value) > 64:
            self.fail(
                f"{_show(value)} is not a valid id (letters, digits and '_', starting with a letter, "
                "at most 64 characters), "
                "because it becomes part of signal and formula names",
                key,
            )
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            key = unknown[0]
            close = difflib.get_close_matches(key, sorted(self.used), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            known = ", ".join(sorted(self.used))
            self.fail(f"unknown key{hint}; known keys here: {known}", key)


def _region(tab: _Table) -> tuple[shapely.Polygon, str]:
    kind = tab.string("kind", "lane")
    if kind not in REGION_KINDS:
        tab.fail(f"unknown region kind {kind!r}; known: {', '.join(REGION_KINDS)}", "kind")
    if tab.has("box") == tab.has("polygon"):
        tab.fail("give exactly one of 'box' or 'polygon'")
    if tab.has("box"):
        box = tab.table("box")
        xmin, xmax = box.number("xmin", "m"), box.number("xmax", "m")
        ymin, ymax = box.number("ymin", "m"), box.number("ymax", "m")
        box.finish()
        if xmin >= xmax or ymin >= ymax:
            box.fail(
                f"empty box: needs xmin < xmax and ymin < ymax, got {[xmin, xmax, ymin, ymax]}"
            )
        polygon = shapely.box(xmin, ymin, xmax, ymax)
    else:
        polygon = shapely.Polygon(tab.points("polygon", 3))
        hull = polygon.convex_hull
        if not polygon.is_valid or polygon.area <= 0 or abs(hull.area - polygon.area) > 1e-9:
            tab.fail("the polygon must be convex with a positive area", "polygon")
    tab.finish()
    return polygon, kind


def _vehicle_keys() -> set[str]:
    """Every ``[ego]`` key some vehicle model reads."""
    return {p.key for model in MODELS.values() for p in model.parameters}


def _vehicle(tab: _Table, dt: float, length: float, width: float, discs: int) -> VehicleModel:
    """The ``[ego] model = ...`` and its own keys (see ``mpc_stl.vehicles``). A key of another
    model is an error that names the model, so a unicycle file with ``steer`` says so."""
    name = tab.string("model", DEFAULT_MODEL)
    if name not in MODELS:
        tab.fail(f"unknown vehicle model {_show(name)}; known: {', '.join(MODELS)}", "model")
    model = MODELS[name]
    own = {p.key for p in model.parameters}
    for key in sorted(_vehicle_keys() - own):
        if tab.has(key):
            tab.fail(
                f"not a key of the {name} model (its keys: {', '.join(p.key for p in model.parameters)})",
                key,
            )
    values: dict[str, Any] = {}
    for p in model.parameters:
        if not p.interval:
            values[p.key] = tab.number(p.key, p.unit, positive=True)
            continue
        low, high = tab.interval(p.key, p.unit)
        if not low <= 0 <= high or low == high:
            tab.fail(
                f"the range must contain 0 (the ego starts at rest) and be wide, got [{low:g}, {high:g}]",
                p.key,
            )
        if p.largest is not None and max(-low, high) > p.largest:
            tab.fail(f"must lie within +-{p.largest:g} {p.unit}, got [{low:g}, {high:g}]", p.key)
        values[p.key] = (low, high)
    limits = InputLimits(
        *(np.array([values[k][i] for k in model.input_keys]) for i in (0, 1)),
        *(np.array([values[k][i] for k in model.rate_keys]) for i in (0, 1)),
    )
    scalars = {p.key: values[p.key] for p in model.parameters if not p.interval}
    return model(dt, length, width, limits, discs, **scalars)


def _ego(tab: _Table, dt: float) -> Ego:
    length = tab.number("length", "m", positive=True)
    width = tab.number("width", "m", positive=True)
    start = tab.pose("start")
    goal = tab.pose("goal")
    goal_region = tab.identifier("goal_region")
    tolerance_deg = tab.number("heading_tolerance_deg", "deg", 15.0, positive=True)
    if tolerance_deg > 180:
        tab.fail(f"must be at most 180 deg, got {tolerance_deg:g}", "heading_tolerance_deg")
    tolerance = math.radians(tolerance_deg)
    discs = tab.integer("discs", 3, maximum=MAX_DISCS)
    vehicle = _vehicle(tab, dt, length, width, discs)
    tab.finish()
    return Ego(vehicle, start, goal, goal_region, tolerance)


def _motion(tab: _Table) -> mo.Motion:
    kind = tab.string("motion")
    if kind == "static":
        p = tab.pose("pose")
        return mo.Static(*p)
    if kind == "constant_velocity":
        p = tab.pose("pose")
        return mo.ConstantVelocity(*p, tab.number("speed", "m/s", nonnegative=True))
    if kind == "waypoints":
        points = tab.points("points", 2)
        if np.any(np.hypot(*np.diff(points, axis=0).T) <= 0):
            tab.fail("consecutive points must differ", "points")
        speeds = tab.numbers("speeds", "m/s")
        if speeds.size == 1:
            speeds = np.full(len(points) - 1, speeds[0])
        if speeds.size != len(points) - 1:
            tab.fail(
                f"expected 1 or {len(points) - 1} speeds (one per segment), got {speeds.size}",
                "speeds",
            )
        if np.any(speeds <= 0):
            tab.fail("segment speeds must be positive", "speeds")
        start_time = tab.number("start_time", "s", 0.0, nonnegative=True)
        pauses = np.zeros((0, 2))
        if tab.has("pauses"):
            raw = tab.raw("pauses")
            if not isinstance(raw, list) or not all(
                isinstance(p, list) and len(p) == 2 for p in raw
            ):
                tab.fail("expected an array of [start, end] intervals in s", "pauses")
            tab.count("pauses", raw)
            pauses = np.array(
                [[tab.check_number(v, "pauses", "s") for v in p] for p in raw]
            ).reshape(-1, 2)
            if np.any(pauses[:, 1] <= pauses[:, 0]) or np.any(pauses[1:, 0] < pauses[:-1, 1]):
                tab.fail(
                    "pause intervals must be sorted, non-overlapping, with start < end", "pauses"
                )
        return mo.Waypoints(points, speeds, start_time, pauses)
    tab.fail(f"unknown motion {kind!r}; known: static, constant_velocity, waypoints", "motion")
    raise AssertionError  # unreachable: fail raises


def _prediction(tab: _Table, default: str) -> Prediction:
    """An obstacle's ``prediction`` (default: the ``[prediction] model``) and its declared
    ``max_speed`` / ``max_accel`` (optional, required by the reachable model)."""
    model = tab.string("prediction", default)
    if model not in PREDICTIONS:
        tab.fail(
            f"unknown prediction {_show(model)}; known: {', '.join(PREDICTIONS)}", "prediction"
        )
    if model == "reachable":
        for key in ("max_speed", "max_accel"):
            if not tab.has(key):
                tab.fail(f"the reachable prediction needs the obstacle's declared {key}", key)
    limits = [
        tab.number(key, unit, None, positive=True) if tab.has(key) else None
        for key, unit in (("max_speed", "m/s"), ("max_accel", "m/s^2"))
    ]
    return Prediction(model, *limits)


def _obstacle(tab: _Table, prediction: str) -> Obstacle:
    oid = tab.identifier("id")
    length = tab.number("length", "m", positive=True)
    width = tab.number("width", "m", positive=True)
    motion = _motion(tab)
    known = tab.raw("known", motion.kind == "static")
    if not isinstance(known, bool):
        tab.fail(
            f"expected true or false (is the obstacle on the map?), got {type(known).__name__} "
            f"{known!r}",
            "known",
        )
    obstacle = Obstacle(oid, length, width, motion, known, _prediction(tab, prediction))
    tab.finish()
    return obstacle


def _light(tab: _Table, regions: dict[str, shapely.Polygon]) -> Light:
    lid = tab.identifier("id")
    region = tab.string("region")
    if region not in regions:
        tab.fail(f"unknown region {_show(region)}; known: {', '.join(regions)}", "region")
    raw = tab.raw("red")
    if not isinstance(raw, list) or not all(isinstance(p, list) and len(p) == 2 for p in raw):
        tab.fail("expected an array of [start, end] red intervals in s", "red")
    tab.count("red", raw)
    red = tuple((tab.check_number(a, "red", "s"), tab.check_number(b, "red", "s")) for a, b in raw)
    if any(b <= a for a, b in red):
        tab.fail("each red interval needs start < end", "red")
    tab.finish()
    return Light(lid, region, red)


def _demonstrator(tab: _Table) -> Demonstrator:
    raw = tab.raw("starts")
    if not isinstance(raw, list) or not raw:
        tab.fail("expected a non-empty array of start poses {x, y, heading_deg}", "starts")
    if len(raw) > MAX_DEMONSTRATIONS:
        tab.fail(f"{len(raw)} demonstrations; at most {MAX_DEMONSTRATIONS}", "starts")
    starts = []
    for i, item in enumerate(raw):
        sub = _Table({"pose": item}, f"{tab.where}.starts[{i}]", tab.file)
        starts.append(sub.pose("pose"))
    via = tab.points("via", 1) if tab.has("via") else np.zeros((0, 2))
    arrival = tab.number("arrival_time", "s", positive=True)
    lookahead = tab.number("lookahead", "m", 2.0, positive=True)
    seed = tab.integer("seed", 0, minimum=0, maximum=MAX_SEED)
    noise = tab.table("noise", {})
    demo = Demonstrator(
        starts=np.array(starts),
        via=via,
        arrival_time=arrival,
        lookahead=lookahead,
        seed=seed,
        start_position_noise=noise.number("start_position", "m", 0.0, nonnegative=True),
        start_heading_noise=math.radians(
            noise.number("start_heading_deg", "deg", 0.0, nonnegative=True)
        ),
        via_noise=noise.number("via", "m", 0.0, nonnegative=True),
        speed_noise=noise.number("speed", "1 (relative)", 0.0, nonnegative=True),
    )
    noise.finish()
    tab.finish()
    return demo


def _randomize(
    tab: _Table, obstacle_ids: list[str], bounds: shapely.Polygon, start: np.ndarray
) -> Randomize:
    """The ``[randomize]`` ranges: every drawn ego start stays on the map, headings turn by at
    most 180 deg, obstacle offsets by at most the map's size."""
    xmin, ymin, xmax, ymax = bounds.bounds
    extent = {"x": xmax - xmin, "y": ymax - ymin}
    table = tab.table("start", {})
    start_ranges = {
        k: table.interval(k, "m" if k != "heading_deg" else "deg")
        for k in ("x", "y", "heading_deg")
        if table.has(k)
    }
    table.finish()
    for key, (low, high), base, lo_map, hi_map in (
        (k, start_ranges[k], start[i], (xmin, ymin)[i], (xmax, ymax)[i])
        for i, k in enumerate(("x", "y"))
        if k in start_ranges
    ):
        if base + low < lo_map or base + high > hi_map:
            table.fail(
                f"[{low:g}, {high:g}] m moves the ego start ({base:g}) off the map "
                f"[{lo_map:g}, {hi_map:g}]",
                key,
            )
    if "heading_deg" in start_ranges and max(map(abs, start_ranges["heading_deg"])) > 180:
        table.fail("heading offsets must lie within [-180, 180] deg", "heading_deg")
    obstacles = tab.table("obstacles", {})
    obstacles.count("obstacles", obstacles.data)
    per_obstacle = {}
    for oid in list(obstacles.data):
        if oid not in obstacle_ids:
            obstacles.fail(
                f"unknown obstacle id {_show(oid)}; known: {', '.join(obstacle_ids)}", oid
            )
        sub = obstacles.table(oid)
        ranges = {k: sub.interval(k, "m") for k in ("x", "y") if sub.has(k)}
        for k, (low, high) in ranges.items():
            if max(abs(low), abs(high)) > extent[k]:
                sub.fail(
                    f"offsets [{low:g}, {high:g}] m exceed the map's size in {k} ({extent[k]:g} m)",
                    k,
                )
        if sub.has("speed_scale"):
            ranges["speed_scale"] = sub.interval("speed_scale", "1 (factor)")
            if ranges["speed_scale"][0] <= 0:
                sub.fail("speed factors must be positive", "speed_scale")
        sub.finish()
        per_obstacle[oid] = ranges
    tab.finish()
    return Randomize(start_ranges, per_obstacle)


def _check_ids(file: Path, groups: dict[str, list[str]]) -> None:
    seen: dict[str, str] = {}
    for group, ids in groups.items():
        for item in ids:
            if item in seen:
                raise ScenarioError(
                    f"{file}: {group}: id {item!r} is used twice (also in {seen[item]}); "
                    "obstacle, light and region ids share one namespace"
                )
            seen[item] = group


def _check_geometry(
    file: Path, ego: Ego, bounds: shapely.Polygon, obstacles, regions, demo
) -> None:
    if ego.goal_region not in regions:
        raise ScenarioError(
            f"{file}: ego.goal_region: unknown region {ego.goal_region!r}; known: {', '.join(regions)}"
        )
    goal_point = shapely.Point(ego.goal[:2])
    if not bounds.contains(goal_point):
        raise ScenarioError(
            f"{file}: ego.goal: ({ego.goal[0]:g}, {ego.goal[1]:g}) lies outside map.bounds"
        )
    if not regions[ego.goal_region].contains(goal_point):
        raise ScenarioError(
            f"{file}: ego.goal: the goal pose lies outside its goal_region {ego.goal_region!r}"
        )
    starts = {"ego.start": ego.start} | {
        f"demonstrator.starts[{i}]": s for i, s in enumerate(demo.starts)
    }
    for place, pose in starts.items():
        if not bounds.contains(shapely.Point(pose[:2])):
            raise ScenarioError(
                f"{file}: {place}: ({pose[0]:g}, {pose[1]:g}) lies outside map.bounds"
            )
        ego_box = rectangles(pose[None, :], ego.length, ego.width)[0]
        for obs in obstacles:
            box = rectangles(obs.poses(0.0), obs.length, obs.width)[0]
            if ego_box.intersects(box):
                raise ScenarioError(
                    f"{file}: {place}: the ego footprint at the start overlaps obstacle {obs.id!r} at t = 0"
                )


def _build(data: dict, file: Path) -> Scenario:
    top = _Table(data, "", file)
    if top.has("name"):
        name = check_name(top.string("name"), f"{file}: name")
    else:
        name = check_name(
            file.stem,
            f"{file}: the file name (there is no 'name' key)",
            '; add name = "..." to the file',
        )
    description = top.string("description", "")

    timing = top.table("timing")
    duration = timing.number("duration", "s", positive=True)
    dt = timing.number("dt", "s", positive=True)
    steps = duration / dt
    if steps > MAX_STEPS:
        timing.fail(
            f"duration / dt = {duration:g} s / {dt:g} s = {steps:.3g} steps; at most {MAX_STEPS}"
        )
    cycles = timing.integer("cycles", 1)
    timing.finish()
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        timing.fail(
            f"dt = {dt:g} s does not divide duration = {duration:g} s into whole steps", "dt"
        )
    if round(steps) % cycles:
        timing.fail(f"{cycles} cycles do not split {round(steps)} steps evenly", "cycles")

    sensor = top.table("sensor")
    sensor_range = sensor.number("range", "m", positive=True)
    position_noise = sensor.number("position_noise", "m", 0.0, nonnegative=True)
    speed_noise = sensor.number("speed_noise", "m/s", 0.0, nonnegative=True)
    occlusion = sensor.raw("occlusion", False)
    if not isinstance(occlusion, bool):
        sensor.fail(f"expected true or false, got {_show(occlusion)}", "occlusion")
    sensor.finish()

    prediction = top.table("prediction", {})
    default_prediction = prediction.string("model", "constant_velocity")
    if default_prediction not in PREDICTIONS:
        prediction.fail(
            f"unknown prediction {_show(default_prediction)}; known: {', '.join(PREDICTIONS)}",
            "model",
        )
    horizon = prediction.number("horizon", "s", 1.5, positive=True)
    prediction.finish()

    map_tab = top.table("map")
    bounds_tab = map_tab.table("bounds")
    xmin, xmax = bounds_tab.number("xmin", "m"), bounds_tab.number("xmax", "m")
    ymin, ymax = bounds_tab.number("ymin", "m"), bounds_tab.number("ymax", "m")
    bounds_tab.finish()
    if xmin >= xmax or ymin >= ymax:
        bounds_tab.fail("empty map: needs xmin < xmax and ymin < ymax")
    bounds = shapely.box(xmin, ymin, xmax, ymax)
    map_tab.finish()

    region_tab = top.table("regions")
    regions: dict[str, shapely.Polygon] = {}
    kinds: dict[str, str] = {}
    region_tab.count("regions", region_tab.data)
    for region_name in list(region_tab.data):
        if not _IDENT.match(region_name) or len(region_name) > 64:
            region_tab.fail("not a valid region name (letters, digits, '_')", region_name)
        regions[region_name], kinds[region_name] = _region(region_tab.table(region_name))
    region_tab.finish()

    ego = _ego(top.table("ego"), dt)
    obstacles = tuple(_obstacle(t, default_prediction) for t in top.tables("obstacles"))
    lights = tuple(_light(t, regions) for t in top.tables("lights"))
    demo = _demonstrator(top.table("demonstrator"))
    n_samples = round(steps) + 1
    n_ego = len(ego.vehicle.signal_names)
    n_signals = n_ego + 2 * ego.discs + 4 * len(obstacles) + len(lights)
    memory = 8 * n_samples * (n_signals + n_ego * len(demo.starts))
    if memory > MAX_SIGNAL_BYTES:
        raise ScenarioError(
            f"{file}: {n_samples} samples of {n_signals} signals and {len(demo.starts)} "
            f"demonstrations need {memory / 2**30:.3g} GiB; at most {MAX_SIGNAL_BYTES / 2**30:g}"
        )
    _check_ids(
        file,
        {
            "obstacles": [o.id for o in obstacles],
            "lights": [lt.id for lt in lights],
            "regions": list(regions),
        },
    )
    _check_geometry(file, ego, bounds, obstacles, regions, demo)
    randomize = _randomize(top.table("randomize", {}), [o.id for o in obstacles], bounds, ego.start)

    spec = top.table("spec")
    spec_text = spec.string("formula", longest=MAX_SPEC_CHARS)
    user_defs = spec.table("definitions", {})
    user_defs.count("definitions", user_defs.data)
    definitions = automatic_definitions(
        [o.id for o in obstacles], regions, ego.disc_names(), ego.disc_radius
    )
    for key in list(user_defs.data):
        if key in definitions:
            user_defs.fail("this name is defined automatically; pick another", key)
        if not _IDENT.match(key):
            user_defs.fail("not a valid formula name (letters, digits, '_')", key)
        definitions[key] = user_defs.string(key, longest=MAX_SPEC_CHARS)
    user_defs.finish()
    spec.finish()
    top.finish()

    scenario = Scenario(
        name=name,
        description=description,
        path=file,
        dt=dt,
        duration=duration,
        cycles=cycles,
        sensor_range=sensor_range,
        position_noise=position_noise,
        speed_noise=speed_noise,
        bounds=bounds,
        ego=ego,
        regions=regions,
        region_kinds=kinds,
        obstacles=obstacles,
        lights=lights,
        spec_text=spec_text,
        definitions=definitions,
        demonstrator=demo,
        randomize=randomize,
        prediction_horizon=horizon,
        occlusion=occlusion,
    )
    _check_spec(scenario, file, list(user_defs.data))
    return scenario


def _check_spec(scenario: Scenario, file: Path, user_names: list[str]) -> None:
    """Parse the spec and each of the file's definitions; every signal must be known."""
    from mpc_stl.stl.parser import parse_all

    known = scenario.signal_names()
    try:  # everything at once; on an error, each part alone to say which one is wrong
        root, resolved = parse_all(scenario.spec_text, scenario.definitions)
        formulas = {None: root} | {name: resolved[name] for name in user_names}
    except SpecError:
        formulas = None
    for where, name in [("spec.formula", None)] + [
        (f"spec.definitions.{n}", n) for n in user_names
    ]:
        try:
            formula = scenario.formula(name) if formulas is None else formulas[name]
        except SpecError as err:
            inner = re.match(r"definition '(\w+)': ", err.reason)
            if inner and inner.group(1) in user_names:  # the error is in that definition
                where = f"spec.definitions.{inner.group(1)}"
            raise ScenarioError(f"{file}: {where}: {err}") from None
        unknown = sorted(formula.signals - set(known))
        if unknown:
            raise ScenarioError(
                f"{file}: {where}: reads unknown signal(s) {', '.join(unknown)}; "
                f"known signals: {', '.join(known)}"
            )
