"""Run outputs: summary.json fields, CSVs, figures, independent geometric check, atomic writes.

One real ``valet-a`` run (module fixture, ~20-30 s) is shared; variants (a forced collision,
the traffic-light scenario, a failed solve) are derived from it without re-planning.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image

import scenarios
from mpc_stl import results
from mpc_stl.errors import DataError
from mpc_stl.pipeline import run_scenario
from mpc_stl.planners import PLANNERS, NLPSettings, configuration
from mpc_stl.plots.run import write_animation
from mpc_stl.receding import RunResult, RunSettings
from mpc_stl.verify import check_trajectory

SUMMARY_KEYS = {
    "events",
    "world",
    "scenario",
    "scenario_file",
    "planner",
    "solver",
    "config",
    "seed",
    "mode",
    "period_s",
    "dt",
    "duration_s",
    "n_samples",
    "spec",
    "ego",
    "regions",
    "region_kinds",
    "lights",
    "obstacles",
    "cycles",
    "result",
    "verification",
    "files",
}
RESULT_KEYS = {
    "reached_goal",
    "collision",
    "min_clearance_m",
    "spec_robustness",
    "spec_satisfied",
    "spec_robustness_excused",
    "worst_cycle_share",
}
CYCLE_KEYS = {
    "cycle",
    "t_start",
    "t_end",
    "initial_robustness",
    "optimized_robustness",
    "optimization_time_s",
    "cycle_duration_s",
    "budget_s",
    "solver_status",
    "solver_success",
    "fallback",
    "timed_out",
    "rejected",
    "trigger",
    "stop_verified",
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def result() -> RunResult:
    return run_scenario(scenarios.load("valet-a"), settings=RunSettings(seed=0))


def rehost(result: RunResult, scenario, trajectory: np.ndarray | None = None) -> RunResult:
    """The same run's ego motion (or ``trajectory``) in another scenario / with other poses,
    with obstacles and the geometric check recomputed."""
    traj = result.trajectory if trajectory is None else trajectory
    times = result.times
    return dataclasses.replace(
        result,
        scenario=scenario,
        trajectory=traj,
        obstacles={o.id: o.poses(times) for o in scenario.obstacles},
        geometry=check_trajectory(scenario, times, traj),
    )


def test_summary_records_the_configuration(result, tmp_path):
    """The run's planner configuration is in summary.json; a planner without NLP shows no
    solver."""
    config = results.summary(result)["config"]
    assert (config["planner"], config["solver"]) == ("nlp", "ipopt")
    assert config["settings"] == dataclasses.asdict(NLPSettings())
    entry = PLANNERS["paper"]
    paper = dataclasses.replace(
        result,
        config=configuration(entry, entry.make_settings({"budget": "7"}, solver="ipopt", seed=0)),
    )
    content = results.summary(paper)
    assert content["solver"] is None and content["config"]["solver"] is None
    assert content["config"]["settings"]["budget"] == 7


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def rectangle(x: float, y: float, theta: float, length: float, width: float) -> shapely.Polygon:
    """Built here from scratch (not scenarios.model.rectangles) for an independent check."""
    return shapely.affinity.rotate(
        shapely.box(x - length / 2, y - width / 2, x + length / 2, y + width / 2),
        theta,
        origin=(x, y),
        use_radians=True,
    )


def independent_check(folder: Path) -> tuple[bool, dict[str, float]]:
    """Collision flag and min distance per obstacle at the samples, from the written files."""
    summary = json.loads((folder / "summary.json").read_text())
    length, width = summary["ego"]["length"], summary["ego"]["width"]
    _, traj = read_csv(folder / "trajectory.csv")
    ego = {row[0]: rectangle(*map(float, row[1:4]), length, width) for row in traj}
    _, obstacles = read_csv(folder / "obstacles.csv")
    distance: dict[str, float] = {}
    hit = False
    for t, oid, x, y, theta, o_len, o_wid in obstacles:
        box = rectangle(float(x), float(y), float(theta), float(o_len), float(o_wid))
        hit |= ego[t].intersects(box)
        distance[oid] = min(distance.get(oid, np.inf), ego[t].distance(box))
    return hit, distance


@pytest.fixture(scope="module")
def written(result, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("out") / "run"
    results.write_run(result, folder)
    return folder


def test_summary_has_exactly_the_documented_fields(written, result):
    summary = json.loads((written / "summary.json").read_text())
    assert set(summary) == SUMMARY_KEYS
    assert set(summary["result"]) == RESULT_KEYS
    assert [set(row) for row in summary["cycles"]] == [CYCLE_KEYS] * len(result.cycles)
    assert (summary["scenario"], summary["planner"], summary["solver"]) == (
        "valet-a",
        "nlp",
        "ipopt",
    )
    assert (summary["seed"], summary["mode"], summary["dt"]) == (0, "cycles", 0.1)
    assert summary["ego"]["length"] == 4.2 and summary["ego"]["width"] == 1.8
    assert summary["ego"]["model"] == "unicycle"
    assert summary["lights"] == []
    assert summary["result"]["collision"] == result.geometry.collision
    assert summary["result"]["spec_robustness"] == pytest.approx(result.spec_robustness)
    assert summary["result"]["spec_satisfied"] == (result.spec_robustness > 0)
    assert summary["result"]["worst_cycle_share"] == pytest.approx(result.worst_cycle_share)
    assert [row["cycle"] for row in summary["cycles"]] == [1, 2, 3, 4]
    on_disk = sorted(p.name for p in written.iterdir() if p.name != results.MARKER)
    assert sorted(summary["files"]) == on_disk  # and the marker that allows --overwrite
    assert (written / results.MARKER).is_file()


def test_regions_are_wkt_and_goal_is_the_slot(written, result):
    regions = json.loads((written / "summary.json").read_text())["regions"]
    scenario = result.scenario
    assert set(regions) == {*scenario.regions, "goal"}
    for name, polygon in scenario.regions.items():
        assert shapely.from_wkt(regions[name]).equals(polygon)
    assert shapely.from_wkt(regions["goal"]).equals(scenario.regions["slot"])


def test_csvs_have_headers_and_one_row_per_sample(written, result):
    header, rows = read_csv(written / "trajectory.csv")
    assert header == ["t", "x", "y", "theta", "v", "omega"]
    assert len(rows) == result.scenario.n_samples
    np.testing.assert_allclose(np.array(rows, float)[:, 1:], result.trajectory, atol=1e-9)
    np.testing.assert_allclose(np.array(rows, float)[:, 0], result.times, atol=1e-12)
    header, rows = read_csv(written / "obstacles.csv")
    assert header == ["t", "id", "x", "y", "theta", "length", "width"]
    ids = [o.id for o in result.scenario.obstacles]
    assert len(rows) == result.scenario.n_samples * len(ids)
    assert [row[1] for row in rows[: len(ids)]] == ids
    crossing = np.array([row[2:5] for row in rows if row[1] == "crossing"], float)
    np.testing.assert_allclose(crossing, result.obstacles["crossing"], atol=1e-9)


def test_written_files_agree_with_an_independent_geometric_check(written):
    summary = json.loads((written / "summary.json").read_text())
    hit, distance = independent_check(written)
    assert hit == summary["result"]["collision"]
    per_obstacle = summary["verification"]["min_clearance_per_obstacle_m"]
    for oid, d in distance.items():  # the written check is sub-stepped, so never larger
        assert per_obstacle[oid] <= d + 1e-6
        assert d - per_obstacle[oid] < 0.35  # at most half a step of relative motion
    assert min(distance.values()) == pytest.approx(summary["result"]["min_clearance_m"], abs=0.35)


def test_a_collision_is_written_and_found_independently(result, tmp_path):
    van = result.scenario.obstacle("van")
    traj = result.trajectory.copy()
    traj[60:70, :3] = van.poses(0.0)[0]  # teleport onto the parked van
    crashed = rehost(result, result.scenario, traj)
    folder = tmp_path / "crash"
    results.write_run(crashed, folder)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["result"]["collision"] is True
    assert summary["verification"]["collision_obstacle"] == "van"
    assert summary["result"]["min_clearance_m"] == 0.0
    assert independent_check(folder)[0] is True


def test_figures_are_pngs_and_light_figure_only_with_lights(written, result, tmp_path):
    for name in ("map.png", "distances.png", "robustness.png"):
        data = (written / name).read_bytes()
        assert data.startswith(PNG_MAGIC)
        with Image.open(written / name) as image:
            assert min(image.size) > 200
    assert not (written / "light.png").exists()

    lit = rehost(result, scenarios.load("valet-b"))
    folder = tmp_path / "lit"
    results.write_run(lit, folder)
    assert (folder / "light.png").read_bytes().startswith(PNG_MAGIC)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["lights"] == [{"id": "light", "region": "junction", "red": [[0.0, 4.0]]}]
    assert shapely.from_wkt(summary["regions"]["junction"]).equals(lit.scenario.regions["junction"])


def test_non_finite_numbers_are_written_as_null(result, tmp_path):
    failed = dataclasses.replace(result.cycles[1], optimized_robustness=float("-inf"))
    broken = dataclasses.replace(result, cycles=[result.cycles[0], failed, *result.cycles[2:]])
    results.write_run(broken, tmp_path / "out")

    def reject(constant: str):
        raise AssertionError(f"non-strict JSON constant {constant}")

    text = (tmp_path / "out" / "summary.json").read_text()
    summary = json.loads(text, parse_constant=reject)
    assert summary["cycles"][1]["optimized_robustness"] is None


def test_existing_folder_needs_overwrite(result, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "stale.txt").write_text("old")
    with pytest.raises(DataError, match="not empty"):
        results.write_run(result, folder)
    assert (folder / "stale.txt").exists()
    with pytest.raises(DataError, match="not written by mpc-stl run"):  # no marker: not ours
        results.write_run(result, folder, overwrite=True)
    assert (folder / "stale.txt").exists()
    (folder / results.MARKER).write_text("")
    results.write_run(result, folder, overwrite=True)
    assert not (folder / "stale.txt").exists()
    assert (folder / "summary.json").exists() and (folder / results.MARKER).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # nothing left aside


def test_overwrite_refuses_an_old_run_folder_without_marker_and_says_how_to_proceed(
    result, tmp_path
):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "summary.json").write_text("{}")
    with pytest.raises(DataError, match=r"no \.mpc-stl-run marker.*rm -r.*touch"):
        results.write_run(result, folder, overwrite=True)
    assert (folder / "summary.json").read_text() == "{}"


def test_overwrite_refuses_a_symbolic_link(result, tmp_path):
    real = tmp_path / "elsewhere"
    real.mkdir()
    (real / "precious.txt").write_text("keep")
    (tmp_path / "run").symlink_to(real)
    with pytest.raises(DataError, match="symbolic link"):
        results.write_run(result, tmp_path / "run", overwrite=True)
    assert (real / "precious.txt").read_text() == "keep"


def test_empty_existing_folder_is_used(result, tmp_path):
    (tmp_path / "run").mkdir()
    results.write_run(result, tmp_path / "run")
    assert (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize("existing", [False, True])
def test_a_failure_while_writing_leaves_nothing_half_written(
    result, tmp_path, monkeypatch, existing
):
    folder = tmp_path / "run"
    if existing:
        folder.mkdir()
        (folder / "summary.json").write_text('{"old": true}')
        (folder / results.MARKER).write_text("")

    def crash(_result):
        raise RuntimeError("disk on fire")

    monkeypatch.setitem(results.FIGURES, "robustness.png", crash)
    with pytest.raises(RuntimeError, match="disk on fire"):
        results.write_run(result, folder, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run"] if existing else [])
    if existing:
        assert sorted(p.name for p in folder.iterdir()) == [results.MARKER, "summary.json"]
        assert json.loads((folder / "summary.json").read_text()) == {"old": True}


def test_os_errors_while_writing_become_data_errors(result, tmp_path, monkeypatch):
    def full(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(results, "write_obstacles", full)
    with pytest.raises(DataError, match="No space left"):
        results.write_run(result, tmp_path / "run")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_folder_is_a_data_error(result, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(DataError, match="cannot write"):
        results.write_run(result, blocker / "run")
    with pytest.raises(DataError, match="not a folder"):
        results.write_run(result, blocker, overwrite=True)


def test_animation_is_a_gif_with_one_frame_every_few_samples(result, tmp_path):
    path = tmp_path / "run.gif"
    write_animation(result, path, every=50, dpi=30)
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == 5  # samples 0, 50, 100, 150, 200
