"""Hostile and mistaken input: the inputs of the hardening probe (issue 15) each end with exit
status 2 and one line, write nothing outside the given folder, and every library parameter is
checked with a typed error that names it. Formulas within the depth limit never come near
Python's recursion limit, in any walk."""

from __future__ import annotations

import contextlib
import copy
import inspect
import io
import math
import pickle
import re
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import scenarios
from mpc_stl import DoubleIntegrator, MILPProblem, Problem, Unicycle
from mpc_stl.cli import main
from mpc_stl.cli import run as run_command
from mpc_stl.errors import MpcStlError, ProblemError, SignalError, SpecError
from mpc_stl.receding import CycleLog, RunSettings
from mpc_stl.stl import Not, Var, encode, parse
from mpc_stl.stl.rewrite import split_abs
from mpc_stl.stl.semantics import robustness, to_steps, trace, varnai_and
from mpc_stl.table import cycle_table
from mpc_stl.validate import MAX_FORMULA_DEPTH, MAX_FORMULA_NODES
from mpc_stl.verify import check_trajectory

BASE = scenarios.load("valet-a").path.read_text()
REPO = Path(__file__).resolve().parents[1]


class Planned(Exception):
    """The input got past every check (a stub stands in for planning)."""


@pytest.fixture
def no_planning(monkeypatch, tmp_path):
    """Runs from an empty current folder; planning raises :class:`Planned`."""

    def stub(*args, **kwargs):
        raise Planned

    monkeypatch.setattr(run_command, "run_scenario", stub)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(argv)
    return status, err.getvalue()


def scenario_file(folder: Path, old: str, new: str) -> str:
    assert old in BASE, old
    path = folder / "probe.toml"
    path.write_text(BASE.replace(old, new, 1))
    return str(path)


def assert_one_line(status: int, err: str, fragment: str) -> None:
    assert status == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert fragment in err, err


# --------------------------------------------------------------------------- the probe


NAME = 'name = "valet-a"'
PROBE_SCENARIOS = [
    ("escape-up", NAME, 'name = "../../ESCAPED_RUN"', "not a valid scenario name"),
    ("escape-absolute", NAME, 'name = "/tmp/x"', "not a valid scenario name"),
    ("nul", NAME, 'name = "a\\u0000b"', "control character"),
    ("empty", NAME, 'name = ""', "not a valid scenario name"),
    ("duration", "duration = 20.0", "duration = 1e9", "timing.duration: 1e+09 s is out of range"),
    ("dt", "dt = 0.1 ", "dt = 1e-12 ", "timing: duration / dt"),
    (
        "discs",
        "heading_tolerance_deg = 15.0",
        "heading_tolerance_deg = 15.0\ndiscs = 100000",
        "ego.discs: must be <= 32, got 100000",
    ),
    (
        "heading",
        "heading_deg = 0.0 }\ngoal_region",
        "heading_deg = 1e308 }\ngoal_region",
        "ego.goal.heading_deg: 1e+308 deg is out of range",
    ),
    ("randomize", "x = [-1.0, 1.0]", "x = [-1e6, 1e6]", "exceed the map's size"),
    (
        "deep-definition",
        'rules = "not in_opposite_lane"',
        'rules = "' + "always " * 3000 + 'not in_opposite_lane"',
        "spec.definitions.rules: line 1",
    ),
]


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [c[1:] for c in PROBE_SCENARIOS],
    ids=[c[0] for c in PROBE_SCENARIOS],
)
def test_probe_scenarios_exit_2_with_one_line_for_show_and_run(no_planning, old, new, fragment):
    path = scenario_file(no_planning, old, new)
    out = no_planning / "figures"
    assert_one_line(*cli(["scenarios", "show", path, "--out", str(out)]), fragment)
    assert_one_line(*cli(["run", path, "--quiet"]), fragment)
    assert sorted(p.name for p in no_planning.iterdir()) == ["probe.toml"]  # nothing written
    assert not (REPO.parent / "ESCAPED_RUN").exists()


DEEP_SPECS = [
    ("not x 5000", "not " * 5000 + "x > 0", "formula nested too deeply"),
    ("always x 3000", "always " * 3000 + "x > 0", "formula nested too deeply"),
    ("sum x 3000", "x" + " + x" * 3000 + " > 0", "formula nested too deeply"),
    (
        "doubling definitions",
        "d0 := x > 0 and x > 1\n"
        + "".join(f"d{i} := d{i - 1} and d{i - 1}\n" for i in range(1, 40))
        + "d39",
        "formula too large",
    ),
]


@pytest.mark.parametrize(
    ("text", "fragment"), [c[1:] for c in DEEP_SPECS], ids=[c[0] for c in DEEP_SPECS]
)
def test_deep_specs_exit_2_with_one_short_line(tmp_path, text, fragment):
    signal = tmp_path / "x.csv"
    signal.write_text("x\n1\n2\n3\n")
    status, err = cli(["robustness", text, "--signal", str(signal), "--dt", "1"])
    assert_one_line(status, err, fragment)
    assert len(err) < 400  # the excerpt of the text is cut, not the whole line


def test_1200_nested_parentheses_are_just_parentheses(tmp_path, capsys):
    signal = tmp_path / "x.csv"
    signal.write_text("x\n1\n2\n3\n")
    text = "(" * 1200 + "x > 0" + ")" * 1200
    assert main(["robustness", text, "--signal", str(signal), "--dt", "1"]) == 0
    assert float(capsys.readouterr().out) == 1.0


def test_a_spec_error_in_a_subprocess_is_one_line(tmp_path):
    signal = tmp_path / "x.csv"
    signal.write_text("x\n1\n")
    code = "import sys; from mpc_stl.cli import main; sys.exit(main(sys.argv[1:]))"
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "robustness",
            "not " * 5000 + "x > 0",
            "--signal",
            str(signal),
            "--dt",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "Traceback" not in done.stderr and "nested too deeply" in done.stderr


@pytest.mark.parametrize(
    ("rows", "extra", "fragment"),
    [
        ("t,x\n0,1\n1e-320,2\n2e-320,3\n", [], "too small to use"),
        ("t,x\n10,1\n11,2\n12,3\n", ["--at", "5"], "--at 5 lies outside the 't' column: t from 10"),
        ("t,x\n0,1\n1,2\n", ["--at", "1e308"], "--at 1e+308 lies outside"),
        ("x\n1\n2\n", ["--dt", "1e-320"], "samples of dt"),
        ("t,x\n0,1\n0.1,2\n0.3,3\n", [], "step 0.1 between data rows 1 and 2, mean step 0.15"),
    ],
)
def test_probe_csv_files_exit_2_with_plain_numbers(tmp_path, rows, extra, fragment):
    signal = tmp_path / "s.csv"
    signal.write_text(rows)
    status, err = cli(["robustness", "always[0,1](x > 0)", "--signal", str(signal), *extra])
    assert_one_line(status, err, fragment)
    assert "np.float64" not in err


def test_huge_bounds_give_no_300_digit_numbers(tmp_path):
    with pytest.raises(SignalError, match="the limit is") as info:
        robustness(parse("always[0,1e300](x > 0)"), {"x": [1.0, 2.0]}, dt=0.1)
    assert not any(len(word) > 30 for word in str(info.value).split())
    with pytest.raises(SignalError, match="samples of dt"):
        to_steps(1.0, 1e-320, "t")


def test_signal_files_that_are_not_regular_files_are_refused(tmp_path):
    assert_one_line(*cli(["robustness", "x > 0", "--signal", str(tmp_path)]), "not a regular")
    assert_one_line(*cli(["robustness", "@" + str(tmp_path), "--signal", "x"]), "not a regular")


def test_varnai_with_huge_ratios_warns_nothing():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = varnai_and(np.array([[1e-300, 1e300, 5.0]]), None, 5.0)
    assert np.all(np.isfinite(out))


# --------------------------------------------------------------------------- command line


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["run", "valet-a", "--period", "nan"], "argument --period: must be a finite"),
        (["run", "valet-a", "--period", "inf"], "argument --period: must be a finite"),
        (["run", "valet-a", "--cycles", "100000"], "argument --cycles: must be <= 20000"),
        (["run", "valet-a", "--seed", "4294967296"], "argument --seed: must be <="),
        (["run", "valet-a", "--nope"], "unrecognized arguments: --nope"),
        (["run", "valet-a\x00"], "NUL"),
        (["compare", "--scenarios", "valet-a", "--seeds", "0", "--out", "o"], "--seeds: must be"),
        (
            ["compare", "--scenarios", "valet-a", "--seeds", "1", "--jobs", "0", "--out", "o"],
            "--jobs: must be >= 1",
        ),
        (
            [
                "compare",
                "--scenarios",
                "valet-a",
                "--seeds",
                "100000",
                "--planners",
                "nlp,paper",
                "--out",
                "o",
            ],
            "at most 100000",
        ),
        (
            ["compare", "--scenarios", "valet-a", "--seeds", "1", "--mode", "x", "--out", "o"],
            "invalid choice",
        ),
        (["robustness", "x > 0", "--signal", "s.csv", "-k", "inf"], "argument -k"),
        (["scenarios", "show", "no-such"], "no such scenario file"),
    ],
)
def test_bad_command_lines_exit_2_with_one_line(no_planning, argv, fragment):
    assert_one_line(*cli(argv), fragment)
    assert list(no_planning.iterdir()) == []


def test_run_untimed_reaches_planning_with_no_budget(no_planning, monkeypatch):
    seen = []

    def stub(scenario, *, planner, solver, settings, progress=None, overrides=None, **world):
        seen.append(settings)
        raise Planned

    monkeypatch.setattr(run_command, "run_scenario", stub)
    with pytest.raises(Planned):
        main(["run", "valet-a", "--untimed", "--quiet"])
    assert seen[0].timed is False


def test_run_help_is_plain_text_with_defaults(capsys):
    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    assert "``" not in text and "--untimed" in text
    flat = " ".join(text.split())
    assert "(default: nlp)" in flat and "(default: cycles)" in flat


def test_default_run_folder_through_a_symbolic_link_is_refused(no_planning):
    (no_planning / "runs").mkdir()
    elsewhere = no_planning / "elsewhere"
    elsewhere.mkdir()
    (no_planning / "runs" / "valet-a-nlp-seed0").symlink_to(elsewhere)
    assert_one_line(*cli(["run", "valet-a", "--quiet"]), "outside")


def test_scenarios_show_writes_its_figure_under_runs_not_here(no_planning, capsys):
    assert main(["scenarios", "show", "crosswalk"]) == 0
    assert sorted(p.name for p in no_planning.iterdir()) == ["runs"]
    assert [p.name for p in (no_planning / "runs").iterdir()] == ["scenario_crosswalk.png"]


# --------------------------------------------------------------------------- library parameters


def reach_problem(**overrides) -> Problem:
    kwargs = {"u_bounds": ([-1, -1], [1, 1])} | overrides
    return Problem(DoubleIntegrator(2, dt=0.5), "eventually[0,2](x > 1)", np.zeros(4), 4, **kwargs)


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"horizon": True}, "horizon (steps) must be an integer, got the boolean True"),
        ({"horizon": 2.0}, "horizon (steps) must be an integer"),
        ({"horizon": 10**6}, "horizon (steps) must be <= 20000"),
        ({"x0": "abc"}, "x0 must be numbers, got the string 'abc'"),
        ({"x0": [True, False, True, False]}, "x0 must be numbers, got booleans"),
        ({"Q": -np.eye(4)}, "Q must be positive semi-definite"),
        ({"Q": np.full((4, 4), np.nan)}, "Q contains NaN or inf"),
        ({"R": [[0, 1], [1, 0]]}, "R must be positive semi-definite"),
        ({"S": "1"}, "S must be numbers"),
        ({"k": math.inf}, "k must be a finite number"),
        ({"k": True}, "k must be a number, got the boolean True"),
        ({"reference_weight": math.nan}, "reference_weight must be a finite number"),
        ({"reference_weight": -1}, "reference_weight must not be negative"),
        ({"robustness_weight": 0}, "robustness_weight must be positive"),
        ({"margin": math.nan}, "margin must be positive"),
        ({"u_bounds": ([1, 1], [0, 0])}, "entry 0 has lower 1 > upper 0"),
        ({"u_bounds": "ab"}, "u_bounds must be a (lower, upper) pair"),
        ({"signals": [1, 2]}, "signals must be a mapping"),
        ({"outputs": {"d": 3}}, "outputs['d'] must be a function"),
        ({"solver_options": 5}, "solver_options must be a mapping"),
        ({"warm_solver_options": [1]}, "warm_solver_options must be a mapping"),
        ({"dynamics": "unicycle"}, "dynamics must be a Dynamics"),
        (
            {"reference": (np.zeros((5, 4)), np.tile(-np.eye(4), (5, 1, 1)))},
            "reference precisions must be positive semi-definite (matrix 0)",
        ),
    ],
)
def test_problem_parameters_raise_typed_errors_that_name_them(overrides, fragment):
    args = {"dynamics": DoubleIntegrator(2, dt=0.5), "x0": np.zeros(4), "horizon": 4}
    positional = {k: overrides.pop(k) for k in list(overrides) if k in args}
    args |= positional
    with pytest.raises(ProblemError) as info:
        Problem(
            args["dynamics"], "eventually[0,2](x > 1)", args["x0"], args["horizon"], **overrides
        )
    assert fragment in str(info.value)


def test_a_valid_problem_still_builds():
    problem = reach_problem(Q=np.eye(4) * 0.1, margin=np.inf, reference_weight=0.0)
    assert problem.margin == math.inf and problem.Q.shape == (4, 4)


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda: Unicycle("abc"), "dt must be a number"),
        (lambda: Unicycle(math.inf), "dt must be a finite number"),
        (lambda: Unicycle(0.1, substeps=True), "substeps must be an integer"),
        (lambda: DoubleIntegrator(dim=True), "dim must be an integer"),
        (lambda: RunSettings(period=math.inf), "period must be a finite number"),
        (lambda: RunSettings(cycles=True), "cycles must be an integer"),
        (lambda: RunSettings(seed=-1), "seed must be >= 0"),
        (lambda: RunSettings(timed="no"), "timed must be True or False"),
        (
            lambda: MILPProblem(DoubleIntegrator(), "x > 0", np.zeros(4), True, u_bounds=(-1, 1)),
            "horizon (steps) must be an integer, got the boolean True",
        ),
    ],
)
def test_other_parameters_raise_typed_errors(make, fragment):
    with pytest.raises(MpcStlError, match=re.escape(fragment)):
        make()


def test_robustness_refuses_a_boolean_time():
    with pytest.raises(SignalError, match="got the boolean True"):
        robustness(parse("x > 0"), {"x": [1.0, 2.0]}, dt=1.0, t=True)


# --------------------------------------------------------------------------- formula limits

DEPTH = MAX_FORMULA_DEPTH
SHAPES = {
    "not": "not " * (DEPTH - 2) + "x > 0",
    "always": "always[0,0.5] " * 20 + "always " * (DEPTH - 22) + "x > 0",
    "eventually": "eventually " * (DEPTH - 2) + "x > 0",
    "sum": "x" + " + x" * (DEPTH - 3) + " > 0",
    "abs": "abs(" * (DEPTH - 3) + "x" + ")" * (DEPTH - 3) + " > 0",
    "implies": "x > 0 -> " * (DEPTH - 2) + "x > 0",
    "until": "(" * (DEPTH - 3) + "x > 0" + ") until x > 0" * (DEPTH - 3),
    "mixed": "not (always (x > 0 or " * ((DEPTH - 3) // 3) + "x > 0" + "))" * ((DEPTH - 3) // 3),
}
WALKS = {
    "str": lambda f, x: str(f),
    "parse(str)": lambda f, x: parse(str(f)),
    "repr": lambda f, x: repr(f),
    "==": lambda f, x: f == copy.copy(f),
    "hash": lambda f, x: hash(f),
    "nnf": lambda f, x: f.nnf(),
    "split_abs": lambda f, x: split_abs(f),
    "signals": lambda f, x: f.signals,
    "horizon": lambda f, x: f.horizon,
    "pickle": lambda f, x: pickle.loads(pickle.dumps(f)),
    "deepcopy": lambda f, x: copy.deepcopy(f),
    "space": lambda f, x: robustness(f, {"x": x}, dt=0.5),
    "smooth": lambda f, x: trace(f, {"x": x}, dt=0.5, semantics="smooth"),
    "varnai": lambda f, x: trace(f, {"x": x}, dt=0.5, semantics="varnai"),
    "encode": lambda f, x: encode(f, {"x": x}, dt=0.5),
    "encode bilinear": lambda f, x: encode(
        f, {"x": x}, dt=0.5, min_encoding="smooth", max_encoding="bilinear"
    ),
}
SAMPLES = {"always": 24, "until": 5}  # nested untils encode in O(depth x samples^2)
FRAMES = 600  # of Python's default 1000: the rest is for whoever calls (pytest, a notebook)


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_formulas_at_the_depth_limit_stay_far_from_the_recursion_limit(shape):
    formula = parse(SHAPES[shape])
    assert formula.depth >= DEPTH - 3
    x = np.linspace(-1, 1, SAMPLES.get(shape, 8))
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack()) + FRAMES)
    try:
        for name, walk in WALKS.items():
            try:
                walk(formula, x)
            except RecursionError:  # pragma: no cover - the failure this test exists for
                pytest.fail(f"{name} of a {shape} formula needs more than {FRAMES} frames")
    finally:
        sys.setrecursionlimit(limit)


def test_formulas_beyond_the_limits_cannot_be_built_even_in_python():
    node = Var("x") > 0
    for _ in range(DEPTH - 2):
        node = Not(node)
    with pytest.raises(SpecError, match=f"the limit is {DEPTH}"):
        Not(node)
    wide = Var("x") > 0
    with pytest.raises(SpecError, match=f"the limit is {MAX_FORMULA_NODES}"):
        for _ in range(40):
            wide = wide & wide


# --------------------------------------------------------------------------- newcomer friction


def test_goal_verdict_says_which_condition_failed():
    sc = scenarios.load("valet-a")
    sc = replace(sc, ego=replace(sc.ego, heading_tolerance=np.radians(5)))
    parked = np.tile(np.concatenate([sc.ego.goal, [0.0, 0.0]]), (sc.n_samples, 1))
    parked[-1, 2] += np.radians(8)  # still inside the slot, heading 8 deg off
    report = check_trajectory(sc, sc.times, parked)
    verdict = report.goal_verdict(sc.ego.heading_tolerance, sc.ego.goal_region)
    assert verdict == "no (heading off by 8.0 deg > 5.0 deg tolerance)"
    parked[-1, :3] = sc.ego.start
    report = check_trajectory(sc, sc.times, parked)
    assert "footprint not inside 'slot'" in report.goal_verdict(sc.ego.heading_tolerance, "slot")


def test_the_first_plan_is_pre_start_not_over():
    rows = [
        CycleLog(i + 1, t0, t0 + 0.5, 0.1, 0.2, 0.9, 0.5, "ok", True, None, 1, np.zeros((2, 3)))
        for i, t0 in enumerate([0.0, 0.5])
    ]
    lines = cycle_table(rows).splitlines()
    assert "180.0% pre-start" in lines[2] and "OVER" not in lines[2]
    assert "180.0% OVER" in lines[3]


def test_a_plan_stopped_by_its_budget_says_so_in_the_table():
    row = CycleLog(1, 0.0, 0.5, 0.1, 0.2, 0.5, 0.5, "ok", False, None, 1, np.zeros((2, 3)))
    stopped = replace(row, solver_status="time limit reached", timed_out=True)
    assert "budget hit: time limit reached" in cycle_table([stopped]).splitlines()[2]
    assert "budget hit" not in cycle_table([row]) and stopped.row()["timed_out"] is True


def test_readme_commands_point_to_files_that_exist():
    readme = (REPO / "README.md").read_text()
    assert "--signal docs/examples/signals.csv" in readme
    assert (REPO / "docs" / "examples" / "signals.csv").is_file()
    compare = next(line for line in readme.splitlines() if "mpc-stl compare" in line)
    assert "--out" in compare


def test_readme_robustness_example_runs(capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    argv = ["robustness", "always[0,1](x > 0)", "--signal", "docs/examples/signals.csv"]
    assert main([*argv, "--semantics", "varnai"]) == 0
    assert float(capsys.readouterr().out) > 0
