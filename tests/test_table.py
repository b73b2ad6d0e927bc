"""The run's Table and verdict, and the study report's numbers, say what was measured: the
worst share names its own cycle, and no rounding turns a verdict (5.2 % is not "5%", one
collision in 300 runs is not "0 %", 1.04 of the budget is not "1")."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mpc_stl import report
from mpc_stl.receding import CycleLog, RunResult
from mpc_stl.results import OBSTACLE_COLUMNS, write_obstacles
from mpc_stl.table import cycle_table, result_block


def _cycle(i: int, t0: float, time_s: float, budget: float | None) -> CycleLog:
    return CycleLog(
        cycle=i,
        t_start=t0,
        t_end=t0 + 5.0,
        initial_robustness=0.1,
        optimized_robustness=0.2,
        optimization_time_s=time_s,
        cycle_duration_s=5.0,
        solver_status="ok",
        solver_success=True,
        fallback=None,
        evaluations=1,
        planned=np.zeros((1, 3)),
        budget_s=budget,
    )


def _result(cycles: list[CycleLog]) -> RunResult:
    geometry = SimpleNamespace(
        collision=False,
        min_clearance_m=1.0,
        forbidden_entries={},
        red_entries={},
        goal_verdict=lambda *_: "yes",
    )
    scenario = SimpleNamespace(ego=SimpleNamespace(heading_tolerance=0.1, goal_region="slot"))
    return RunResult(
        scenario=scenario,
        planner="paper",
        settings=None,
        cycles=cycles,
        times=np.zeros(1),
        trajectory=np.zeros((1, 5)),
        obstacles={},
        spec_robustness=0.1,
        geometry=geometry,
        reference_trajectory=None,
    )


def _verdict(result: RunResult) -> str:
    return next(line for line in result_block(result).splitlines() if "worst planning" in line)


def test_the_worst_share_names_the_cycle_it_was_measured_on():
    # --budget paper: the first plan has no budget (its share is of the cycle), the later
    # ones the paper's measured times; the worst is cycle 1's, not the longest plan's
    cycles = [
        _cycle(1, 0.0, 6.73, None),
        _cycle(2, 5.0, 7.0, 7.65),
        _cycle(3, 10.0, 8.0, 8.172),
        _cycle(4, 15.0, 9.4, 9.412),
    ]
    assert _verdict(_result(cycles)).endswith("134.6% of the budget (cycle 1)")


def test_shares_and_rates_are_not_rounded_into_another_verdict():
    result = _result([_cycle(1, 0.0, 0.26, 5.0), _cycle(2, 5.0, 0.02, 5.0)])
    assert "5.2% of the budget (cycle 1)" in _verdict(result)
    assert "5.2%" in cycle_table(result.cycles).splitlines()[2]
    assert report._pct(1 / 300) == "0.3 %" and report._pct(199 / 200) == "99.5 %"
    assert report._pct(0.0) == "0 %" and report._pct(1.0) == "100 %"
    assert report._pct(0.5) == "50 %" and report._pct(float("nan")) == "n/a"
    assert report._num(1.04) == "1.04" and report._num(0.996) == "0.996"


def test_a_run_without_obstacles_writes_the_obstacle_file_header(tmp_path):
    result = SimpleNamespace(
        scenario=SimpleNamespace(obstacles=[]), times=np.arange(3.0), obstacles={}
    )
    write_obstacles(result, tmp_path / "obstacles.csv")
    assert (tmp_path / "obstacles.csv").read_text() == ",".join(OBSTACLE_COLUMNS) + "\n"


def test_the_paper_study_table_counts_an_errored_cell_as_a_failure(tmp_path):
    from tests.scripts import load

    paper_study = load("benchmarks/paper_study.py")
    columns = "scenario,planner,mode,seed,status,success,collision,reached_goal"
    rows = [
        "valet-a,nlp,cycles,1,ok,True,False,True,0.1,2.0",
        "valet-a,nlp,cycles,2,ok,True,False,True,0.3,4.0",
        "valet-a,nlp,cycles,3,error,,,,,",
        "valet-a,nlp,cycles,4,error,,,,,",
    ]
    text = "\n".join([columns + ",spec_robustness,planning_time_s", *rows]) + "\n"
    (tmp_path / "results.csv").write_text(text)
    line = paper_study.table(paper_study.study_rows(tmp_path, "nlp")).splitlines()[-1]
    assert line.startswith("| valet-a | nlp | 4 (2) | 2 / 4 (50 %) | 0 | 2 | +0.200 [+0.10, +0.30]")
    assert line.endswith("| 3.0 s |")
