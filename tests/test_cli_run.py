"""``mpc-stl run``: one real valet-a run through the CLI (module fixture), then the printed
table and verdict, the output folder rules and bad input (exit 2, one line, no traceback).
Later cases reuse the recorded result through a stub ``run_scenario``, so they do not re-plan."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys

import pytest

from mpc_stl import results
from mpc_stl.cli import main
from mpc_stl.cli import run as run_command


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """Exit status, stdout, output folder and the RunResult of one real ``mpc-stl run``."""
    recorded = []

    def recording(*args, **kwargs):
        recorded.append(real(*args, **kwargs))
        return recorded[-1]

    real = run_command.run_scenario
    out = tmp_path_factory.mktemp("cli") / "valet"
    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_command, "run_scenario", recording)
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            status = main(["run", "valet-a", "--out", str(out), "--quiet"])
    return {
        "status": status,
        "stdout": stdout.getvalue(),
        "stderr": stderr.getvalue(),
        "out": out,
        "result": recorded[0],
    }


@pytest.fixture
def stub_run(cli_run, monkeypatch):
    """``run_scenario`` replaced by one that returns the recorded result (and calls
    ``progress`` like the real loop does)."""
    calls = []

    def stub(
        scenario,
        *,
        planner,
        solver,
        settings,
        progress=None,
        overrides=None,
        world="builtin",
        render=False,
    ):
        calls.append(
            {
                "scenario": scenario.name,
                "planner": planner,
                "solver": solver,
                "settings": settings,
                "overrides": overrides,
                "world": world,
            }
        )
        if progress is not None:
            list(progress([0, 1, 2, 3]))
        return cli_run["result"]

    monkeypatch.setattr(run_command, "run_scenario", stub)
    return calls


def table_rows(stdout: str) -> list[str]:
    lines = stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("-----")) + 1
    end = lines.index("", start)
    return lines[start:end]


def test_run_exits_0_and_prints_one_table_row_per_cycle(cli_run):
    assert cli_run["status"] == 0
    assert cli_run["stderr"] == ""  # --quiet: no progress
    result = cli_run["result"]
    rows = table_rows(cli_run["stdout"])
    assert len(rows) == len(result.cycles) == 4
    for row, cycle in zip(rows, result.cycles, strict=True):
        cells = row.split()
        assert cells[0] == str(cycle.cycle)
        assert cells[1] == f"{cycle.t_start:g}-{cycle.t_end:g}"
        assert float(cells[2]) == pytest.approx(cycle.initial_robustness, abs=1e-3)
        assert float(cells[3]) == pytest.approx(cycle.optimized_robustness, abs=1e-3)
        assert float(cells[4]) == pytest.approx(cycle.optimization_time_s, abs=1e-3)
        assert float(cells[5]) == pytest.approx(cycle.cycle_duration_s, abs=1e-3)
        assert cycle.solver_status in row


def test_result_block_and_files_match_the_summary(cli_run):
    summary = json.loads((cli_run["out"] / "summary.json").read_text())
    text = cli_run["stdout"]
    verdict = summary["result"]
    assert f"goal reached          {'yes' if verdict['reached_goal'] else 'no'}" in text
    assert f"spec robustness       {verdict['spec_robustness']:+.3f}" in text
    assert ("satisfied" if verdict["spec_satisfied"] else "VIOLATED") in text
    assert f"min clearance         {verdict['min_clearance_m']:.3f} m" in text
    assert f"{100 * verdict['worst_cycle_share']:.1f}% of the budget" in text
    assert f"files in {cli_run['out']}: " in text
    for name in summary["files"]:
        assert (cli_run["out"] / name).is_file()
        assert name in text.splitlines()[-1]


def test_a_solver_that_cannot_keep_the_budget_is_refused_up_front(
    stub_run, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "valet-a", "--solver", "fatrop"]) == 2
    err = capsys.readouterr().err
    assert "solver 'fatrop' cannot be stopped at the planning budget" in err
    assert "--untimed" in err and "Traceback" not in err and not stub_run
    assert main(["run", "valet-a", "--solver", "fatrop", "--untimed"]) == 0
    assert stub_run[0]["solver"] == "fatrop" and not stub_run[0]["settings"].timed
    # sqpmethod is stopped between iterations, but one iteration takes minutes
    assert main(["run", "valet-a", "--solver", "sqpmethod"]) == 2
    err = capsys.readouterr().err
    assert "solver 'sqpmethod' cannot be stopped at the planning budget" in err
    assert "use ipopt, or run --untimed" in err and len(stub_run) == 1


def test_default_folder_and_progress_on_stderr(stub_run, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "valet-a", "--seed", "3", "--solver", "sqpmethod", "--untimed"]) == 0
    folder = tmp_path / "runs" / "valet-a-nlp-seed3"
    assert (folder / "summary.json").is_file()
    assert stub_run[0]["solver"] == "sqpmethod" and stub_run[0]["settings"].seed == 3
    err = capsys.readouterr().err
    assert "simulating" in err and "4/4" in err  # tqdm over the simulation steps
    assert stub_run[0]["settings"].monitor is True


def test_no_monitor_turns_the_runtime_monitor_off(stub_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "valet-a", "--no-monitor", "--quiet"]) == 0
    assert stub_run[0]["settings"].monitor is False
    assert stub_run[0]["settings"].excuse_standing is True


def test_strict_history_turns_the_standing_excuse_off(stub_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "valet-a", "--strict-history", "--quiet"]) == 0
    assert stub_run[0]["settings"].excuse_standing is False


def test_existing_folder_needs_overwrite(stub_run, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["run", "valet-a", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not empty" in err and "--overwrite" in err
    assert (out / "keep.txt").read_text() == "mine"
    assert stub_run == []  # refused before planning
    assert main(["run", "valet-a", "--out", str(out), "--quiet", "--overwrite"]) == 2
    assert "not written by mpc-stl run" in capsys.readouterr().err  # no marker: not a run
    (out / results.MARKER).write_text("")
    assert main(["run", "valet-a", "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert not (out / "keep.txt").exists() and (out / "summary.json").exists()


def test_set_passes_planner_settings(stub_run, tmp_path):
    argv = ["run", "valet-a", "--out", str(tmp_path / "o"), "--quiet"]
    assert main([*argv, "--set", "k=5", "--set", "skips=yes"]) == 0
    assert stub_run[0]["overrides"] == {"k": "5", "skips": "yes"}


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--mode", "single"], {"mode": "single", "budget": "cycle", "budget_scale": 1.0}),
        (
            ["--budget", "paper", "--budget-scale", "4"],
            {"mode": "cycles", "budget": "paper", "budget_scale": 4.0},
        ),
    ],
)
def test_mode_and_budget_reach_the_run(stub_run, tmp_path, extra, expected):
    assert main(["run", "valet-a", "--out", str(tmp_path / "m"), "--quiet", *extra]) == 0
    settings = stub_run[0]["settings"]
    assert {key: getattr(settings, key) for key in expected} == expected


def test_animate_writes_a_gif(stub_run, tmp_path, monkeypatch):
    original = results.write_animation  # a few frames only, to keep the test fast
    monkeypatch.setattr(results, "write_animation", lambda r, p: original(r, p, every=50, dpi=30))
    assert main(["run", "valet-a", "--out", str(tmp_path / "a"), "--quiet", "--animate"]) == 0
    assert (tmp_path / "a" / "run.gif").read_bytes()[:6] == b"GIF89a"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--cycles", "0"], "argument --cycles: must be >= 1"),
        (["--mode", "periodic", "--period", "-1"], "argument --period: must be positive"),
        (["--mode", "periodic", "--period", "0"], "argument --period: must be positive"),
        (["--mode", "periodic", "--period", "nan"], "argument --period: must be a finite"),
        (["--seed", "-1"], "argument --seed: must be >= 0"),
        (["--seed", "99999999999"], "argument --seed: must be <= 4294967295"),
        (["--set", "k"], "argument --set: expected KEY=VALUE"),
        (["--set", "nope=1"], "--set nope: not a setting of planner nlp; known: encoding, k,"),
        (["--set", "k=abc"], "--set k: expected a finite float, got 'abc'"),
        (["--set", "skips=maybe"], "--set skips: expected true or false"),
        (["--set", "solver=fatrop"], "it has its own option --solver"),
        (["--set", "encoding=cubic"], "unknown encoding 'cubic'"),
        (["--planner", "paper", "--set", "target=x"], "expected a finite float or none"),
        (["--budget", "paper", "--mode", "single"], "use mode 'cycles' with 4 cycles"),
        (["--budget", "paper", "--cycles", "5"], "use mode 'cycles' with 4 cycles"),
        (["--budget-scale", "0"], "argument --budget-scale: must be positive"),
    ],
)
def test_bad_options_exit_2_with_one_line(stub_run, extra, message, tmp_path, capsys):
    assert main(["run", "valet-a", "--out", str(tmp_path / "o"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert stub_run == [] and not (tmp_path / "o").exists()


def test_unwritable_out_exits_2_before_planning(stub_run, tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["run", "valet-a", "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write" in err
    assert stub_run == []


@pytest.mark.parametrize("option", [["--solver", "cplex"], ["--planner", "magic"]])
def test_unknown_choices_are_rejected_by_argparse(option, capsys):
    assert main(["run", "valet-a", *option]) == 2
    err = capsys.readouterr().err
    assert "invalid choice" in err and err.count("\n") == 1


def test_unknown_scenario_in_a_subprocess_exits_2_with_one_line(tmp_path):
    code = "import sys; from mpc_stl.cli import main; sys.exit(main(sys.argv[1:]))"
    done = subprocess.run(
        [sys.executable, "-c", code, "run", "no-such-scenario", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "no-such-scenario" in done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""
    assert not (tmp_path / "o").exists()
