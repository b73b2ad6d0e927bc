"""``mpc-stl robustness``: values, traces, options and one-line errors with exit status 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mpc_stl.cli import main
from mpc_stl.stl import robustness, trace

ROWS = [(0.0, 1.0, 2.0), (0.5, 2.0, 3.0), (1.0, -1.0, 0.5), (1.5, 3.0, 1.0), (2.0, 0.5, 0.0)]
SPEC = "always[0,1](x > 0 or y > 1)"


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def csv_t(tmp_path: Path) -> Path:
    return write(tmp_path / "s.csv", "t,x,y\n" + "".join(f"{t},{a},{b}\n" for t, a, b in ROWS))


SIGNALS = {"x": np.array([r[1] for r in ROWS]), "y": np.array([r[2] for r in ROWS])}


def run(capsys, *argv: str) -> tuple[int, str, str]:
    status = main(["robustness", *argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_value_with_t_column(capsys, csv_t: Path) -> None:
    status, out, err = run(capsys, SPEC, "--signal", str(csv_t))
    assert (status, err) == (0, "")
    assert float(out) == robustness(SPEC, SIGNALS, 0.5)


def test_semantics_options_and_at(capsys, csv_t: Path) -> None:
    _, out, _ = run(capsys, SPEC, "--signal", str(csv_t), "--semantics", "smooth", "-k", "3")
    assert float(out) == pytest.approx(robustness(SPEC, SIGNALS, 0.5, semantics="smooth", k=3))
    _, out, _ = run(capsys, SPEC, "--signal", str(csv_t), "--semantics", "varnai", "--nu", "2")
    assert float(out) == pytest.approx(robustness(SPEC, SIGNALS, 0.5, semantics="varnai", nu=2))
    _, out, _ = run(capsys, SPEC, "--signal", str(csv_t), "--at", "0.5")
    assert float(out) == robustness(SPEC, SIGNALS, 0.5, t=0.5)


def test_trace_and_dt_without_t_column(capsys, tmp_path: Path) -> None:
    path = write(tmp_path / "s.csv", "x, y\n" + "".join(f"{a}, {b}\n" for _, a, b in ROWS))
    status, out, _ = run(capsys, SPEC, "--signal", str(path), "--dt", "0.5", "--trace")
    lines = out.splitlines()
    assert status == 0 and lines[0] == "t,robustness"
    times, values = zip(*(map(float, line.split(",")) for line in lines[1:]), strict=True)
    assert list(times) == [0.0, 0.5, 1.0]
    assert list(values) == list(trace(SPEC, SIGNALS, 0.5))


def test_spec_from_file(capsys, csv_t: Path, tmp_path: Path) -> None:
    spec = write(tmp_path / "spec.stl", "pos := x > 0 or y > 1\nalways[0,1](pos)\n")
    _, out, _ = run(capsys, f"@{spec}", "--signal", str(csv_t))
    assert float(out) == robustness(SPEC, SIGNALS, 0.5)


@pytest.mark.parametrize(
    ("csv", "argv", "match"),
    [
        (None, [], "cannot read the signal file"),
        ("", [], "the file is empty"),
        ("t,x\n", [], "no data rows"),
        ("t,x\n0,1\n0.5,abc\n", [], "line 3, column 'x': 'abc' is not a number"),
        ("t,x\n0,1\n0.5\n", [], "line 3: expected 2 values, got 1"),
        ("t,x\n0,1\n0.5,2\n1.5,3\n", [], "not uniformly increasing"),
        ("t,x\n0,1\n0,2\n", [], "not uniformly increasing"),
        ("t,x,x\n0,1,1\n1,2,2\n", [], "duplicated column"),
        ("x,y\n1,2\n2,3\n", [], "give the sampling period with --dt"),
        ("t,x\n0,1\n0.5,2\n", ["--dt", "0.1"], "disagrees"),
        ("t,x\n0,1\n0.5,nan\n", [], "not finite"),
    ],
)
def test_bad_csv(capsys, tmp_path: Path, csv, argv, match) -> None:
    path = tmp_path / "s.csv"
    if csv is not None:
        write(path, csv)
    status, out, err = run(capsys, "x > 0", "--signal", str(path), *argv)
    assert (status, out) == (2, "")
    assert err.startswith("mpc-stl robustness: error: ") and match in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize(
    ("spec", "argv", "match"),
    [
        ("always[0,1](q > 0)", [], "unknown signal(s) q; known signals: x, y"),
        ("always[0,10](x > 0)", [], "signal too short"),
        ("always[0,0.7](x > 0)", [], "not a multiple of dt"),
        ("x > 0", ["--at", "0.25"], "not a multiple of dt"),
        ("x > 0", ["-k", "2"], "takes no parameter k"),
        ("@missing.stl", [], "cannot read the specification file"),
        ("always[0,1](x > ", [], "line 1, column 17: unexpected end of text"),
    ],
)
def test_bad_spec_or_options(capsys, csv_t: Path, spec, argv, match) -> None:
    status, out, err = run(capsys, spec, "--signal", str(csv_t), *argv)
    assert (status, out) == (2, "")
    assert match in err and "Traceback" not in err


def test_subprocess_exit_status_and_no_traceback(csv_t: Path) -> None:
    code = "import sys; from mpc_stl.cli import main; sys.exit(main(sys.argv[1:]))"
    bad = subprocess.run(
        [sys.executable, "-c", code, "robustness", "z > 0", "--signal", str(csv_t)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr == "mpc-stl robustness: error: unknown signal(s) z; known signals: x, y\n"


def test_spec_syntax_error_is_one_line_with_its_place(capsys, csv_t: Path) -> None:
    status, out, err = run(capsys, "always[0,1](x > 0))", "--signal", str(csv_t))
    assert (status, out) == (2, "")
    assert len(err.splitlines()) == 1
    assert "line 1, column 19" in err and "always[0,1](x > 0)>>>)" in err
