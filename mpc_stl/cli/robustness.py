"""mpc-stl robustness: the robustness of an STL specification on signals from a CSV file.

The CSV has a header row of signal names and one row per sample. A 't' column, if present,
gives the sampling (uniform; it is not a signal) and the time axis of --at; otherwise --dt is
required and the first row is at time 0. Example: docs/examples/signals.csv.
"""

from __future__ import annotations

import argparse
import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpc_stl.cli import options
from mpc_stl.errors import DataError, SignalError
from mpc_stl.stl.parser import parse
from mpc_stl.stl.semantics import SEMANTICS, SMOOTH_MAX, robustness, trace
from mpc_stl.validate import MAX_FILE_BYTES, MAX_SAMPLES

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
    p.add_argument(
        "--dt",
        type=options.real(positive=True, unit="s"),
        help="sampling period in seconds (if no 't' column)",
    )
    p.add_argument("--semantics", choices=SEMANTICS, default="space", help="(default: %(default)s)")
    p.add_argument(
        "--at",
        type=options.real(unit="s"),
        metavar="T",
        help="evaluation time in seconds, on the 't' column's axis (default: first sample)",
    )
    p.add_argument(
        "-k", type=options.real(positive=True), help="temperature of the smooth semantics (10)"
    )
    p.add_argument("--smooth-max", choices=SMOOTH_MAX, help="soft-max of the smooth semantics")
    p.add_argument("--nu", type=options.real(positive=True), help="nu of the varnai semantics (5)")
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
    t = 0.0 if args.at is None else _relative_time(args.at, table, dt)
    try:
        value = robustness(formula, table.signals, dt, t, args.semantics, **params)
    except SignalError as err:
        if table.t0 == 0:
            raise
        raise SignalError(
            f"{err} (times counted from the first sample, t = {table.t0:g})"
        ) from None
    print(repr(value))
    return 0


def _relative_time(at: float, table: SignalTable, dt: float) -> float:
    """--at on the file's time axis, as seconds after the first sample (checked here, so the
    message speaks of the file's times, not of offsets)."""
    n = len(next(iter(table.signals.values())))
    last = table.t0 + (n - 1) * dt
    if not table.t0 - 1e-9 * max(1.0, abs(table.t0)) <= at <= last + 1e-9 * max(1.0, abs(last)):
        axis = "the 't' column" if table.dt is not None else "the samples (no 't' column)"
        raise DataError(f"--at {at:g} lies outside {axis}: t from {table.t0:g} to {last:g} s")
    return max(at - table.t0, 0.0)


def read_spec(spec: str) -> str:
    """The specification text: ``spec`` itself, or the contents of the file after ``@``."""
    if not spec.startswith("@"):
        return spec
    path = Path(spec[1:])
    try:
        _check_file(path, "specification")
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"cannot read the specification file {str(path)!r}: {err}") from None


def read_signals(path: Path) -> SignalTable:
    """Read a CSV of signals; :class:`DataError` names file, line and column of any problem."""
    try:
        _check_file(path, "signal")
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise DataError(f"cannot read the signal file {str(path)!r}: {err}") from None
    if len(rows) > MAX_SAMPLES + 1:
        raise DataError(f"{path}: {len(rows)} rows; at most {MAX_SAMPLES} samples")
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


def _check_file(path: Path, what: str) -> None:
    """A regular file of at most ``MAX_FILE_BYTES`` (a FIFO or a device would block or never
    end), else :class:`DataError`."""
    if "\x00" in str(path):
        raise DataError(f"the {what} file name contains a NUL character")
    try:
        info = path.stat()
    except OSError as err:
        raise DataError(
            f"cannot read the {what} file {str(path)!r}: {err.strerror or err}"
        ) from None
    if not path.is_file():
        raise DataError(f"the {what} file {str(path)!r} is not a regular file")
    if info.st_size > MAX_FILE_BYTES:
        raise DataError(
            f"the {what} file {str(path)!r} has {info.st_size} bytes; at most {MAX_FILE_BYTES}"
        )


def _number(cell: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise DataError(
            f"{path}, line {line}, column {column!r:.40}: {cell!r:.40} is not a number"
        ) from None
    if not math.isfinite(value):
        raise DataError(f"{path}, line {line}, column {column!r:.40}: {cell!r:.40} is not finite")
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
            f"{path}: the 't' column is not uniformly increasing: step {float(steps[i]):g} "
            f"between data rows {i + 1} and {i + 2}, mean step {float(dt):g}"
        )
    if dt < 1e-300:  # a denormal step: every time / dt would overflow
        raise DataError(f"{path}: the 't' column's step {float(dt):g} s is too small to use")
    return float(dt)


def _sampling(from_file: float | None, from_option: float | None) -> float:
    if from_file is None and from_option is None:
        raise DataError("the signal file has no 't' column: give the sampling period with --dt")
    both = from_file is not None and from_option is not None
    if both and abs(from_file - from_option) > _T_REL_TOL * from_option:
        raise DataError(f"--dt {from_option:g} disagrees with the 't' column's step {from_file:g}")
    return from_file if from_option is None else from_option
