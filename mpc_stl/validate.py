"""Shared input checks and the project's limits: every bad value becomes a typed error that names
the parameter and the problem, before any work is done.

The limits keep hostile or mistaken input from exhausting the machine or Python's stack. They
are generous for real use (the built-in scenarios use a small fraction of each) and are checked
*before* the work they bound: a formula's depth and size when it is built, sample counts and
memory before arrays are allocated, counts of scenario items while a file is read.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np

from mpc_stl.errors import MpcStlError, ProblemError

# --------------------------------------------------------------------------- limits

MAX_SPEC_CHARS = 100_000
"""Longest STL specification text (characters), definitions included."""

MAX_FORMULA_DEPTH = 100
"""Deepest nesting of a formula: operators, arithmetic and parentheses, definitions expanded.
Every tree walk (parser, NNF, text, numpy semantics, CasADi and MILP encodings) recurses at most
a few Python frames per level, so formulas within this limit stay far from Python's recursion
limit (1000 frames by default)."""

MAX_FORMULA_NODES = 100_000
"""Largest formula tree (nodes, every use of a definition counted): bounds the time of every
walk over it (definitions that use each other twice per level would otherwise double the tree
at each level)."""

MAX_SAMPLES = 10_000_000
"""Most samples a signal, an interval bound or an evaluation time may span (in units of dt)."""

MAX_TRACE_VALUES = 200_000_000
"""Most values (8 bytes each) the numpy semantics may hold at once: sub-formulas x samples."""

MAX_WINDOW_WORK = 2_000_000_000
"""Most window elements the smooth / varnai semantics may reduce (samples x window length, and
for until samples x window^2 / 2): keeps one evaluation within tens of seconds."""

MAX_ENCODING_TERMS = 20_000_000
"""Largest CasADi encoding (formula nodes x samples) that ``encode`` builds."""

MAX_STEPS = 20_000
"""Most time steps of an optimisation horizon or a scenario (duration / dt)."""

MAX_SEED = 2**32 - 1
"""Largest random seed (what numpy and scikit-learn accept everywhere)."""

MAX_CELLS = 100_000
"""Most runs in one comparison study."""

MAX_JOBS = 1024
"""Most worker processes of a study."""

MAX_FILE_BYTES = 100 * 2**20
"""Largest signal CSV or specification file read (100 MiB)."""

MAX_SCENARIO_BYTES = 2**20
"""Largest scenario TOML file (1 MiB)."""


# --------------------------------------------------------------------------- checks


def is_real(value: Any) -> bool:
    """A real number that is not a ``bool`` (numpy scalars included)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def is_integer(value: Any) -> bool:
    """An integer that is not a ``bool`` (numpy integers included)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def describe(value: Any) -> str:
    """A short, plain description of a value for messages (no numpy reprs, no 300 digits)."""
    if isinstance(value, bool | np.bool_):
        return f"the boolean {bool(value)}"
    if is_integer(value):
        text = str(int(value))
        return text if len(text) <= 20 else f"{float(value):.3g}"
    if is_real(value):
        return f"{float(value):g}"
    if isinstance(value, str):
        return repr(value if len(value) <= 40 else value[:37] + "...")
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    return f"a {type(value).__name__}"


def number(
    value: Any,
    name: str,
    *,
    error: type[MpcStlError] = ProblemError,
    positive: bool = False,
    nonnegative: bool = False,
    finite: bool = True,
    maximum: float | None = None,
    unit: str = "",
) -> float:
    """``value`` as a float; ``error`` naming ``name`` unless it is a real number (not a bool, not
    a string) that is finite (unless ``finite=False``; NaN never passes) and in range."""
    suffix = f" {unit}" if unit else ""
    if not is_real(value):
        raise error(f"{name} must be a number{suffix}, got {describe(value)}")
    out = float(value)
    if math.isnan(out) or (finite and math.isinf(out)):
        raise error(f"{name} must be a finite number{suffix}, got {describe(value)}")
    if positive and not out > 0:
        raise error(f"{name} must be positive, got {describe(value)}")
    if nonnegative and not out >= 0:
        raise error(f"{name} must not be negative, got {describe(value)}")
    if maximum is not None and out > maximum:
        raise error(f"{name} must be at most {maximum:g}{suffix}, got {describe(value)}")
    return out


def integer(
    value: Any,
    name: str,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    error: type[MpcStlError] = ProblemError,
) -> int:
    """``value`` as an int; ``error`` naming ``name`` unless it is an integer (not a bool, not a
    float) within ``[minimum, maximum]``."""
    if not is_integer(value):
        raise error(f"{name} must be an integer, got {describe(value)}")
    out = int(value)
    if minimum is not None and out < minimum:
        raise error(f"{name} must be >= {minimum}, got {describe(out)}")
    if maximum is not None and out > maximum:
        raise error(f"{name} must be <= {maximum}, got {describe(out)}")
    return out


def array(value: Any, name: str, *, error: type[MpcStlError] = ProblemError) -> np.ndarray:
    """``value`` as a float array; ``error`` naming ``name`` for strings, booleans, objects."""
    if isinstance(value, str | bytes):
        raise error(f"{name} must be numbers, got the string {describe(value)}")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as err:
        raise error(f"{name} must be an array of numbers: {err}") from None
    if raw.dtype.kind == "b":
        raise error(f"{name} must be numbers, got booleans")
    if raw.dtype.kind not in "iuf":
        if raw.dtype.kind == "O" and all(is_real(v) for v in raw.ravel()):
            return raw.astype(float)
        raise error(f"{name} must be numbers, got {_kind(raw)}")
    return raw.astype(float)


def _kind(raw: np.ndarray) -> str:
    if raw.dtype.kind in "US":
        return "strings"
    if raw.dtype.kind == "c":
        return "complex numbers"
    bad = next((v for v in raw.ravel() if not is_real(v)), None)
    return describe(bad) if bad is not None else f"values of type {raw.dtype}"


def psd(matrix: np.ndarray, name: str, *, error: type[MpcStlError] = ProblemError) -> None:
    """``error`` unless every ``(..., n, n)`` matrix is positive semi-definite (of its
    symmetric part, which is what a quadratic form ``x' M x`` uses), to rounding."""
    sym = 0.5 * (matrix + np.swapaxes(matrix, -1, -2))
    eig = np.linalg.eigvalsh(sym)
    scale = np.maximum(np.abs(eig).max(axis=-1, initial=0.0), 1.0)
    bad = eig.min(axis=-1, initial=0.0) < -1e-9 * scale
    if np.any(bad):
        where = "" if matrix.ndim == 2 else f" (matrix {int(np.flatnonzero(bad)[0])})"
        smallest = float(eig.min())
        raise error(
            f"{name} must be positive semi-definite{where}: smallest eigenvalue {smallest:.3g}"
        )


def callables(value: Any, name: str, *, error: type[MpcStlError] = ProblemError) -> dict:
    """A mapping ``str -> callable`` (None: empty), else ``error`` naming ``name``."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise error(f"{name} must be a mapping name -> function, got {describe(value)}")
    for key, item in value.items():
        if not isinstance(key, str) or not key:
            raise error(f"{name}: names must be non-empty strings, got {describe(key)}")
        if not callable(item):
            raise error(f"{name}[{key!r}] must be a function, got {describe(item)}")
    return dict(value)
