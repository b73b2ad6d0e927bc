"""Write a ``RunResult`` to a folder: ``summary.json``, two CSV files and the PNG figures.

Files:

- ``summary.json``: ``scenario``, ``scenario_file``, ``planner``, ``solver`` (null for a planner
  that solves no NLP), ``config`` (``planner``, ``solver``, ``settings``: every knob of the
  planner's settings), ``seed``, ``mode``,
  ``period_s`` (periodic mode, else null), ``dt``, ``duration_s``, ``n_samples``, ``spec``,
  ``ego`` (``model``: the vehicle model's name; ``length``, ``width`` of the footprint in m; ``start``, ``goal`` poses x, y, theta
  [rad]; ``goal_region``), ``regions`` (WKT of every map region by name, plus ``goal`` = the
  target slot and ``junction`` = the junction-kind region when there is one), ``region_kinds``,
  ``lights`` (``id``, ``region``, ``red`` = [[start, end], ...] in s), ``obstacles`` (``id``,
  ``length``, ``width``, ``motion``), ``cycles`` (``CycleLog.row()`` per planning step:
  the executed plan's robustness, ``fallback`` = what ran instead of a rejected plan, the
  rejected plan's reason and verification under ``rejected``, ``trigger`` = the runtime
  monitor's cause or null for a scheduled step, ``stop_verified`` for a brake), ``events``
  (``CycleLog.event()`` per monitor-triggered row: ``t``, ``cause``, ``action`` = replanned /
  kept previous plan / emergency stop, ``planning_time_s``, ``time_left_s`` (the plan's budget),
  ``stop_verified``: the brake's rollout clears every predicted obstacle footprint),
  ``result`` (``reached_goal``, ``collision``, ``min_clearance_m``, ``spec_robustness``,
  ``spec_satisfied``, ``spec_robustness_excused`` (the spec with obstacle approaches to the
  standing ego excused, what the loop verified against; null when the rule is off),
  ``worst_cycle_share``), ``verification`` (``GeometryReport.to_dict()``:
  collision time / obstacle, clearance per obstacle, forbidden and red-light entries),
  ``world`` (the simulator that ran: ``name`` ``builtin`` or ``irsim``, and for IR-SIM its
  version, substeps, the measured obstacle gap and IR-SIM's own collision times) and
  ``files``. Non-finite numbers (a failed solve's -inf robustness, the clearance without
  obstacles) are written as ``null`` so that the file is strict JSON.
- ``trajectory.csv``: ``t,x,y,theta,v`` and the vehicle model's other inputs (``omega`` for the
  unicycle, ``steer`` for the bicycle), one row per sample (executed).
- ``obstacles.csv``: ``t,id,x,y,theta,length,width``, the true simulated poses, one row per
  sample and obstacle (sample-major, obstacles in scenario order).
- ``map.png``, ``distances.png``, ``robustness.png``, ``light.png`` (scenarios with lights) and,
  on request, ``run.gif``; with ``--world irsim --render``, IR-SIM's own view ``irsim.gif`` and
  ``irsim.png``.

Writing is atomic: everything goes into a hidden folder next to the target, which is renamed
into place at the end, so an interrupted or failed write leaves no partial folder behind and an
existing folder is replaced only once the new one is complete.
"""

from __future__ import annotations

import csv
import json
import math
import os
import secrets
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mpc_stl.atomic import new_sibling
from mpc_stl.errors import DataError
from mpc_stl.plots.run import (
    distances_figure,
    light_figure,
    map_figure,
    robustness_figure,
    write_animation,
)
from mpc_stl.receding import RunResult

OBSTACLE_COLUMNS = ("t", "id", "x", "y", "theta", "length", "width")
FIGURES: dict[str, Callable[[RunResult], Figure | None]] = {
    "map.png": map_figure,
    "distances.png": distances_figure,
    "light.png": light_figure,
    "robustness.png": robustness_figure,
}
_NUMBER = "%.12g"
_DPI = 110
MARKER = ".mpc-stl-run"
"""Written into every run folder: ``--overwrite`` replaces only folders that carry it."""


def _finite_or_none(value):
    """JSON-ready copy of ``value`` with non-finite floats replaced by ``None``."""
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(item) for item in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def summary(result: RunResult, *, files: list[str] | None = None) -> dict:
    """The content of ``summary.json`` (see the module docstring for the fields)."""
    scenario, settings, geometry = result.scenario, result.settings, result.geometry
    ego = scenario.ego
    regions = {name: polygon.wkt for name, polygon in scenario.regions.items()}
    junctions = [name for name, kind in scenario.region_kinds.items() if kind == "junction"]
    if junctions:
        regions["junction"] = scenario.regions[junctions[0]].wkt
    regions["goal"] = scenario.regions[ego.goal_region].wkt
    content = {
        "scenario": scenario.name,
        "scenario_file": None if scenario.path is None else str(scenario.path),
        "planner": result.planner,
        "solver": result.config.get("solver"),
        "config": result.config,
        "seed": settings.seed,
        "mode": settings.mode,
        "period_s": settings.period if settings.mode == "periodic" else None,
        "dt": scenario.dt,
        "duration_s": scenario.duration,
        "n_samples": int(result.times.size),
        "spec": scenario.spec_text,
        "ego": {
            "model": ego.vehicle.name,
            "length": ego.length,
            "width": ego.width,
            "start": np.asarray(ego.start, dtype=float).tolist(),
            "goal": np.asarray(ego.goal, dtype=float).tolist(),
            "goal_region": ego.goal_region,
        },
        "regions": regions,
        "region_kinds": dict(scenario.region_kinds),
        "lights": [
            {"id": light.id, "region": light.region, "red": [list(span) for span in light.red]}
            for light in scenario.lights
        ],
        "obstacles": [
            {"id": o.id, "length": o.length, "width": o.width, "motion": o.motion.kind}
            for o in scenario.obstacles
        ],
        "cycles": [cycle.row() for cycle in result.cycles],
        "events": [cycle.event() for cycle in result.events],
        "result": {
            "reached_goal": geometry.reached_goal,
            "collision": geometry.collision,
            "min_clearance_m": geometry.min_clearance_m,
            "spec_robustness": result.spec_robustness,
            "spec_satisfied": result.spec_satisfied,
            "spec_robustness_excused": result.spec_robustness_excused,
            "worst_cycle_share": result.worst_cycle_share,
        },
        "verification": geometry.to_dict(),
        "world": result.world,
        "files": files or [],
    }
    return _finite_or_none(content)


def _write_csv(path: Path, header: tuple[str, ...], columns: list[np.ndarray]) -> None:
    """Numbers as ``%.12g``; string columns as they are."""
    cells = np.column_stack(
        [c if c.dtype.kind == "U" else np.char.mod(_NUMBER, c) for c in columns]
    )
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(cells)


def write_trajectory(result: RunResult, path: Path) -> None:
    """``trajectory.csv``: the executed samples, ``t`` then the vehicle's states and inputs."""
    columns = ("t", *result.scenario.ego.vehicle.signal_names)
    _write_csv(path, columns, [result.times, *result.trajectory.T])


def write_obstacles(result: RunResult, path: Path) -> None:
    """``obstacles.csv``: true poses of every obstacle at every sample."""
    obstacles = result.scenario.obstacles
    n, m = result.times.size, len(obstacles)
    if m == 0:  # a scenario without obstacles: the header alone
        _write_csv(path, OBSTACLE_COLUMNS, [np.zeros(0)] * len(OBSTACLE_COLUMNS))
        return
    poses = np.stack([result.obstacles[o.id] for o in obstacles], axis=1).reshape(n * m, 3)
    sizes = np.tile([[o.length, o.width] for o in obstacles], (n, 1)).reshape(n * m, 2)
    ids = np.tile(np.array([o.id for o in obstacles], dtype=str), n)
    _write_csv(path, OBSTACLE_COLUMNS, [np.repeat(result.times, m), ids, *poses.T, *sizes.T])


def _write_files(result: RunResult, folder: Path, *, animate: bool) -> list[str]:
    """Everything into ``folder``; returns the file names, ``summary.json`` last."""
    (folder / MARKER).write_text(
        "written by mpc-stl run: 'mpc-stl run --overwrite' may replace this folder\n",
        encoding="utf-8",
    )
    write_trajectory(result, folder / "trajectory.csv")
    write_obstacles(result, folder / "obstacles.csv")
    files = ["trajectory.csv", "obstacles.csv"]
    for name, make in FIGURES.items():
        fig = make(result)
        if fig is not None:
            fig.savefig(folder / name, dpi=_DPI)
            files.append(name)
    if animate:
        write_animation(result, folder / "run.gif")
        files.append("run.gif")
    for name, content in result.world_files.items():
        (folder / name).write_bytes(content)
        files.append(name)
    files.append("summary.json")
    text = json.dumps(summary(result, files=files), indent=2, allow_nan=False)
    (folder / "summary.json").write_text(text + "\n", encoding="utf-8")
    return files


def check_output(directory: Path | str, *, overwrite: bool = False) -> Path:
    """Fail early (``DataError``) unless ``directory`` can receive a run: it must not exist, be
    an empty folder, or (with ``overwrite``) be a run folder this project wrote (it holds the
    ``MARKER`` file); its parent is created and must be writable. Returns the path."""
    target = Path(directory)
    if target.is_symlink():
        raise DataError(f"output folder {target}: is a symbolic link; give the folder itself")
    if target.exists() and not target.is_dir():
        raise DataError(f"output folder {target}: exists and is not a folder")
    if target.is_dir() and any(target.iterdir()):
        if not overwrite:
            raise DataError(
                f"output folder {target}: exists and is not empty (use --overwrite to replace it)"
            )
        if not (target / MARKER).is_file():
            if (target / "summary.json").is_file():
                raise DataError(
                    f"output folder {target}: has no {MARKER} marker, so --overwrite will not "
                    "replace it (run folders written before the marker existed have none): "
                    f"if it is such a run folder, delete it (rm -r {target}) or mark it "
                    f"(touch {target / MARKER}), or choose another --out"
                )
            raise DataError(
                f"output folder {target}: was not written by mpc-stl run (no {MARKER} marker), "
                "so --overwrite will not replace it; choose another --out"
            )
    os.rmdir(_staging(target))
    return target


def _staging(target: Path) -> Path:
    """A new hidden folder next to ``target`` (same file system, so renames are atomic)."""
    parent = target.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return new_sibling(target.absolute(), ".tmp", directory=True)
    except OSError as err:
        raise DataError(f"output folder {target}: cannot write in {parent}: {err}") from None


def _install(staging: Path, target: Path) -> None:
    """Rename ``staging`` to ``target``; an existing ``target`` is moved aside first and
    removed only after the rename succeeded."""
    if not target.exists():
        os.rename(staging, target)
        return
    aside = target.absolute().parent / f".{target.name}.old-{secrets.token_hex(4)}"
    os.rename(target, aside)
    try:
        os.rename(staging, target)
    except OSError:
        os.rename(aside, target)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def write_run(
    result: RunResult,
    directory: Path | str,
    *,
    overwrite: bool = False,
    animate: bool = False,
) -> list[Path]:
    """Write ``result`` to ``directory`` atomically; returns the paths.

    Raises ``DataError`` when the folder exists and is not empty (unless ``overwrite``), is a
    file, or cannot be written; nothing is left behind on any failure.
    """
    target = check_output(directory, overwrite=overwrite)
    staging = _staging(target)
    try:
        files = _write_files(result, staging, animate=animate)
        _install(staging, target)
    except OSError as err:
        shutil.rmtree(staging, ignore_errors=True)
        raise DataError(f"output folder {target}: writing failed: {err}") from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [target / name for name in files]
