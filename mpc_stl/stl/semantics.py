"""Numpy robustness of STL formulas on sampled signals: ``space``, ``smooth`` and ``varnai``.

Every evaluator works on ``formula.nnf()`` and computes each sub-formula once, as a full trace
over the signal (vectorised; see :mod:`mpc_stl.stl.windows`). A sub-formula with horizon ``h``
samples has a trace of ``n - h`` values: sample ``i`` is its robustness at time ``i * dt``.
Unbounded operators read their child up to the child's last defined sample.

- ``space``: the exact discrete-time robustness (rtamt's conventions, including until's).
- ``smooth`` (``k``, ``smooth_max``): every min/max of the NNF replaced by a smooth function that
  never exceeds it (Gilpin, Kurtz & Lin 2021), so ``smooth <= space`` and ``smooth > 0`` proves
  satisfaction. Soft-min ``-1/k log sum exp(-k r_i)``; soft-max either the Boltzmann mean
  ``sum r_i e^{k r_i} / sum e^{k r_i}`` (default) or ``1/k log sum exp(k r_i) - ln(m)/k``.
- ``varnai`` (``nu``): the paper's Eq. 3-4 (Varnai & Dimarogonas 2020) for every min, its dual
  ``-varnai_and(-r)`` for every max. Not sound; it tends to ``space`` as ``nu`` grows.

The m-ary operators act on a node's values as one flat set: an ``and`` over its operands, a
window over its samples, until's inner min over ``{q(t+j), p(t), ..., p(t+j-1)}`` and its outer
max over the offsets ``j``.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc_stl.errors import SignalError, SpecError
from mpc_stl.stl import windows
from mpc_stl.stl.ast import (
    Always,
    And,
    Eventually,
    Formula,
    Or,
    Predicate,
    Release,
    Until,
    _Binary,
    _Temporal,
)
from mpc_stl.stl.windows import Reducer
from mpc_stl.validate import MAX_SAMPLES, MAX_TRACE_VALUES, is_real

SEMANTICS = ("space", "smooth", "varnai")
SMOOTH_MAX = ("boltzmann", "lse")
_DEFAULTS: dict[str, dict[str, Any]] = {
    "space": {},
    "smooth": {"k": 10.0, "smooth_max": "boltzmann"},
    "varnai": {"nu": 5.0},
}
_REL_TOL = 1e-9


def _quiet() -> np.errstate:
    """Numpy's floating-point warnings off: the evaluators check margins for non-finite values
    and raise :class:`SignalError` instead."""
    return np.errstate(divide="ignore", invalid="ignore", over="ignore")


# --------------------------------------------------------------------------- m-ary reducers


def space_min(values: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Exact min over the last axis (entries with ``valid == False`` ignored)."""
    return np.min(values, axis=-1, initial=np.inf, where=True if valid is None else valid)


def space_max(values: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Exact max over the last axis (entries with ``valid == False`` ignored)."""
    return np.max(values, axis=-1, initial=-np.inf, where=True if valid is None else valid)


def _weights(values: np.ndarray, valid: np.ndarray | None, center: np.ndarray, scale: float):
    """``d = values - center`` and ``w = exp(scale * d)``, both zero where not valid."""
    d = values - center[..., None]
    if valid is None:
        return d, np.exp(scale * d)
    d = np.where(valid, d, 0.0)
    return d, np.where(valid, np.exp(scale * d), 0.0)


def soft_min(values: np.ndarray, valid: np.ndarray | None, k: float) -> np.ndarray:
    """``-1/k log sum exp(-k r_i)`` (<= min), shifted by the min for stability."""
    m = space_min(values, valid)
    _, w = _weights(values, valid, m, -k)
    return m - np.log(w.sum(axis=-1)) / k


def boltzmann_max(values: np.ndarray, valid: np.ndarray | None, k: float) -> np.ndarray:
    """``sum r_i e^{k r_i} / sum e^{k r_i}`` (<= max), shifted by the max for stability."""
    m = space_max(values, valid)
    d, w = _weights(values, valid, m, k)
    return m + (d * w).sum(axis=-1) / w.sum(axis=-1)


def lse_max(values: np.ndarray, valid: np.ndarray | None, k: float) -> np.ndarray:
    """``1/k log sum exp(k r_i) - ln(m)/k`` (<= max), ``m`` the number of values."""
    m = space_max(values, valid)
    _, w = _weights(values, valid, m, k)
    count = values.shape[-1] if valid is None else valid.sum(axis=-1)
    return m + (np.log(w.sum(axis=-1)) - np.log(count)) / k


def varnai_and(values: np.ndarray, valid: np.ndarray | None, nu: float) -> np.ndarray:
    """The paper's Eq. 3-4 over the last axis.

    ``rho_i = (r_i - r_min) / r_min``; if ``r_min < 0``:
    ``sum(r_min e^{rho_i} e^{nu rho_i}) / sum e^{nu rho_i}``; if ``r_min > 0``:
    ``sum(r_i e^{-nu rho_i}) / sum e^{-nu rho_i}``; if ``r_min == 0``: 0. In both cases the
    exponent is ``-nu |rho_i| <= 0``, so nothing overflows.
    """
    r_min = space_min(values, valid)
    safe = np.where(r_min == 0, 1.0, r_min)[..., None]
    with np.errstate(over="ignore"):  # huge ratios: rho = inf, exp(-nu inf) = 0, exactly right
        rho = np.abs((values - r_min[..., None]) / safe)
        w = np.exp(-nu * rho)
    if valid is not None:
        w = np.where(valid, w, 0.0)
    term = np.where(r_min[..., None] < 0, r_min[..., None] * np.exp(-rho), values)
    out = (w * term).sum(axis=-1) / w.sum(axis=-1)
    return np.where(r_min == 0, 0.0, out)


def varnai_or(values: np.ndarray, valid: np.ndarray | None, nu: float) -> np.ndarray:
    """The dual of :func:`varnai_and`: ``-varnai_and(-r)``."""
    return -varnai_and(-values, valid, nu)


@dataclass(frozen=True)
class _Ops:
    """The min/max pair of one semantics; ``exact`` selects the fast exact kernels."""

    conj: Reducer
    disj: Reducer
    exact: bool = False


def _ops(semantics: str, params: dict[str, Any]) -> _Ops:
    """Validate the semantics name and its parameters; return its reducers."""
    if semantics not in _DEFAULTS:
        raise SpecError(f"unknown semantics {semantics!r}; choose one of {', '.join(SEMANTICS)}")
    unknown = sorted(set(params) - set(_DEFAULTS[semantics]))
    if unknown:
        allowed = ", ".join(_DEFAULTS[semantics]) or "none"
        raise SpecError(
            f"semantics {semantics!r} takes no parameter {', '.join(unknown)} (allowed: {allowed})"
        )
    p = {**_DEFAULTS[semantics], **params}
    if semantics == "space":
        return _Ops(space_min, space_max, exact=True)
    if semantics == "varnai":
        nu = _positive(p["nu"], "nu")
        return _Ops(lambda v, m: varnai_and(v, m, nu), lambda v, m: varnai_or(v, m, nu))
    k = _positive(p["k"], "k")
    if p["smooth_max"] not in SMOOTH_MAX:
        raise SpecError(
            f"smooth_max must be one of {', '.join(SMOOTH_MAX)}, got {p['smooth_max']!r}"
        )
    soft_max = boltzmann_max if p["smooth_max"] == "boltzmann" else lse_max
    return _Ops(lambda v, m: soft_min(v, m, k), lambda v, m: soft_max(v, m, k))


def _positive(value: Any, name: str, error: type = SpecError, unit: str = "") -> float:
    """``value`` as a positive finite float, else ``error`` naming ``name``."""
    if not is_real(value):
        raise error(f"{name} must be a positive number{unit}, got {_plain(value)}")
    out = float(value)
    if not (math.isfinite(out) and out > 0):
        raise error(f"{name} must be a positive finite number{unit}, got {_plain(value)}")
    return out


def _plain(value: Any) -> str:
    from mpc_stl.validate import describe

    return describe(value)


# --------------------------------------------------------------------------- validation


def _check_dt(dt: Any) -> float:
    return _positive(dt, "dt", SignalError, " of seconds")


def to_steps(seconds: float, dt: float, what: str) -> int:
    """``seconds / dt`` as an integer; :class:`SignalError` unless it is (nearly) one and at most
    ``MAX_SAMPLES`` (a bound of 1e300 s, or a denormal dt, is refused here, not overflowed)."""
    with np.errstate(over="ignore"):
        ratio = float(seconds) / float(dt)
    if not math.isfinite(ratio) or abs(ratio) > MAX_SAMPLES:
        raise SignalError(
            f"{what} = {seconds:g} s is {ratio:.3g} samples of dt = {dt:g} s; "
            f"the limit is {MAX_SAMPLES} samples"
        )
    steps = round(ratio)
    if abs(ratio - steps) > _REL_TOL * max(1.0, abs(ratio)):
        raise SignalError(f"{what} = {seconds:g} s is not a multiple of dt = {dt:g} s")
    return steps


def _check_mapping(signals: Any) -> None:
    if not isinstance(signals, Mapping):
        raise SignalError(
            f"signals must be a mapping name -> 1-D array, got {type(signals).__name__}"
        )


def _arrays(names: frozenset[str], signals: Any) -> tuple[dict[str, np.ndarray], int]:
    """Validated float arrays of the signals in ``names`` and their common length."""
    _check_mapping(signals)
    missing = sorted(names - set(signals))
    if missing:
        known = ", ".join(sorted(map(str, signals))) or "none"
        raise SignalError(f"unknown signal(s) {', '.join(missing)}; known signals: {known}")
    used = sorted(names) or [next(iter(signals), None)]
    if used == [None]:
        raise SignalError("no signals given: the signal length is unknown")
    arrays = {name: _array(name, signals[name]) for name in used}
    lengths = {name: len(a) for name, a in arrays.items()}
    if len(set(lengths.values())) > 1:
        listing = ", ".join(f"{name}: {n}" for name, n in lengths.items())
        raise SignalError(f"signals must all have the same length, got {listing}")
    return {name: arrays[name] for name in names}, lengths[used[0]]


def _is_float_array(values: Any) -> bool:
    """An array whose bytes are float64 values (others are converted before bytes compare)."""
    return isinstance(values, np.ndarray) and values.dtype == np.float64


def _array(name: str, values: Any) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise SignalError(f"signal {name!r} is not a numeric array") from None
    if arr.ndim != 1:
        raise SignalError(f"signal {name!r} must be 1-D, got shape {arr.shape}")
    if len(arr) == 0:
        raise SignalError(f"signal {name!r} is empty")
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise SignalError(f"signal {name!r} has a non-finite value ({arr[i]}) at index {i}")
    return arr


def _label(node: Formula) -> str:
    text = str(node)
    return repr(text if len(text) <= 60 else text[:57] + "...")


# --------------------------------------------------------------------------- evaluation


class _Evaluator:
    """Traces of the sub-formulas of one NNF formula, each computed once."""

    def __init__(
        self, arrays: dict[str, np.ndarray], n: int, dt: float, ops: _Ops, batch: int = 0
    ) -> None:
        self.arrays, self.n, self.dt, self.ops = arrays, n, dt, ops
        self.shape = (batch, n) if batch else (n,)
        self._traces: dict[Formula, np.ndarray] = {}
        self._horizons: dict[Formula, int] = {}

    def bounds(self, node: _Temporal | _Binary) -> tuple[int, int | None]:
        lo = to_steps(node.a, self.dt, f"the lower bound of {_label(node)}")
        hi = (
            None
            if node.b is None
            else to_steps(node.b, self.dt, f"the upper bound of {_label(node)}")
        )
        return lo, hi

    def horizon(self, node: Formula) -> int:
        """Samples the node reads after its evaluation time (validates every bound)."""
        if node not in self._horizons:
            below = max((self.horizon(c) for c in node.children()), default=0)
            if isinstance(node, _Temporal | _Binary):
                lo, hi = self.bounds(node)
                below += lo if hi is None else hi
            self._horizons[node] = below
        return self._horizons[node]

    def trace(self, node: Formula) -> np.ndarray:
        if node not in self._traces:
            self._traces[node] = self._compute(node)
        return self._traces[node]

    def _compute(self, node: Formula) -> np.ndarray:
        if isinstance(node, Predicate):
            with _quiet():
                return self._predicate(node)
        return self._apply(node, [self.trace(c) for c in node.children()])

    def _apply(
        self, node: Formula, kids: list[np.ndarray], steps: tuple[int, int | None] | None = None
    ) -> np.ndarray:
        """The trace of a non-predicate node from its children's traces (``steps``: its bounds
        in samples, when a compiled plan has them already)."""
        ops = self.ops
        if isinstance(node, And | Or):
            m = min(k.shape[-1] for k in kids)
            kids = [k[..., :m] for k in kids]
            if ops.exact:  # pairwise: a reduction over a short last axis is ~40x slower
                return functools.reduce(np.minimum if isinstance(node, And) else np.maximum, kids)
            stacked = np.stack(kids, axis=-1)
            return (ops.conj if isinstance(node, And) else ops.disj)(stacked, None)
        if isinstance(node, Always | Eventually):
            (child,) = kids
            lo, hi = steps or self.bounds(node)
            if ops.exact:
                return windows.window_extreme(child, lo, hi, take_max=isinstance(node, Eventually))
            reducer = ops.disj if isinstance(node, Eventually) else ops.conj
            return windows.window_reduce(child, lo, hi, reducer)
        if isinstance(node, Until | Release):
            left, right = kids
            m = min(left.shape[-1], right.shape[-1])
            left, right = left[..., :m], right[..., :m]
            lo, hi = steps or self.bounds(node)
            release = isinstance(node, Release)
            if ops.exact:
                if release:
                    return -windows.until_extreme(-left, -right, lo, hi)
                return windows.until_extreme(left, right, lo, hi)
            inner, outer = (ops.disj, ops.conj) if release else (ops.conj, ops.disj)
            return windows.until_reduce(left, right, lo, hi, inner, outer)
        raise SpecError(f"cannot evaluate {type(node).__name__} nodes; use formula.nnf()")

    def _predicate(self, node: Predicate) -> np.ndarray:
        """The predicate's margin trace; call it under ``_quiet()`` (a non-finite margin is
        this error, not a numpy warning)."""
        margin = np.asarray(node.margin(self.arrays, np.abs), dtype=float)
        if margin.shape != self.shape:
            margin = np.broadcast_to(margin, self.shape)
        if not np.isfinite(margin).all():
            i = int(np.argmax(~np.isfinite(margin)))
            raise SignalError(
                f"predicate {_label(node)} is not finite at index {i} (division by zero?)"
            )
        return margin


def _prepare(formula: Formula | str, signals: Any, dt: Any, semantics: str, params: dict):
    """Shared set-up: NNF, validated arrays, reducers, an evaluator and the horizon in samples."""
    if isinstance(formula, str):
        from mpc_stl.stl.parser import parse

        formula = parse(formula)
    if not isinstance(formula, Formula):
        raise SpecError(f"expected an STL formula, got {type(formula).__name__}")
    ops = _ops(semantics, params)
    dt = _check_dt(dt)
    nnf = formula.nnf()
    arrays, n = _arrays(nnf.signals, signals)
    ev = _Evaluator(arrays, n, dt, ops)
    return nnf, ev, ev.horizon(nnf)


def _check_size(nnf: Formula, n: int) -> None:
    """Estimate before allocating: one trace of ``n`` values per sub-formula, at most."""
    if nnf.size * n > MAX_TRACE_VALUES:
        raise SignalError(
            f"too much to evaluate: a formula of {nnf.size} nodes on {n} samples needs up to "
            f"{nnf.size * n:.3g} values; the limit is {MAX_TRACE_VALUES:.3g} (shorten the "
            "signals or the formula)"
        )


def _too_short(needed: int, n: int, dt: float, t: float = 0.0) -> SignalError:
    return SignalError(
        f"signal too short: the formula needs {needed * dt:g} s after t = {t:g} s "
        f"({needed + 1 + round(t / dt):.6g} samples), the signals cover {(n - 1) * dt:g} s "
        f"({n} samples)"
    )


def trace(
    formula: Formula | str,
    signals: Mapping[str, Any],
    dt: float,
    semantics: str = "space",
    **params: Any,
) -> np.ndarray:
    """Robustness at every sample where the formula's horizon fits.

    Returns ``n - h`` values (``n`` samples, ``h = horizon / dt``); value ``i`` is the
    robustness at time ``i * dt``. Raises :class:`SignalError` when ``n <= h``.
    """
    nnf, ev, h = _prepare(formula, signals, dt, semantics, params)
    if ev.n <= h:
        raise _too_short(h, ev.n, ev.dt)
    _check_size(nnf, ev.n)
    return np.array(ev.trace(nnf))


def robustness(
    formula: Formula | str,
    signals: Mapping[str, Any],
    dt: float,
    t: float = 0.0,
    semantics: str = "space",
    **params: Any,
) -> float:
    """Robustness at time ``t`` (seconds, a multiple of ``dt``) of signals sampled every ``dt``.

    Only the samples the formula reads are evaluated: ``[t, t + horizon]`` for a bounded formula,
    ``[t, end]`` otherwise.
    """
    if isinstance(formula, Formula) and semantics == "space" and not params and _is_zero(t):
        return _compiled(formula, dt).value(signals)  # the hot path: no tree walk
    nnf, ev, h = _prepare(formula, signals, dt, semantics, params)
    if not (is_real(t) and math.isfinite(t) and t >= 0):
        raise SignalError(f"t must be a finite time >= 0 in seconds, got {_plain(t)}")
    start = to_steps(float(t), ev.dt, "t")
    if start + h >= ev.n:
        raise _too_short(h, ev.n, ev.dt, float(t))
    stop = start + h + 1 if nnf.bounded else ev.n
    _check_size(nnf, stop - start)
    window = {name: a[start:stop] for name, a in ev.arrays.items()}
    sliced = _Evaluator(window, stop - start, ev.dt, ev.ops)
    return float(sliced.trace(nnf)[0])


class _Compiled:
    """One formula in NNF flattened once into a list of operations over its distinct
    sub-formulas (equal sub-formulas shared, children before parents, the root last), each with
    its bounds in samples, so that repeated evaluations run the vectorised kernels without
    walking (and hashing) the tree."""

    def __init__(self, formula: Formula | str, dt: float) -> None:
        if isinstance(formula, str):
            from mpc_stl.stl.parser import parse

            formula = parse(formula)
        if not isinstance(formula, Formula):
            raise SpecError(f"expected an STL formula, got {type(formula).__name__}")
        self.dt = _check_dt(dt)
        self._nnf = nnf = formula.nnf()
        self._ev = _Evaluator({}, 0, self.dt, _ops("space", {}))
        self.horizon = self._ev.horizon(nnf)  # validates every bound once
        self.bounded = nnf.bounded
        self.signals = nnf.signals
        index: dict[Formula, int] = {}
        self._plan: list[tuple[Formula, tuple[int, ...], tuple[int, int | None] | None]] = []
        stack: list[tuple[Formula, bool]] = [(nnf, False)]
        while stack:  # iterative post-order: children before parents
            node, expanded = stack.pop()
            if node in index:
                continue
            if expanded or not node.children():
                kids = tuple(index[c] for c in node.children())
                steps = self._ev.bounds(node) if isinstance(node, _Temporal | _Binary) else None
                index[node] = len(self._plan)
                self._plan.append((node, kids, steps))
            else:
                stack.append((node, True))
                stack.extend((c, False) for c in reversed(node.children()))

    def _stop(self, n: int) -> int:
        """Samples read for the robustness at ``t = 0`` of signals of ``n`` samples."""
        if self.horizon >= n:
            raise _too_short(self.horizon, n, self.dt)
        return self.horizon + 1 if self.bounded else n

    def _evaluate(self, signals: Mapping[str, Any]) -> tuple[_Evaluator, list[np.ndarray], int]:
        """Every sub-formula's trace on the samples that the robustness at ``t = 0`` reads
        (signals validated as :func:`robustness` does); also the signals' length."""
        arrays, n = _arrays(self.signals, signals)
        stop = self._stop(n)
        _check_size(self._nnf, stop)
        window = {name: a[:stop] for name, a in arrays.items()}
        ev = _Evaluator(window, stop, self.dt, self._ev.ops)
        traces: list[np.ndarray] = [np.empty(0)] * len(self._plan)
        self._run(ev, traces, range(len(self._plan)))
        return ev, traces, n

    def value(self, signals: Mapping[str, Any]) -> float:
        """Robustness at ``t = 0``, equal to :func:`robustness` (the same kernels)."""
        return float(self._evaluate(signals)[1][-1][0])

    def _run(self, ev: _Evaluator, traces: list[np.ndarray], entries: Iterable[int]) -> None:
        """(Re)compute ``traces[i]`` for the plan entries ``entries`` (in plan order)."""
        with _quiet():
            for i in entries:
                node, kids, steps = self._plan[i]
                if isinstance(node, Predicate):
                    traces[i] = ev._predicate(node)
                else:
                    traces[i] = ev._apply(node, [traces[j] for j in kids], steps)


class BatchRobustness(_Compiled):
    """Exact (``space``) robustness at ``t = 0`` of many candidate signal sets, compiled once.

    Scoring thousands of candidate trajectories (the global search of ``Problem.solve``) calls
    this many times on one formula, so the formula tree is flattened once (``_Compiled``); a
    call then runs the vectorised kernels along the last axis without touching the tree.
    ``signals[name]`` is ``(B, n)`` (row ``b`` = candidate ``b``) or ``(n,)`` shared by all
    candidates (a known signal); the result is ``(B,)``, equal row by row to
    :func:`robustness`.
    """

    def __call__(self, signals: Mapping[str, Any]) -> np.ndarray:
        if not isinstance(signals, Mapping):
            raise SignalError(
                f"signals must be a mapping name -> array, got {type(signals).__name__}"
            )
        missing = sorted(self.signals - set(signals))
        if missing:
            known = ", ".join(sorted(map(str, signals))) or "none"
            raise SignalError(f"unknown signal(s) {', '.join(missing)}; known signals: {known}")
        arrays = {name: np.asarray(signals[name], dtype=float) for name in self.signals}
        rows = {a.shape[0] for a in arrays.values() if a.ndim == 2}
        lengths = {a.shape[-1] for a in arrays.values()}
        if (
            len(rows) != 1
            or len(lengths) != 1
            or any(a.ndim not in (1, 2) for a in arrays.values())
        ):
            shapes = ", ".join(f"{name}: {a.shape}" for name, a in arrays.items())
            raise SignalError(
                f"batch signals must be (B, n) with one B and n (1-D: shared): {shapes}"
            )
        if not all(np.all(np.isfinite(a)) for a in arrays.values()):
            raise SignalError("batch signals contain NaN or inf")
        (batch,), (n,) = rows, lengths
        stop = self._stop(n)
        window = {name: a[..., :stop] for name, a in arrays.items()}
        ev = _Evaluator(window, stop, self.dt, self._ev.ops, batch=batch)
        traces: list[np.ndarray] = [np.empty(0)] * len(self._plan)
        self._run(ev, traces, range(len(self._plan)))
        return np.array(traces[-1][:, 0])


class IncrementalRobustness(_Compiled):
    """Exact (``space``) robustness at ``t = 0`` of one formula on signals of which only a few
    change between evaluations (the runtime monitor: the plan's ego signals stay, an obstacle's
    prediction changes).

    ``evaluate(signals)`` computes and keeps every sub-formula's trace; ``update(changes)``
    takes the signals of ``changes`` that differ from the kept ones and recomputes only the
    sub-formulas that read them and their ancestors. The same kernels run on the same values,
    so the result equals ``robustness(formula, kept | changes, dt)`` exactly (to the bit).
    """

    def __init__(self, formula: Formula | str, dt: float) -> None:
        super().__init__(formula, dt)
        parents: list[list[int]] = [[] for _ in self._plan]
        readers: dict[str, set[int]] = {name: set() for name in self.signals}
        for i, (node, kids, _) in enumerate(self._plan):
            for j in kids:
                parents[j].append(i)
            if isinstance(node, Predicate):
                for name in node.signals:
                    readers[name].add(i)
        self._affected: dict[str, frozenset[int]] = {}  # signal -> its readers and ancestors
        for name, dirty in readers.items():
            pending = list(dirty)
            while pending:
                for parent in parents[pending.pop()]:
                    if parent not in dirty:
                        dirty.add(parent)
                        pending.append(parent)
            self._affected[name] = frozenset(dirty)
        self._n = 0
        self._arrays: dict[str, np.ndarray] = {}
        self._bytes: dict[str, bytes] = {}  # of the kept arrays, to spot a change cheaply
        self._traces: list[np.ndarray] = []
        self._live: _Evaluator | None = None

    def evaluate(self, signals: Mapping[str, Any]) -> float:
        """Robustness at ``t = 0`` of ``signals`` (validated as :func:`robustness` does),
        keeping every trace for ``update``."""
        ev, self._traces, self._n = self._evaluate(signals)
        self._arrays = {name: a.copy() for name, a in ev.arrays.items()}
        self._bytes = {name: a.tobytes() for name, a in self._arrays.items()}
        ev.arrays = self._arrays
        self._live = ev
        return float(self._traces[-1][0])

    def update(self, changes: Mapping[str, Any]) -> float:
        """Robustness at ``t = 0`` after replacing the kept signals by those of ``changes``
        (each of the length ``evaluate`` saw; names the formula does not read are ignored)."""
        if self._live is None:
            raise SignalError("IncrementalRobustness.update needs an evaluate first")
        _check_mapping(changes)
        stop = self._live.n
        dirty: set[int] = set()
        for name, values in changes.items():
            if name not in self._affected:
                continue
            a = values if _is_float_array(values) else _array(name, values)
            if a.shape != (self._n,):
                raise SignalError(
                    f"signal {name!r} has shape {a.shape}; the evaluated signals have ({self._n},)"
                )
            if stop < self._n:
                if not np.isfinite(a[stop:]).all():  # unread samples, validated as evaluate does
                    _array(name, a)
                a = a[:stop]
            # the same bytes are the same values (memcmp, ~10x faster than a float compare);
            # other bytes (or -0.0 for 0.0) are validated and recomputed: exact either way
            new = a.tobytes()
            if new != self._bytes[name]:
                self._arrays[name] = _array(name, a).copy()
                self._bytes[name] = new
                dirty |= self._affected[name]
        self._run(self._live, self._traces, sorted(dirty))
        return float(self._traces[-1][0])


_COMPILED: dict[int, tuple[Formula, float, _Compiled]] = {}
_COMPILED_KEPT = 32  # formulas whose compiled plans are kept
_COMPILED_LOCK = threading.Lock()


def _compiled(formula: Formula, dt: float) -> _Compiled:
    """The compiled plan of ``formula`` at ``dt``, built once per formula object (keyed by its
    identity: hashing a formula walks its tree; the kept reference keeps the identity valid)."""
    hit = _COMPILED.get(id(formula))
    if hit is not None and hit[0] is formula and hit[1] == dt:
        return hit[2]
    plan = _Compiled(formula, dt)
    with _COMPILED_LOCK:  # planners in threads (studies) share the cache
        _COMPILED[id(formula)] = (formula, dt, plan)
        while len(_COMPILED) > _COMPILED_KEPT:
            del _COMPILED[next(iter(_COMPILED))]
    return plan


def _is_zero(t: Any) -> bool:
    return is_real(t) and t == 0


def batch_robustness(formula: Formula | str, signals: Mapping[str, Any], dt: float) -> np.ndarray:
    """:class:`BatchRobustness` of ``formula`` applied once (see there)."""
    return BatchRobustness(formula, dt)(signals)
