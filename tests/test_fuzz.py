"""Property-based fuzzing of every input a user hands the project: spec text, TOML scenario
documents, CSV signals and command lines. Every outcome must be a value or a typed project error
(the CLI: exit status 0 or 2, one line on stderr, no traceback).

Each target runs 500 derandomized examples (the same ones on every run); the expensive ends of
the CLI (planning, studies, figures) are replaced by a stub that only records that the input
got that far, and every output lands in a temporary folder that is the current directory.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import scenarios
from hsmm import HSMMError
from mpc_stl.cli import compare as compare_command
from mpc_stl.cli import main
from mpc_stl.cli import run as run_command
from mpc_stl.errors import MpcStlError, SpecError
from mpc_stl.stl import parse
from mpc_stl.stl.semantics import robustness

FUZZ = settings(
    max_examples=500,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


class Reached(Exception):
    """Raised by the stubs: the input passed validation and reached the expensive work."""


# --------------------------------------------------------------------------- spec text

TOKENS = [
    "x",
    "y",
    "z",
    "speed",
    "in_box",
    "always",
    "eventually",
    "until",
    "not",
    "and",
    "or",
    "implies",
    "G",
    "F",
    "U",
    "!",
    "&",
    "|",
    "->",
    "&&",
    "||",
    "abs",
    "(",
    ")",
    "[",
    "]",
    ",",
    ":",
    ":=",
    "<",
    "<=",
    ">",
    ">=",
    "+",
    "-",
    "*",
    "/",
    "0",
    "1",
    "0.5",
    "2.25",
    "1e3",
    "1e308",
    "1e309",
    "1e-320",
    "inf",
    "\n",
    "#c\n",
    "3",
    "10",
]
SIGNALS = {"x": np.linspace(-1.0, 2.0, 9), "y": np.cos(np.arange(9.0)), "z": np.zeros(9)}

atoms = st.builds(
    "{} {} {}".format,
    st.sampled_from(["x", "y", "z", "abs(x - y)", "-x", "2 * y + 1", "x / 2"]),
    st.sampled_from(["<", "<=", ">", ">="]),
    st.sampled_from(["0", "0.5", "-1", "y", "1e3"]),
)
bounds = st.sampled_from(["", "[0,1]", "[0.5,2]", "[0:1.5]", "[1,inf]", "[0,0.25]", "[2,1]"])
formulas = st.recursive(
    atoms,
    lambda inner: st.one_of(
        inner.map("not ({})".format),
        st.tuples(inner, st.sampled_from([" and ", " or ", " implies ", " -> "]), inner).map(
            lambda t: f"({t[0]}){t[1]}({t[2]})"
        ),
        st.tuples(st.sampled_from(["always", "eventually", "G", "F"]), bounds, inner).map(
            lambda t: f"{t[0]}{t[1]}({t[2]})"
        ),
        st.tuples(inner, bounds, inner).map(lambda t: f"({t[0]}) until{t[1]} ({t[2]})"),
    ),
    max_leaves=12,
)
with_definitions = st.tuples(formulas, formulas).map(lambda t: f"d := {t[0]}\nd and ({t[1]})")

spec_texts = st.one_of(
    formulas,
    with_definitions,
    st.lists(st.sampled_from(TOKENS), max_size=30).map(" ".join),
    st.lists(st.sampled_from(TOKENS), max_size=30).map("".join),
    st.text(max_size=40),
    st.integers(0, 400).map(lambda n: "not " * n + "x > 0"),
    st.integers(0, 400).map(lambda n: "(" * n + "x > 0" + ")" * n),
    st.integers(0, 400).map(lambda n: "always[0,0.5] " * n + "x > 0"),
)


@FUZZ
@given(text=spec_texts, semantics=st.sampled_from(["space", "smooth", "varnai"]))
def test_spec_text_parses_and_evaluates_or_raises_a_spec_error(text, semantics):
    try:
        formula = parse(text)
    except SpecError as err:
        assert "\n" not in err.reason
        event("spec error")
        return
    event("parsed")
    assert parse(str(formula)) == formula  # str() reads back, whatever was parsed
    try:
        value = robustness(formula, SIGNALS, dt=0.5, semantics=semantics)
    except MpcStlError:
        return
    assert isinstance(value, float) and not math.isnan(value)


# --------------------------------------------------------------------------- TOML documents

BASE = {
    "name": "fuzz",
    "description": "a small scenario for the fuzz tests",
    "timing": {"duration": 4.0, "dt": 0.5, "cycles": 2},
    "sensor": {"range": 20.0},
    "map": {"bounds": {"xmin": -5.0, "xmax": 30.0, "ymin": -5.0, "ymax": 10.0}},
    "regions": {
        "lane": {"kind": "lane", "box": {"xmin": -5.0, "xmax": 30.0, "ymin": 0.0, "ymax": 3.0}},
        "slot": {"kind": "slot", "box": {"xmin": 20.0, "xmax": 26.0, "ymin": 0.0, "ymax": 3.0}},
    },
    "ego": {
        "length": 4.0,
        "width": 1.8,
        "start": {"x": 0.0, "y": 1.5, "heading_deg": 0.0},
        "goal": {"x": 23.0, "y": 1.5, "heading_deg": 0.0},
        "goal_region": "slot",
        "v": [0.0, 4.0],
        "omega": [-1.0, 1.0],
        "accel": [-3.0, 2.0],
        "omega_rate": [-2.0, 2.0],
    },
    "obstacles": [
        {
            "id": "car",
            "length": 4.0,
            "width": 1.8,
            "motion": "waypoints",
            "points": [[10.0, -4.0], [10.0, 9.0]],
            "speeds": [2.0],
        }
    ],
    "lights": [{"id": "light", "region": "lane", "red": [[0.0, 1.0]]}],
    "spec": {
        "formula": "always(not in_car) and eventually[3,4](inside_slot)",
        "definitions": {"fast": "v > 1"},
    },
    "demonstrator": {
        "starts": [{"x": 0.0, "y": 1.5, "heading_deg": 0.0}],
        "arrival_time": 3.5,
        "noise": {"speed": 0.05},
    },
    "randomize": {"start": {"x": [-0.5, 0.5]}, "obstacles": {"car": {"speed_scale": [0.8, 1.2]}}},
}

values = st.one_of(
    st.integers(-(2**64), 2**64),
    st.sampled_from([0, 1, -1, 3, 100_000, 2**63 - 1]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-320, 1e308, 1e-12, 1e9, 360.0, -1e6]),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["", "../../x", "/tmp/x", "a\x00b", "valet-a", "not x", "always(", "car"]),
    st.lists(st.floats(-50, 50), max_size=4),
    st.lists(st.lists(st.floats(-50, 50), min_size=2, max_size=2), max_size=4),
    st.just({}),
    st.dictionaries(st.sampled_from(["x", "y", "heading_deg", "kind", "zz"]), st.floats(-9, 9)),
)


def _paths(node, prefix=()):
    """Every key path of a nested document (tables and arrays)."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        yield (*prefix, key)
        if isinstance(value, dict | list) and value:
            yield from _paths(value, (*prefix, key))


PATHS = list(_paths(BASE))


def _mutate(doc, path, action, value):
    *parents, last = path
    node = doc
    for key in parents:
        node = node[key]
    if action == "delete":
        if isinstance(node, dict):
            node.pop(last, None)
        else:
            node.pop(last)
    elif action == "add" and isinstance(node, dict):
        node[f"unknown_{last}"] = value
    elif action == "scale":  # a plausible edit: a number a bit (or a lot) off
        old = node[last]
        if isinstance(old, int | float) and not isinstance(old, bool):
            factor = value if isinstance(value, float) and not isinstance(value, bool) else 1.5
            node[last] = type(old)(old * factor) if math.isfinite(old * factor) else old
    else:
        node[last] = value


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string (lone surrogates: a TOML syntax error)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return (
        "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in value.items()) + "}"
    )


def to_toml(doc: dict) -> str:
    """One line per top-level key, everything else inline: enough for any mutated document."""
    return "".join(f"{json.dumps(str(k))} = {_toml_value(v)}\n" for k, v in doc.items())


def test_the_fuzz_base_document_is_a_valid_scenario(tmp_path):
    path = tmp_path / "base.toml"
    path.write_text(to_toml(BASE))
    assert scenarios.load(path).name == "fuzz"


@FUZZ
@given(
    edits=st.lists(
        st.tuples(
            st.sampled_from(PATHS),
            st.sampled_from(["set", "set", "delete", "add", "scale", "scale"]),
            st.one_of(values, st.sampled_from([0.5, 0.9, 1.1, 2.0, -1.0, 0.0, 1e3])),
        ),
        min_size=1,
        max_size=3,
    ),
    garble=st.one_of(st.none(), st.tuples(st.integers(0, 2000), st.text(max_size=3))),
)
def test_scenario_documents_load_or_raise_a_scenario_error(tmp_path_factory, edits, garble):
    doc = json.loads(json.dumps(BASE))
    for path, action, value in edits:
        with contextlib.suppress(KeyError, IndexError, TypeError):  # place gone: skip
            _mutate(doc, path, action, value)
    text = to_toml(doc)
    if garble is not None:  # raw damage to the text as well
        at, insert = garble
        text = text[:at] + insert + text[at:]
    file = tmp_path_factory.getbasetemp() / "fuzz-scenario.toml"
    file.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        scenario = scenarios.load(file)
    except MpcStlError as err:
        assert str(err).startswith(str(file))  # names the file (and the key)
        event("scenario error")
        return
    event("valid scenario")
    assert scenario.formula() is not None and scenario.n_samples >= 2


# --------------------------------------------------------------------------- CSV signals

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["", " ", "1e-320", "1e309", "nan", "abc", "0x10", "1,5", '"2"', "\x00"]),
    st.text(max_size=4),
)
headers = st.lists(st.sampled_from(["t", "x", "y", "z", "", " x", "t"]), min_size=1, max_size=4)


@st.composite
def csv_files(draw):
    regular = draw(st.sampled_from([True, True, False]))
    header = draw(st.sampled_from([["t", "x", "y", "z"], ["x", "y", "z"]]) if regular else headers)
    n_rows = draw(st.integers(0, 12))
    step = draw(st.sampled_from([0.5, 0.5, 0.5, 0.1, 1e-320, 1e300, -1.0]))
    start = draw(st.sampled_from([0.0, 0.0, 10.0, -3.0]))
    rows = []
    for i in range(n_rows):
        if regular:  # mostly well-formed: a uniform t column and numbers
            row = [repr(start + i * step) if name == "t" else repr(float(i)) for name in header]
        else:
            row = [draw(cells) for _ in range(draw(st.integers(0, len(header) + 1)))]
        rows.append(",".join(row))
    return "\n".join([",".join(header), *rows]) + "\n"


@FUZZ
@given(
    text=csv_files(),
    spec=st.sampled_from(
        ["x > 0", "always[0,1](x > 0)", "eventually(x > y)", "x > 0 until[0,2] z > 0"]
    ),
    extra=st.lists(
        st.sampled_from(
            [
                ["--dt", "0.5"],
                ["--dt", "1e-320"],
                ["--at", "1"],
                ["--at", "10.5"],
                ["--at", "-4"],
                ["--trace"],
                ["--semantics", "smooth"],
                ["--semantics", "varnai"],
                ["-k", "1e308"],
            ]
        ),
        max_size=2,
    ),
)
def test_csv_signals_give_a_value_or_exit_2_with_one_line(tmp_path_factory, text, spec, extra):
    file = tmp_path_factory.getbasetemp() / "fuzz-signals.csv"
    file.write_text(text, encoding="utf-8", errors="surrogatepass")
    argv = ["robustness", spec, "--signal", str(file), *[a for pair in extra for a in pair]]
    status, out, err = _cli(argv)
    event(f"exit {status}")
    assert status in (0, 2), (argv, err)
    if status == 2:
        assert err.count("\n") == 1 and "Traceback" not in err, (argv, err)
    else:
        assert out.strip() and err == ""


# --------------------------------------------------------------------------- command lines


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    """A current folder of its own, files to point options at, and stubs for the expensive
    ends of each command; yields the folder and a list of the commands that reached them."""
    root = tmp_path_factory.mktemp("cli-fuzz")
    (root / "signals.csv").write_text("t,x,y\n0,1,2\n0.5,2,1\n1,3,0\n")
    (root / "bad.csv").write_text("t,x\n0,1\n0,2\n")
    (root / "spec.stl").write_text("always[0,1](x > 0)\n")
    doc = json.loads(json.dumps(BASE))
    (root / "fuzz.toml").write_text(to_toml(doc))
    doc["name"] = "../../escape"
    (root / "escape.toml").write_text(to_toml(doc))
    (root / "taken").mkdir()
    (root / "taken" / "keep.txt").write_text("mine")
    reached = []

    def stub(*args, **kwargs):
        reached.append(args)
        raise Reached

    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        mp.setattr(run_command, "run_scenario", stub)
        mp.setattr(compare_command, "run_study", stub)
        mp.setattr(scenarios.Scenario, "demonstrations", stub)
        yield root, reached


WORDS = [
    "run",
    "robustness",
    "scenarios",
    "compare",
    "show",
    "valet-a",
    "valet-b",
    "crosswalk",
    "fuzz.toml",
    "escape.toml",
    "missing.toml",
    "signals.csv",
    "bad.csv",
    "@spec.stl",
    "@nope",
    "x > 0",
    "always[0,1](x > 0)",
    "not " * 200 + "x > 0",
    "--planner",
    "--solver",
    "--mode",
    "--cycles",
    "--period",
    "--seed",
    "--out",
    "--overwrite",
    "--untimed",
    "--quiet",
    "--animate",
    "--signal",
    "--dt",
    "--at",
    "--semantics",
    "-k",
    "--nu",
    "--smooth-max",
    "--trace",
    "--scenarios",
    "--planners",
    "--solvers",
    "--seeds",
    "--seed-offset",
    "--jobs",
    "--baseline",
    "--retry-errors",
    "--dask",
    "--help",
    "nlp",
    "paper",
    "ipopt",
    "fatrop",
    "cycles",
    "periodic",
    "space",
    "smooth",
    "varnai",
    "lse",
    "nlp:ipopt",
    "paper:-",
    "taken",
    "out/dir",
    "/dev/null",
    "0",
    "1",
    "-1",
    "2",
    "0.5",
    "1e-320",
    "1e309",
    "nan",
    "-inf",
    "99999999999999999999",
    "10" * 30,
    "",
    " ",
    "\x00",
    "\udcff",
    "é",
]


OPTION_VALUES = {
    "run": {
        "--planner": ["nlp", "paper", "magic"],
        "--solver": ["ipopt", "fatrop", "cplex"],
        "--mode": ["cycles", "periodic", "single"],
        "--cycles": ["1", "4", "0", "20001", "x"],
        "--period": ["0.5", "0", "-1", "nan", "1e309", "1e-300", "0.3"],
        "--seed": ["0", "3", "-1", "4294967296", "1.5"],
        "--out": ["out/run", "taken", "/dev/null"],
        "--overwrite": None,
        "--untimed": None,
        "--quiet": None,
        "--animate": None,
    },
    "robustness": {
        "--signal": ["signals.csv", "bad.csv", "missing.csv", "/dev/null", "."],
        "--dt": ["0.5", "0", "1e-320", "inf", "abc"],
        "--at": ["0", "0.5", "1", "-1", "7", "nan"],
        "--semantics": ["space", "smooth", "varnai", "other"],
        "-k": ["10", "0", "1e308", "-2"],
        "--nu": ["5", "0", "nan"],
        "--smooth-max": ["lse", "boltzmann"],
        "--trace": None,
    },
    "compare": {
        "--scenarios": ["valet-a", "fuzz.toml", "escape.toml", "valet-a,valet-a", ",", "nope"],
        "--planners": ["nlp", "nlp,paper", "x"],
        "--solvers": ["ipopt", "ipopt,fatrop", ""],
        "--seeds": ["1", "2", "0", "100001", "-3"],
        "--seed-offset": ["0", "1", "4294967295"],
        "--mode": ["cycles", "periodic", "bad"],
        "--cycles": ["2", "0"],
        "--jobs": ["1", "2", "0", "5000"],
        "--baseline": ["nlp:ipopt", "paper:-", "zz:yy"],
        "--out": ["out/study", "taken"],
        "--untimed": None,
        "--quiet": None,
        "--retry-errors": None,
    },
}
POSITIONAL = {
    "run": ["valet-a", "fuzz.toml", "escape.toml", "missing.toml", "crosswalk"],
    "robustness": ["x > 0", "always[0,1](x > 0)", "@spec.stl", "@nope", "x >", "q > 0"],
}


@st.composite
def command_lines(draw):
    """A command and options of that command, with good and bad values."""
    command = draw(st.sampled_from(["run", "robustness", "compare", "scenarios"]))
    if command == "scenarios":
        rest = draw(st.sampled_from([[], ["show"], ["list"], ["show", "valet-b"], ["valet-a"]]))
        tail = draw(st.sampled_from([[], ["show", "fuzz.toml"], ["show", "escape.toml"]]))
        out = draw(st.sampled_from([[], ["--out", "figs"], ["--out", "taken/keep.txt"]]))
        return [command, *rest, *tail, *out]
    argv = [command]
    if command in POSITIONAL and draw(st.integers(0, 9)):
        argv.append(draw(st.sampled_from(POSITIONAL[command])))
    table = OPTION_VALUES[command]
    for flag in draw(st.lists(st.sampled_from(sorted(table)), max_size=5)):
        argv.append(flag)
        if table[flag] is not None:
            argv.append(draw(st.sampled_from(table[flag])))
    return argv


@FUZZ
@given(
    argv=st.one_of(
        command_lines(),
        st.lists(st.one_of(st.sampled_from(WORDS), st.text(max_size=8)), max_size=8),
    )
)
def test_command_lines_exit_0_or_2_with_one_line_and_no_traceback(sandbox, argv):
    root, reached = sandbox
    before = len(reached)
    status, _out, err = _cli(argv)
    event(f"exit {status}")
    if status == "reached":
        assert len(reached) == before + 1
        return
    assert status in (0, 2), (argv, err)
    if status == 2:
        assert err.count("\n") == 1 and "Traceback" not in err, (argv, err)
    assert (root / "taken" / "keep.txt").read_text() == "mine"
    assert not (root.parent / "escape").exists()


def test_the_command_line_fuzz_wrote_nothing_outside_its_folder(sandbox):
    root, _ = sandbox
    outside = [p for p in root.parent.iterdir() if p.name.startswith(("escape", "runs"))]
    assert outside == []


def _cli(argv: list[str]):
    """``main(argv)`` in-process: (status, stdout, stderr); status "reached" for a stub."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except Reached:
            status = "reached"
        except (MpcStlError, HSMMError) as exc:  # pragma: no cover - main must catch these
            pytest.fail(f"main({argv!r}) raised {exc!r}")
    return status, out.getvalue(), err.getvalue()
