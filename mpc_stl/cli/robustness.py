"""``mpc-stl robustness``: the robustness of an STL specification on signals from a CSV file.

The CSV has a header row of signal names and one row per sample. A ``t`` column, if present,
gives the sampling (uniform; it is not a signal) and the time axis of ``--at``; otherwise
``--dt`` is required and the first row is at time 0.
"""

from __future__ import annotations

import argparse
import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpc_stl.errors import DataError
from mpc_stl.stl.parser import parse
from mpc_stl.stl.semantics import SEMANTICS, SMOOTH_MAX, robustness, trace

_T_REL_TOL = 1e-6
"""Relative tolerance on the spacing of the ``t`` column (CSV decimals are rounded)."""


@dataclass(frozen=True)
class SignalTable:
    """Signals read from a CSV file: ``name -> array``, the ``t`` column's spacing and start."""

    signals: dict[str, np.ndarray]
    dt: float | None
    t0: float


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "robustness",
        help="evaluate the robustness of an STL specification on signals from a CSV file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("spec", help="STL specification text, or @FILE to read it from a file")
    p.add_argument("--signal", required=True, metavar="FILE.csv", help="CSV file of signals")
    p.add_argument("--dt", type=float, help="sampling period in seconds (if no 't' column)")
    p.add_argument("--semantics", choices=SEMANTICS, default="space")
    p.add_argument("--at", type=float, metavar="T", help="evaluation time (default: first sample)")
    p.add_argument("-k", type=float, help="temperature of the smooth semantics (default 10)")
    p.add_argument("--smooth-max", choices=SMOOTH_MAX, help="soft-max of the smooth semantics")
    p.add_argument("--nu", type=float, help="nu of the varnai semantics (default 5)")
    p.add_argument("--trace", action="store_true", help="print 't,robustness' for every sample")
    p.set_defaults(func=execute)


def execute(args: argparse.Namespace) -> int:
    formula = parse(read_spec(args.spec))
    table = read_signals(Path(args.signal))
    dt = _sampling(table.dt, args.dt)
    params = {
        key: value
        for key, value in (("k", args.k), ("smooth_max", args.smooth_max), ("nu", args.nu))
        if value is not None
    }
    if args.trace:
        values = trace(formula, table.signals, dt, args.semantics, **params)
        print("t,robustness")
        for i, value in enumerate(values):
            print(f"{table.t0 + i * dt:.12g},{float(value)!r}")
        return 0
    t = 0.0 if args.at is None else args.at - table.t0
    print(repr(robustness(formula, table.signals, dt, t, args.semantics, **params)))
    return 0


def read_spec(spec: str) -> str:
    """The specification text: ``spec`` itself, or the contents of the file after ``@``."""
    if not spec.startswith("@"):
        return spec
    path = Path(spec[1:])
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"cannot read the specification file {str(path)!r}: {err}") from None


def read_signals(path: Path) -> SignalTable:
    """Read a CSV of signals; :class:`DataError` names file, line and column of any problem."""
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise DataError(f"cannot read the signal file {str(path)!r}: {err}") from None
    rows = [(line, row) for line, row in enumerate(rows, start=1) if any(c.strip() for c in row)]
    if not rows:
        raise DataError(f"{path}: the file is empty; expected a header row of signal names")
    header = [name.strip() for name in rows[0][1]]
    for column, name in enumerate(header, start=1):
        if not name:
            raise DataError(f"{path}, line {rows[0][0]}: column {column} has no name")
    duplicated = sorted({name for name in header if header.count(name) > 1})
    if duplicated:
        raise DataError(f"{path}, line {rows[0][0]}: duplicated column(s) {', '.join(duplicated)}")
    if len(rows) == 1:
        raise DataError(f"{path}: no data rows after the header")
    data = np.empty((len(rows) - 1, len(header)))
    for i, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise DataError(f"{path}, line {line}: expected {len(header)} values, got {len(row)}")
        for j, cell in enumerate(row):
            data[i, j] = _number(cell, path, line, header[j])
    columns = dict(zip(header, data.T, strict=True))
    t = columns.pop("t", None)
    if not columns:
        raise DataError(f"{path}: no signal columns (only 't')")
    if t is None:
        return SignalTable(columns, None, 0.0)
    return SignalTable(columns, _uniform_spacing(t, path), float(t[0]))


def _number(cell: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise DataError(
            f"{path}, line {line}, column {column!r}: {cell!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise DataError(f"{path}, line {line}, column {column!r}: {cell!r} is not finite")
    return value


def _uniform_spacing(t: np.ndarray, path: Path) -> float:
    """The sampling period of a ``t`` column; :class:`DataError` unless uniform and increasing."""
    if len(t) < 2:
        raise DataError(f"{path}: a 't' column needs at least two rows to give the sampling")
    steps = np.diff(t)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    bad = np.abs(steps - dt) > _T_REL_TOL * max(abs(dt), np.abs(t).max())
    if dt <= 0 or bad.any():
        i = int(np.argmax(bad)) if bad.any() else 0
        raise DataError(
            f"{path}: the 't' column is not uniformly increasing: step {steps[i]!r} between "
            f"data rows {i + 1} and {i + 2}, mean step {dt!r}"
        )
    return float(dt)


def _sampling(from_file: float | None, from_option: float | None) -> float:
    if from_file is None and from_option is None:
        raise DataError("the signal file has no 't' column: give the sampling period with --dt")
    both = from_file is not None and from_option is not None
    if both and abs(from_file - from_option) > _T_REL_TOL * from_option:
        raise DataError(f"--dt {from_option:g} disagrees with the 't' column's step {from_file:g}")
    return from_file if from_option is None else from_option
