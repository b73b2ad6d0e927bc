"""Comparison studies: the grid, results.csv / report.md / figures, resuming, error cells,
CLI bad input, and the same results on a Dask cluster as with joblib.

The real runs are few (two ``nlp`` cells of valet-a with one planning cycle, shared by a
module fixture); the plumbing tests replace the pipeline by a function that raises.
"""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from mpc_stl import study
from mpc_stl.cli import main
from mpc_stl.receding import MODES
from mpc_stl.study import COLUMNS, NO_SOLVER, TIMING_COLUMNS, aggregate, make_grid, run_study
from scenarios.loader import builtin_dir

GRID_ARGS = ["--scenarios", "valet-a", "--planners", "nlp", "--solvers", "ipopt"]
GRID_ARGS += ["--seeds", "2", "--mode", "cycles", "--cycles", "1", "--untimed"]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _without_timing(rows):
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main(["compare", *GRID_ARGS, "--jobs", "2", "--out", str(out), "--quiet"]) == 0
    return out


def test_results_csv_has_one_row_per_cell_with_the_columns(study_dir):
    with open(study_dir / "results.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == COLUMNS
    rows = _rows(study_dir / "results.csv")
    assert [(r["scenario"], r["planner"], r["solver"], r["seed"]) for r in rows] == [
        ("valet-a", "nlp", "ipopt", "0"),
        ("valet-a", "nlp", "ipopt", "1"),
    ]
    for row in rows:
        assert row["status"] == "ok", row["error"]
        assert row["cycles"] == "1"
        assert float(row["planning_time_s"]) > 0 and float(row["wall_time_s"]) > 0
        assert float(row["median_cycle_time_s"]) <= float(row["p95_cycle_time_s"]) + 1e-12
        success = row["reached_goal"] == "True" and row["collision"] == "False"
        success = success and float(row["spec_robustness"]) > 0
        assert row["success"] == str(success)
    assert rows[0]["spec_robustness"] != rows[1]["spec_robustness"]  # seed 1 is a variant


def test_report_and_figures_are_written_and_linked(study_dir):
    report = (study_dir / "report.md").read_text()
    assert "--seeds 2 --seed-offset 0 --mode cycles --cycles 1 --untimed --jobs 2" in report
    assert "logical cores" in report
    assert "| nlp:ipopt | 2 | 0 |" in report
    for name in ("success_rate", "planning_time", "robustness"):
        figure = study_dir / "figures" / f"{name}.png"
        assert figure.stat().st_size > 1000
        assert f"](figures/{name}.png)" in report


def test_rerun_runs_no_cell_and_rebuilds_the_same_results(study_dir, monkeypatch):
    before = (study_dir / "results.csv").read_text()
    stamps = {p.name: p.stat().st_mtime_ns for p in (study_dir / "cells").glob("*.json")}
    assert len(stamps) == 2
    (study_dir / "results.csv").unlink()

    def not_called(*args, **kwargs):
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(study, "run_cell", not_called)
    grid = make_grid(["valet-a"], ["nlp"], ["ipopt"], 2, cycles=1, timed=False)
    outcome = run_study(grid, study_dir, jobs=1, progress=False)
    assert (outcome.ran, outcome.skipped) == (0, 2)
    assert (study_dir / "results.csv").read_text() == before
    assert stamps == {p.name: p.stat().st_mtime_ns for p in (study_dir / "cells").glob("*.json")}


def test_more_seeds_in_the_same_directory_run_only_the_new_cells(tmp_path, monkeypatch):
    calls = []

    def fails(scenario, **kwargs):
        calls.append(kwargs["settings"].seed)
        raise RuntimeError("solver exploded\nsecond line")

    monkeypatch.setattr(study, "run_scenario", fails)
    run_study(make_grid(["valet-a"], ["nlp"], ["ipopt"], 2), tmp_path, progress=False)
    outcome = run_study(make_grid(["valet-a"], ["nlp"], ["ipopt"], 3), tmp_path, progress=False)
    assert calls == [0, 1, 2] and (outcome.ran, outcome.skipped) == (1, 2)


def test_a_cell_that_raises_is_recorded_and_can_be_retried(tmp_path, monkeypatch):
    def fails(scenario, **kwargs):
        raise RuntimeError("solver exploded\nsecond line")

    monkeypatch.setattr(study, "run_scenario", fails)
    grid = make_grid(
        ["valet-a"], ["nlp", "paper"], ["ipopt", "sqpmethod"], 1, seed_offset=3, timed=False
    )
    labels = ["nlp:ipopt", "nlp:sqpmethod", f"paper:{NO_SOLVER}"]
    assert [c.label() for c in grid.cells] == labels
    outcome = run_study(grid, tmp_path, progress=False)
    rows = _rows(tmp_path / "results.csv")
    assert [r["status"] for r in rows] == ["error"] * 3
    assert {r["error"] for r in rows} == {"RuntimeError: solver exploded"}
    assert all(r["seed"] == "3" and r["success"] == "" for r in rows)
    record = json.loads(next((tmp_path / "cells").glob("*.json")).read_text())
    assert "Traceback" in record["traceback"]
    assert run_study(grid, tmp_path, progress=False).ran == 0
    assert run_study(grid, tmp_path, progress=False, retry_errors=True).ran == 3
    assert len(outcome.records) == 3


def test_a_changed_scenario_file_is_not_mixed_with_old_cells(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "run_scenario", lambda *a, **k: 1 / 0)
    source = builtin_dir() / "valet-a.toml"
    copy = tmp_path / "valet-a.toml"
    copy.write_text(source.read_text())
    run_study(make_grid([str(copy)], ["nlp"], ["ipopt"], 1), tmp_path / "out", progress=False)
    copy.write_text(source.read_text() + "\n# edited\n")
    with pytest.raises(study.DataError, match="new --out"):
        run_study(make_grid([str(copy)], ["nlp"], ["ipopt"], 1), tmp_path / "out")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (["--planners", "nlp,magic"], "unknown planner 'magic'"),
        (["--solvers", "knitro"], "unknown solver 'knitro'"),
        (["--scenarios", "no-such-place"], "no-such-place"),
        (["--seeds", "0"], "argument --seeds: must be >= 1"),
        (["--mode", "sometimes"], "argument --mode: invalid choice: 'sometimes'"),
        (["--jobs", "0"], "argument --jobs: must be >= 1"),
        (["--baseline", "nlp:fatrop"], "--baseline nlp:fatrop: not in the grid"),
        (["--solvers", "fatrop"], "solver 'fatrop' cannot be stopped at the planning budget"),
        (["--set", "nope=1"], "--set nope: not a setting of planner nlp; known: "),
        (["--set", "k=soft"], "--set k: expected a finite float, got 'soft'"),
        (["--budget", "paper", "--cycles", "2"], "use mode 'cycles' with 4 cycles"),
        (["--budget-scale", "-4"], "argument --budget-scale: must be positive"),
        (["--period", "0"], "argument --period: must be positive"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(change, message, tmp_path, capsys):
    pairs = [a for a in GRID_ARGS if a != "--untimed"]
    args = dict(zip(pairs[::2], pairs[1::2], strict=True))
    args |= dict(zip(change[::2], change[1::2], strict=True))
    argv = ["compare", *[x for kv in args.items() for x in kv], "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "results.csv").exists()


def test_set_goes_to_the_planners_that_have_the_setting(tmp_path, monkeypatch):
    """``k`` is an nlp setting, ``budget`` a paper one: each cell gets its planner's share, its
    record keeps it, and a cell with settings is a different cell (own record file)."""
    calls = []

    def record(scenario, **kwargs):
        calls.append((kwargs["planner"], kwargs["overrides"]))
        raise RuntimeError("stop here")

    monkeypatch.setattr(study, "run_scenario", record)
    overrides = {"k": "5", "budget": "3"}
    grid = make_grid(["valet-a"], ["nlp", "paper"], ["ipopt"], 1, overrides=overrides)
    assert [c.overrides for c in grid.cells] == [(("k", "5"),), (("budget", "3"),)]
    plain = make_grid(["valet-a"], ["nlp"], ["ipopt"], 1).cells[0]
    assert grid.cells[0].key != plain.key
    run_study(grid, tmp_path, progress=False)
    assert calls == [("nlp", {"k": "5"}), ("paper", {"budget": "3"})]
    stored = json.loads((tmp_path / "cells" / f"{grid.cells[0].key}.json").read_text())
    assert study.Cell(**stored["cell"]) == grid.cells[0]


def test_budget_reaches_the_runs_and_makes_its_own_cells(tmp_path, monkeypatch):
    calls = []

    def record(scenario, **kwargs):
        calls.append(kwargs["settings"])
        raise RuntimeError("stop here")

    monkeypatch.setattr(study, "run_scenario", record)
    args = (["valet-a"], ["paper"], ["ipopt"], 1)
    grid = make_grid(*args, mode="cycles", budget="paper", budget_scale=4)
    (cell,) = grid.cells
    assert (cell.budget, cell.budget_scale) == ("paper", 4.0)
    assert cell.key != make_grid(*args).cells[0].key
    assert cell.key != make_grid(*args, budget="paper").cells[0].key
    run_study(grid, tmp_path, progress=False)
    assert [(s.budget, s.budget_scale) for s in calls] == [("paper", 4.0)]
    stored = json.loads((tmp_path / "cells" / f"{cell.key}.json").read_text())
    assert study.Cell(**stored["cell"]) == cell


def test_period_reaches_the_runs_and_the_report_command(tmp_path, monkeypatch):
    """``compare --mode periodic --period 1`` runs its cells with that period (own cells: a
    resumed study never mixes periods) and report.md's command says it."""
    calls = []

    def record(scenario, **kwargs):
        calls.append(kwargs["settings"])
        raise RuntimeError("stop here")

    monkeypatch.setattr(study, "run_scenario", record)
    argv = ["compare", "--scenarios", "valet-a", "--seeds", "1", "--mode", "periodic"]
    argv += ["--period", "1", "--out", str(tmp_path), "--quiet"]
    assert main(argv) == 0
    assert [(s.mode, s.period) for s in calls] == [("periodic", 1.0)]
    args = (["valet-a"], ["nlp"], ["ipopt"], 1)
    assert make_grid(*args, mode="periodic", period=1.0).cells[0].key != (
        make_grid(*args, mode="periodic").cells[0].key
    )
    assert "--mode periodic --period 1 " in (tmp_path / "report.md").read_text()
    # other modes do not read the period: the same cells (a resumed study finds them)
    assert make_grid(*args, period=2.0).cells[0].key == make_grid(*args).cells[0].key


def test_no_monitor_reaches_the_runs_and_makes_its_own_cells(tmp_path, monkeypatch):
    """``compare --no-monitor`` (the paper's loop) runs its cells without the monitor, in
    their own records, and report.md's command says it; a study without it keeps its keys."""
    calls = []

    def record(scenario, **kwargs):
        calls.append(kwargs["settings"])
        raise RuntimeError("stop here")

    monkeypatch.setattr(study, "run_scenario", record)
    argv = ["compare", "--scenarios", "valet-a", "--seeds", "1", "--no-monitor"]
    assert main([*argv, "--out", str(tmp_path), "--quiet"]) == 0
    assert [s.monitor for s in calls] == [False]
    args = (["valet-a"], ["nlp"], ["ipopt"], 1)
    off, on = make_grid(*args, monitor=False).cells[0], make_grid(*args).cells[0]
    assert off.key.endswith("_nomonitor_s0") and "monitor" not in on.key
    assert " --no-monitor " in (tmp_path / "report.md").read_text()
    stored = json.loads((tmp_path / "cells" / f"{off.key}.json").read_text())
    assert study.Cell(**stored["cell"]) == off


def test_cli_unwritable_out_exits_2_with_one_line(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    assert main(["compare", *GRID_ARGS, "--out", str(blocker / "study")]) == 2
    err = capsys.readouterr().err
    assert "cannot write there" in err and str(blocker) in err and err.count("\n") == 1


def _local_cluster():
    distributed = pytest.importorskip("distributed")
    return distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )


def test_dask_runs_the_same_cells_as_joblib(tmp_path):
    """Fast version: cells that fail in ``RunSettings`` (a bad mode) go through the whole Dask
    path (scatter, submit, records, results.csv) and match the joblib processes' output."""
    grid = make_grid(["valet-a"], ["nlp", "paper"], ["ipopt"], 2)
    grid = study.Grid(tuple(replace(c, mode="sometimes") for c in grid.cells), grid.scenarios)
    run_study(grid, tmp_path / "joblib", jobs=2, progress=False)
    with _local_cluster() as cluster:
        outcome = run_study(grid, tmp_path / "dask", dask_address=cluster.scheduler_address)
    assert outcome.ran == 4
    local = _rows(tmp_path / "joblib" / "results.csv")
    assert {r["error"] for r in local} == {
        f"ProblemError: unknown mode 'sometimes'; choose one of {MODES}"
    }
    assert _without_timing(_rows(tmp_path / "dask" / "results.csv")) == _without_timing(local)


@pytest.mark.slow  # the fast version: test_dask_runs_the_same_cells_as_joblib
def test_dask_cluster_gives_the_same_results_as_joblib(study_dir, tmp_path):
    """Real runs on a 2-worker LocalCluster against the joblib study, same seeds. Untimed
    (``--untimed``): with a wall-clock budget the search would depend on machine load."""
    with _local_cluster() as cluster:
        argv = ["compare", *GRID_ARGS, "--dask", cluster.scheduler_address]
        assert main([*argv, "--out", str(tmp_path), "--quiet"]) == 0
        address = cluster.scheduler_address
    local = _rows(study_dir / "results.csv")
    remote = _rows(tmp_path / "results.csv")
    assert _without_timing(remote) == _without_timing(local)
    assert f"dask scheduler {address}" in (tmp_path / "report.md").read_text()


def _record_of(success: bool, excused: bool | None) -> dict:
    row = {"scenario": "s", "planner": "nlp", "solver": "ipopt", "status": "ok"}
    row |= {"success": success, "collision": False, "worst_cycle_share": 0.1}
    row |= {"spec_robustness": 0.1, "fallbacks": 0, "events": 0, "emergency_stops": 0}
    if excused is not None:
        row["success_excused"] = excused
    return {"row": row, "cycle_times_s": [0.1]}


def test_the_excused_success_rate_is_aggregated_next_to_the_strict_one():
    (summary,) = aggregate([_record_of(False, True), _record_of(True, True)], "nlp:ipopt")
    assert summary.success_rate == 0.5 and summary.success_rate_excused == 1.0
    # a cell recorded before the excused value was kept: n/a, not a guess
    (old,) = aggregate([_record_of(True, None), _record_of(True, True)], "nlp:ipopt")
    assert old.success_rate == 1.0 and np.isnan(old.success_rate_excused)


def _done_record(cell: study.Cell) -> dict:
    """A finished cell's record as a run writes it (made by hand: no run)."""
    row = dict.fromkeys(COLUMNS) | {
        "scenario": cell.scenario,
        "planner": cell.planner,
        "solver": cell.solver,
        "mode": cell.mode,
        "seed": cell.seed,
        "status": "ok",
        "success": True,
        "success_excused": True,
        "reached_goal": True,
        "collision": False,
        "spec_robustness": 0.1,
        "spec_robustness_excused": 0.1,
        "min_clearance_m": 1.0,
        "fallbacks": 0,
        "cycles": 1,
        "events": 0,
        "emergency_stops": 0,
        "error": "",
        "planning_time_s": 0.1,
        "median_cycle_time_s": 0.1,
        "p95_cycle_time_s": 0.1,
        "worst_cycle_share": 0.02,
        "evaluations": 1,
        "wall_time_s": 1.0,
    }
    cell_fields = {name: getattr(cell, name) for name in cell.__dataclass_fields__}
    return {
        "cell": cell_fields,
        "row": row,
        "cycle_times_s": [0.1],
        "cycle_budgets_s": [5.0],
        "traceback": None,
    }


_ONE_CELL = [
    "compare",
    "--scenarios",
    "valet-a",
    "--planners",
    "nlp",
    "--solvers",
    "ipopt",
    "--seeds",
    "1",
    "--mode",
    "cycles",
    "--cycles",
    "1",
    "--untimed",
    "--jobs",
    "1",
    "--quiet",
]


@pytest.mark.parametrize(
    "broken",
    [
        lambda r: r.pop("row"),
        lambda r: r["row"].pop("status"),
        lambda r: r["row"].update(fallbacks=None),
        lambda r: r["row"].update(success="yes"),
        lambda r: r["row"].update(spec_robustness=None),
        lambda r: r.update(cycle_times_s=None),
    ],
)
def test_a_broken_cell_record_is_one_error_at_the_cli(tmp_path, capsys, broken):
    (cell,) = make_grid(
        ["valet-a"], ["nlp"], ["ipopt"], 1, mode="cycles", cycles=1, timed=False
    ).cells
    (tmp_path / "cells").mkdir()
    record = _done_record(cell)
    path = tmp_path / "cells" / f"{cell.key}.json"
    path.write_text(json.dumps(record))
    assert main([*_ONE_CELL, "--out", str(tmp_path)]) == 0  # a whole record is read, not rerun
    broken(record)
    path.write_text(json.dumps(record))
    assert main([*_ONE_CELL, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not a cell record" in err and "Traceback" not in err


def test_budget_scales_that_print_alike_get_records_of_their_own():
    def key(scale: float) -> str:
        grid = make_grid(["valet-a"], ["nlp"], ["ipopt"], 1, budget_scale=scale)
        return grid.cells[0].key

    assert key(2.0000001) != key(2.0000004) != key(2.0)
    assert "_x2_" in key(2.0)  # as short as before where that is exact: old records resume
