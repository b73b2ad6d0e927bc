"""CasADi SX encoding of STL robustness, for NLP planners (MILP-free, sound).

``encode`` turns a formula and a mapping of signals (CasADi SX columns: decision variables,
parameters, numbers) into a scalar robustness expression plus auxiliary variables ``w`` and
constraints ``g``. At every point where the bounds on ``w`` and ``g`` hold, the robustness is
``<=`` the exact space robustness of the signals, so a positive optimum certifies the spec.

min-nodes (``and``, ``always``, the inner min of ``until``, the outer min of ``release``):
  ``epigraph``  one variable ``r`` with ``r <= child_i`` (exact at the optimum: the objective
                pushes ``r`` up); a min-node whose only reader is another min-node gets no
                variable: its children join the reader's (``min(min(a, b), c) = min(a, b, c)``,
                the same feasible set for the reader), or
  ``smooth``    the log-sum-exp soft-min ``-1/k log sum exp(-k r_i)`` (an expression, <= min).
max-nodes (``or``, ``eventually``, the outer max of ``until``, the inner max of ``release``):
  ``smooth``    Boltzmann ``sum r_i e^{k r_i} / sum e^{k r_i}`` or ``smooth_max="lse"``
                ``1/k log sum exp(k r_i) - ln(m)/k`` (expressions, both <= max), or
  ``bilinear``  ``sum lambda_i r_i`` with ``lambda`` in the simplex (exact: max over lambda).

The smooth formulas are exactly those of the numpy ``smooth`` semantics (``semantics.py``).
Only what the root at time ``t`` reads is built (memoised per node and sample); one-child nodes
pass through and all-constant nodes fold to numbers.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import casadi as ca
import numpy as np

from mpc_stl.errors import ProblemError, SignalError, SpecError
from mpc_stl.stl.ast import (
    Always,
    And,
    Eventually,
    Formula,
    Or,
    Predicate,
    Release,
    Until,
)
from mpc_stl.stl.indexing import SampleTree, short
from mpc_stl.stl.parser import parse
from mpc_stl.stl.semantics import to_steps
from mpc_stl.validate import MAX_ENCODING_TERMS

MIN_ENCODINGS = ("epigraph", "smooth")
MAX_ENCODINGS = ("smooth", "bilinear")
SMOOTH_MAXES = ("boltzmann", "lse")


@dataclass(frozen=True)
class Outlined:
    """A smooth and / or of predicates whose values at ``rows`` are the symbols ``values`` in
    the encoding (``encode(..., outline=True)``): a caller computes them sample by sample with
    :func:`sample_values` (one small function mapped over the samples, instead of one flat
    expression per sample) and substitutes them."""

    node: And | Or
    rows: tuple[int, ...]
    values: ca.SX


@dataclass(frozen=True)
class Encoding:
    """The robustness of a formula as CasADi SX, with auxiliary variables and constraints.

    ``robustness`` <= exact space robustness whenever ``lbw <= w <= ubw`` and
    ``lbg <= g <= ubg``. ``w_guess`` (an expression of the signals only) is a feasible, natural
    value of ``w`` for given signal values: use it to warm-start ``w`` from a trajectory.
    """

    robustness: ca.SX
    w: ca.SX
    lbw: np.ndarray
    ubw: np.ndarray
    g: ca.SX
    lbg: np.ndarray
    ubg: np.ndarray
    w_guess: ca.SX
    min_encoding: str
    max_encoding: str
    k: float
    smooth_max: str = "boltzmann"
    outlined: tuple[Outlined, ...] = ()

    def describe(self) -> str:
        """One line: which encodings were used and the problem sizes they add."""
        if self.min_encoding == "smooth":
            min_text = f"smooth (log-sum-exp, k={self.k:g})"
        else:
            min_text = "epigraph"
        if self.max_encoding == "smooth":
            name = "Boltzmann" if self.smooth_max == "boltzmann" else "log-sum-exp"
            max_text = f"smooth ({name}, k={self.k:g})"
        else:
            max_text = "bilinear (simplex weights)"
        return (
            f"min: {min_text}, max: {max_text}; "
            f"{self.w.numel()} auxiliary variables, {self.g.numel()} constraints"
        )


def encode(
    formula: Formula | str,
    signals: Mapping[str, ca.SX | np.ndarray | Sequence],
    dt: float,
    t: float = 0.0,
    *,
    min_encoding: str = "epigraph",
    max_encoding: str = "smooth",
    k: float = 10.0,
    smooth_max: str = "boltzmann",
    known: Collection[str] = (),
    outline: bool = False,
) -> Encoding:
    """Encode the robustness of ``formula`` at time ``t`` (seconds) as CasADi SX.

    ``formula`` is a tree or spec text (parsed). ``signals[name]`` is an SX column or numeric
    vector, sample ``i`` at time ``i * dt``. ``known`` names the signals whose values are
    fixed at solve time (NLP parameters: obstacles, lights); a disjunction with operands that
    read only those is encoded as a sign-preserving lower bound that keeps its gradient (see
    ``_Builder._disjunction``); without ``known`` the encoding is the plain one. Raises SignalError for unknown / short / malformed
    signals and bounds that are not multiples of ``dt``; ProblemError for unknown encoding
    names or a bad ``k``; SpecError for a text that does not parse.
    """
    _check_options(min_encoding, max_encoding, k, smooth_max)
    if isinstance(formula, str):
        formula = parse(formula)
    if not isinstance(formula, Formula):
        raise SpecError(f"expected an STL formula or its text, got {type(formula).__name__}")
    if not isinstance(signals, Mapping):
        raise SignalError(f"signals must be a mapping name -> vector, got {type(signals).__name__}")
    root = formula.nnf()
    if not (_is_real(dt) and math.isfinite(dt) and dt > 0):
        raise SignalError(f"dt must be a finite number > 0, got {dt!r}")
    if not (_is_real(t) and math.isfinite(t) and t >= 0):
        raise SignalError(f"t must be a finite number >= 0, got {t!r}")
    columns, n = _columns(root, signals)
    if root.size * (n or 1) > MAX_ENCODING_TERMS:
        raise SignalError(
            f"encoding too large: a formula of {root.size} nodes on {n} samples; the limit is "
            f"{MAX_ENCODING_TERMS:.3g} node-samples (shorten the horizon or the formula)"
        )
    start = to_steps(t, dt, "evaluation time t")
    builder = _Builder(
        root,
        columns,
        n,
        start,
        dt,
        min_encoding,
        max_encoding,
        float(k),
        smooth_max,
        frozenset(known),
        outline,
    )
    value = builder.value(root, start)
    return builder.result(value.expr)


# --------------------------------------------------------------------------- smooth formulas


def soft_min(values: ca.SX, k: float) -> ca.SX:
    """Row-wise ``-1/k log sum exp(-k r_i)``, shifted by the exact min for stability (<= min)."""
    low = _row_extreme(values, ca.fmin, ca.mmin)
    return low - ca.log(ca.sum2(ca.exp(-k * (values - _spread(low, values))))) / k


def boltzmann_max(values: ca.SX, k: float) -> ca.SX:
    """Row-wise ``sum r_i e^{k r_i} / sum e^{k r_i}``, shifted by the exact max (<= max)."""
    high = _row_extreme(values, ca.fmax, ca.mmax)
    gap = values - _spread(high, values)
    weights = ca.exp(k * gap)
    return high + ca.sum2(gap * weights) / ca.sum2(weights)


def lse_max(values: ca.SX, k: float) -> ca.SX:
    """Row-wise ``1/k log sum exp(k r_i) - ln(m)/k``, shifted by the exact max (<= max)."""
    high = _row_extreme(values, ca.fmax, ca.mmax)
    spread = ca.sum2(ca.exp(k * (values - _spread(high, values))))
    return high + (ca.log(spread) - math.log(values.size2())) / k


def _row_extreme(values: ca.SX, pairwise, whole) -> ca.SX:
    """Min / max of each row (one row: the whole-matrix reduction, a single node)."""
    if values.size1() == 1:
        return whole(values)
    out = values[:, 0]
    for col in range(1, values.size2()):
        out = pairwise(out, values[:, col])
    return out


def _spread(column: ca.SX, like: ca.SX) -> ca.SX:
    return column if like.size2() == 1 else ca.repmat(column, 1, like.size2())


_SMOOTH_MAX: dict[str, Callable[[ca.SX, float], ca.SX]] = {
    "boltzmann": boltzmann_max,
    "lse": lse_max,
}


# --------------------------------------------------------------------------- input checks


def _check_options(min_encoding: str, max_encoding: str, k: float, smooth_max: str) -> None:
    for what, value, allowed in (
        ("min_encoding", min_encoding, MIN_ENCODINGS),
        ("max_encoding", max_encoding, MAX_ENCODINGS),
        ("smooth_max", smooth_max, SMOOTH_MAXES),
    ):
        if value not in allowed:
            raise ProblemError(f"unknown {what} {value!r}; choose one of {', '.join(allowed)}")
    if not (_is_real(k) and math.isfinite(k) and k > 0):
        raise ProblemError(f"smoothing temperature k must be a finite number > 0, got {k!r}")


def _columns(root: Formula, signals: Mapping) -> tuple[dict[str, ca.SX], int | None]:
    """The signals the formula reads, as SX columns of one common length (the length of the
    first given signal when it reads none; None: none given)."""
    missing = sorted(root.signals - set(signals))
    if missing:
        known = ", ".join(sorted(signals)) or "none"
        raise SignalError(f"unknown signal(s) {', '.join(missing)}; known signals: {known}")
    columns = {name: _column(name, signals[name]) for name in sorted(root.signals)}
    lengths = {col.numel() for col in columns.values()}
    if len(lengths) > 1:
        listing = ", ".join(f"{name}: {col.numel()}" for name, col in columns.items())
        raise SignalError(f"signals must all have the same length, got {listing}")
    if lengths == {0}:
        raise SignalError("signals are empty")
    if not columns:  # reads none: the first given signal's length, as the numpy semantics take
        first = next(iter(signals), None)
        return columns, None if first is None else _column(first, signals[first]).numel()
    return columns, lengths.pop()


def _column(name: str, value: object) -> ca.SX:
    if isinstance(value, ca.MX):
        raise SignalError(f"signal {name!r} is a CasADi MX; the encoding needs SX (or numbers)")
    if isinstance(value, ca.SX | ca.DM):
        if not (value.is_column() or value.is_row()):
            raise SignalError(f"signal {name!r} must be a vector, got shape {value.shape}")
        column = ca.SX(value).reshape((value.numel(), 1))
        if not column.is_symbolic():  # some entries are numbers: check those
            entries = ca.vertsplit(column)
            _check_finite(name, np.array([float(e) if e.is_constant() else 0.0 for e in entries]))
        return column
    if isinstance(value, Sequence) and any(isinstance(v, ca.SX) for v in value):
        if not all(_is_scalar(v) for v in value):
            raise SignalError(f"signal {name!r} mixes CasADi SX with non-scalar entries")
        return _column(name, ca.vertcat(*[ca.SX(v) for v in value]))
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SignalError(f"signal {name!r} is not numeric or CasADi SX: {value!r:.80}") from None
    if array.ndim != 1:
        raise SignalError(f"signal {name!r} must be 1-D, got shape {array.shape}")
    _check_finite(name, array)
    return ca.SX(array.reshape(-1, 1))


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_scalar(value: object) -> bool:
    return value.numel() == 1 if isinstance(value, ca.SX) else _is_real(value)


def _check_finite(name: str, array: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise SignalError(f"signal {name!r} has a non-finite value at sample {bad[0]}")


# --------------------------------------------------------------------------- the builder


class _Term(NamedTuple):
    """A node's value: ``expr`` in (signals, w) and ``guess`` = expr at ``w = w_guess``;
    ``node`` >= 0 when ``expr`` is the variable of that pending epigraph node."""

    expr: ca.SX
    guess: ca.SX
    node: int = -1


@dataclass
class _Epigraph:
    """A min-node ``r <= min(children, upper)`` whose variable may still be merged away.

    ``leaves`` are children that are expressions, ``kids`` children that are other epigraph
    nodes (indices); ``readers`` counts the epigraph nodes that read this one as a child.
    """

    var: ca.SX
    guess: ca.SX
    upper: float
    leaves: list[ca.SX]
    kids: list[int]
    readers: int = 0


class _Builder(SampleTree):
    """Builds node values on demand, collecting auxiliary variables and constraints."""

    def __init__(
        self,
        root: Formula,
        columns: dict[str, ca.SX],
        n: int | None,
        start: int,
        dt: float,
        min_encoding: str,
        max_encoding: str,
        k: float,
        smooth_max: str,
        known: frozenset[str] = frozenset(),
        outline: bool = False,
    ) -> None:
        super().__init__(root, dt)
        self.outline = outline
        self._outlined: list[Outlined] = []
        self.columns = columns
        self.known = known
        self._fixed: dict[int, bool] = {}
        self.min_encoding = min_encoding
        self.max_encoding = max_encoding
        self.k = k
        self.smooth_max = smooth_max
        self._margins: dict[int, list[ca.SX]] = {}
        self._epigraphs: list[_Epigraph] = []
        self._w: list[tuple[ca.SX, ca.SX, float, float]] = []  # (variables, guess, lb, ub)
        self._g: list[tuple[ca.SX, float, float]] = []  # (constraints, lb, ub)
        self._n_w = 0
        needed = start + self.reach(root)
        self.n = needed + 1 if n is None else n  # constants only: any length fits
        if needed > self.n - 1:
            raise SignalError(
                f"signals too short: the formula needs samples up to t = {needed * dt:g} s "
                f"(evaluated at t = {start * dt:g} s, horizon {root.horizon:g} s), but they "
                f"cover only [0, {(self.n - 1) * dt:g}] s ({self.n} samples, dt = {dt:g})"
            )

    def _chained(self, node: Always | Eventually) -> bool:
        """Unbounded windows with an exact encoding are built as a chain ``r(i) = op(child(i+a),
        r(i+1))``: linear size where one flat node per sample would be quadratic. (Smooth
        encodings keep the flat form, which the numpy smooth semantics defines.)"""
        if self._interval[self._key[id(node)]][1] is not None:
            return False
        exact = "epigraph" if isinstance(node, Always) else "bilinear"
        return (self.min_encoding if isinstance(node, Always) else self.max_encoding) == exact

    def _suffix(self, node: Always | Eventually, i: int) -> _Term:
        """The chained value of an unbounded window at ``i``, built from the end backwards so
        that every suffix is shared (memoised) and nothing recurses deeply."""
        combine = self.minimum if isinstance(node, Always) else self.maximum
        key = self._key[id(node)]
        window = self._window(node, i)
        offset = window.start - i
        last = window.stop - 1 - offset  # the sample whose window holds one child only
        for j in range(last, i - 1, -1):
            if (key, j) in self._memo:
                continue
            child = self.value(node.child, j + offset)
            self._memo[(key, j)] = (
                child if j == last else combine([child, self._memo[(key, j + 1)]])
            )
        return self._memo[(key, i)]

    # --- node values

    def _build(self, node: Formula, i: int) -> _Term:
        if isinstance(node, Predicate):
            margin = self._margin(node)[i]
            if margin.is_constant() and not math.isfinite(float(margin)):
                raise SignalError(f"predicate {short(node)} is not finite at sample {i}")
            return _Term(margin, margin)
        if isinstance(node, And):
            return self.minimum([self.value(c, i) for c in node.operands])
        if isinstance(node, Or):
            return self._disjunction(node, i)
        if isinstance(node, Always | Eventually) and self._chained(node):
            return self._suffix(node, i)
        if isinstance(node, Always):
            return self.minimum(self._values(node.child, self._window(node, i)))
        if isinstance(node, Eventually):
            return self.maximum(self._values(node.child, self._window(node, i)))
        if isinstance(node, Until | Release):
            return self._until(node, i)
        raise TypeError(f"unexpected node in negation normal form: {node!r}")

    def _is_fixed(self, node: Formula) -> bool:
        """Whether ``node`` reads only ``known`` signals (its value is fixed at solve time)."""
        key = self._key[id(node)]
        if key not in self._fixed:
            self._fixed[key] = node.signals <= self.known
        return self._fixed[key]

    def _disjunction(self, node: Or, i: int) -> _Term:
        """The max over the operands. With ``known`` signals, the operands that read only them
        have a value ``c`` fixed at solve time, and ``max(c, rest)`` is built as ``c`` where
        ``c >= 0`` and as ``max(rest)`` where ``c < 0``: a lower bound of the max with its sign
        (but at ``c = 0``), whose gradient does not vanish behind a negative constant (a red
        light's ``(light_red > 0.5) implies not in_junction`` is flat at -0.5 otherwise)."""
        terms = [self.value(c, i) for c in node.operands]
        if not self.known:
            return self.maximum(terms)
        fixed = [t for c, t in zip(node.operands, terms, strict=True) if self._is_fixed(c)]
        if not fixed or len(fixed) == len(terms):
            return self.maximum(terms)
        rest = [t for c, t in zip(node.operands, terms, strict=True) if not self._is_fixed(c)]
        free = self.maximum(rest)
        c = fixed[0].expr if len(fixed) == 1 else ca.mmax(ca.vertcat(*[t.expr for t in fixed]))
        if c.is_constant():
            return _const(c) if float(c) >= 0 else free
        guesses = [t.guess for t in fixed]
        cg = guesses[0] if len(guesses) == 1 else ca.mmax(ca.vertcat(*guesses))
        return _Term(ca.if_else(c >= 0, c, free.expr), ca.if_else(cg >= 0, cg, free.guess))

    def _values(self, node: Formula, indices: range) -> list[_Term]:
        self._prefetch(node, indices)
        return [self.value(node, j) for j in indices]

    def _prefetch(self, node: Formula, indices: range) -> None:
        """Build an and / or of predicates at many samples at once, one matrix row each.

        The common ``always(not in_box)``: thousands of small disjunctions, built with a few
        vectorised SX operations instead of a few per sample. Rows with a constant margin are
        left to ``value`` (which merges or folds constants). An and / or of sub-formulas (the
        conjunction of obstacles and cover discs under one ``always``) prefetches those of its
        operands whose rows make no variable, so that every variable keeps its per-sample
        place in the decision vector.
        """
        if not isinstance(node, And | Or) or len(node.operands) < 2:
            return
        if not all(isinstance(c, Predicate) for c in node.operands):
            self._prefetch_operands(node, indices)
            return
        if isinstance(node, Or) and self.known and any(map(self._is_fixed, node.operands)):
            return  # built per sample by _disjunction
        key = self._key[id(node)]
        columns = [self._margin(c) for c in node.operands]  # a predicate's value at j
        rows = [
            j
            for j in indices
            if (key, j) not in self._memo and not any(col[j].is_constant() for col in columns)
        ]
        if len(rows) < 2:
            return
        margins = ca.horzcat(*[ca.vertcat(*[col[j] for j in rows]) for col in columns])
        guesses = None  # None: the value is an expression of the signals, its own guess
        if isinstance(node, And) and self.min_encoding == "epigraph":
            lows = ca.vertsplit(_row_extreme(margins, ca.fmin, ca.mmin))
            for j, low in zip(rows, lows, strict=True):
                self._memo[(key, j)] = self._epigraph(
                    [_Term(col[j], col[j]) for col in columns], low, math.inf
                )
            return
        if isinstance(node, Or) and self.max_encoding != "smooth":
            exprs, guesses = self._simplex(margins, margins)
        else:
            exprs = self._smooth_rows(node, rows, margins)
        exprs = ca.vertsplit(exprs)
        guesses = exprs if guesses is None else ca.vertsplit(guesses)
        for j, expr, guess in zip(rows, exprs, guesses, strict=True):
            self._memo[(key, j)] = _Term(expr, guess)

    def _smooth_rows(self, node: And | Or, rows: list[int], margins: ca.SX) -> ca.SX:
        """The smooth min / max of each row of ``margins`` (or, outlining, symbols for them)."""
        if self.outline:
            values = ca.SX.sym(f"outlined_{len(self._outlined)}", len(rows))
            self._outlined.append(Outlined(node, tuple(rows), values))
            return values
        return _smooth_of(node, margins, self.k, self.smooth_max)

    def _prefetch_operands(self, node: And | Or, indices: range) -> None:
        """Prefetch the and / or of predicates below ``node``'s operands whose rows make no
        variable (a smooth max or min; not an epigraph min or a simplex max)."""
        for child in node.operands:
            if not isinstance(child, And | Or):
                continue
            if not all(isinstance(c, Predicate) for c in child.operands):
                self._prefetch_operands(child, indices)
                continue
            encoding = self.max_encoding if isinstance(child, Or) else self.min_encoding
            if encoding == "smooth":
                self._prefetch(child, indices)

    def _margin(self, node: Predicate) -> list[ca.SX]:
        key = self._key[id(node)]
        if key not in self._margins:
            column = ca.SX(node.margin(self.columns, ca.fabs))
            if column.numel() == 1:  # a predicate of constants
                column = ca.repmat(column, self.n, 1)
            self._margins[key] = ca.vertsplit(column)
        return self._margins[key]

    def _until(self, node: Until | Release, i: int) -> _Term:
        """``outer_{j in window} inner(right(j), left(i), ..., left(j-1))``.

        Until: outer max, inner min; release: outer min, inner max. The inner operation over the
        growing prefix ``left(i..j-1)`` is built incrementally (a few nodes per step), which keeps
        the size linear in the window.
        """
        if isinstance(node, Until):
            outer, prefix = self.maximum, _Chain(self.minimum)
        elif self.max_encoding == "smooth":
            outer, prefix = self.minimum, _SmoothMaxPrefix(self.k, self.smooth_max)
        else:
            outer, prefix = self.minimum, _Chain(self.maximum)
        window = self._window(node, i)
        self._prefetch(node.right, window)
        self._prefetch(node.left, range(i, window.stop - 1))
        terms = []
        for j in range(i, window.stop):
            if j >= window.start:
                terms.append(prefix.close(self.value(node.right, j)))
            if j + 1 < window.stop:
                prefix.add(self.value(node.left, j))
        return outer(terms)

    # --- min / max nodes

    def minimum(self, terms: list[_Term]) -> _Term:
        """A min-node over ``terms`` (epigraph variable or soft-min expression)."""
        if len(terms) == 1:
            return terms[0]
        consts, syms = _split(terms)
        if self.min_encoding == "smooth":  # log-sum-exp is associative: merge the constants
            soft = partial(soft_min, k=self.k)
            return _smooth([*syms, *([_const(soft(ca.horzcat(*consts)))] if consts else [])], soft)
        bound = ca.mmin(ca.vertcat(*consts)) if consts else None
        if not syms:
            return _const(bound)
        guess = ca.mmin(ca.vertcat(*[t.guess for t in syms], *consts))
        return self._epigraph(syms, guess, math.inf if bound is None else float(bound))

    def maximum(self, terms: list[_Term]) -> _Term:
        """A max-node over ``terms`` (smooth max expression or simplex convex combination)."""
        if len(terms) == 1:
            return terms[0]
        if self.max_encoding == "smooth":  # not associative: constants are not merged
            return _smooth(terms, partial(_SMOOTH_MAX[self.smooth_max], k=self.k))
        consts, syms = _split(terms)
        parts = [*syms, *([_const(ca.mmax(ca.vertcat(*consts)))] if consts else [])]
        if len(parts) == 1:
            return parts[0]
        exprs = ca.horzcat(*[p.expr for p in parts])
        return _Term(*self._simplex(exprs, ca.horzcat(*[p.guess for p in parts])))

    def _epigraph(self, children: list[_Term], guess: ca.SX, upper: float) -> _Term:
        """A variable ``r <= child_i``, ``r <= upper``; its rows are written by :meth:`result`,
        which merges it into its reader when that is its only reader and a min-node too."""
        index = len(self._epigraphs)
        kids = [t.node for t in children if t.node >= 0]
        for kid in kids:
            self._epigraphs[kid].readers += 1
        leaves = [t.expr for t in children if t.node < 0]
        var = ca.SX.sym(f"rho_{index}")
        self._epigraphs.append(_Epigraph(var, guess, upper, leaves, kids))
        return _Term(var, guess, index)

    def _write_epigraphs(self, robustness: ca.SX) -> None:
        """Variables and rows of the epigraph nodes, merging every node read by one other
        epigraph node only (and by no expression) into that reader: children first (the
        creation order), so each merged node's leaves are copied once, into one reader."""
        nodes = self._epigraphs
        leaves = [e for node in nodes for e in node.leaves]
        read_by_expr = {v.element_hash() for v in ca.symvar(ca.vertcat(robustness, *leaves))}
        merged: dict[int, tuple[list[ca.SX], float]] = {}
        for index, node in enumerate(nodes):
            flat, upper = list(node.leaves), node.upper
            for kid in node.kids:
                if kid in merged:
                    kid_leaves, kid_upper = merged.pop(kid)
                    flat += kid_leaves
                    upper = min(upper, kid_upper)
                else:
                    flat.append(nodes[kid].var)
            used = node.var.element_hash() in read_by_expr
            if node.readers == 1 and not used:
                merged[index] = (flat, upper)
            else:
                self._write_epigraph(node, flat, upper)

    def _write_epigraph(self, node: _Epigraph, children: list[ca.SX], upper: float) -> None:
        self._add_w(node.var, node.guess, -math.inf, upper)
        self._add_g(node.var - ca.vertcat(*children), -math.inf, 0.0)

    def _simplex(self, children: ca.SX, guesses: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Per row, ``sum lambda_i child_i`` with ``lambda`` in the simplex; and its guess."""
        lam = ca.SX.sym(f"lambda_{self._n_w}", *children.shape)
        high = _row_extreme(guesses, ca.fmax, ca.mmax)
        self._add_w(ca.vec(lam), ca.vec(_one_hot_argmax(guesses, high)), 0.0, 1.0)
        self._add_g(ca.sum2(lam) - 1.0, 0.0, 0.0)
        return ca.sum2(lam * children), high

    # --- collected problem pieces, as blocks (an SX column and one bound pair for all of it)

    def _add_w(self, var: ca.SX, guess: ca.SX, lower: float, upper: float) -> None:
        self._w.append((var, guess, lower, upper))
        self._n_w += var.numel()

    def _add_g(self, expr: ca.SX, lower: float, upper: float) -> None:
        self._g.append((expr, lower, upper))

    def result(self, robustness: ca.SX) -> Encoding:
        self._write_epigraphs(robustness)
        w, w_guess, lbw, ubw = _stack(self._w, 2)
        g, lbg, ubg = _stack(self._g, 1)
        return Encoding(
            robustness=ca.SX(robustness),
            w=w,
            lbw=lbw,
            ubw=ubw,
            g=g,
            lbg=lbg,
            ubg=ubg,
            w_guess=w_guess,
            min_encoding=self.min_encoding,
            max_encoding=self.max_encoding,
            k=self.k,
            smooth_max=self.smooth_max,
            outlined=tuple(self._outlined),
        )


def sample_values(
    outlined: Sequence[Outlined], columns: Mapping[str, ca.SX], k: float, smooth_max: str
) -> ca.SX:
    """The values of outlined nodes at one sample, from one sample of each signal (SX
    scalars): what the symbols of :class:`Outlined` stand for, the same formulas as the flat
    encoding's."""
    values = []
    for item in outlined:
        margins = ca.horzcat(*[c.margin(columns, ca.fabs) for c in item.node.operands])
        values.append(_smooth_of(item.node, margins, k, smooth_max))
    return ca.vertcat(ca.SX(0, 1), *values)


def _smooth_of(node: And | Or, margins: ca.SX, k: float, smooth_max: str) -> ca.SX:
    if isinstance(node, And):
        return soft_min(margins, k)
    return _SMOOTH_MAX[smooth_max](margins, k)


class _Chain:
    """The inner operation of until / release over a growing prefix, as a chain of binary nodes.

    Exact for the epigraph min and the bilinear max, and for the soft-min too: log-sum-exp is
    associative, so the chain equals the flat soft-min over the prefix.
    """

    def __init__(self, combine: Callable[[list[_Term]], _Term]) -> None:
        self.combine = combine
        self.prefix: _Term | None = None

    def add(self, term: _Term) -> None:
        self.prefix = term if self.prefix is None else self.combine([self.prefix, term])

    def close(self, term: _Term) -> _Term:
        """The inner operation over ``term`` and the prefix so far."""
        return term if self.prefix is None else self.combine([term, self.prefix])


class _SmoothMaxPrefix:
    """A flat smooth max over a growing prefix (the inner max of release), kept as sums.

    The smooth max is not associative, so a chain of binary nodes would not be the flat formula
    that the numpy semantics uses. Keeping the stabilised sums ``sum e^{k(r - M)}`` and
    ``sum r e^{k(r - M)}`` with the running max ``M`` gives the flat value exactly, with a
    constant number of nodes per step.
    """

    def __init__(self, k: float, kind: str) -> None:
        self.k = k
        self.kind = kind
        self.sums: tuple[_Sums, _Sums | None] | None = None  # for expr and guess (None: same)

    def add(self, term: _Term) -> None:
        self.sums = self._plus(term)

    def close(self, term: _Term) -> _Term:
        if self.sums is None:
            return term
        expr_sums, guess_sums = self._plus(term)
        expr = expr_sums.value(self.kind, self.k)
        return _Term(expr, expr if guess_sums is None else guess_sums.value(self.kind, self.k))

    def _plus(self, term: _Term) -> tuple[_Sums, _Sums | None]:
        shared = term.guess is term.expr and (self.sums is None or self.sums[1] is None)
        if self.sums is None:
            return _Sums.of(term.expr), None if shared else _Sums.of(term.guess)
        expr_sums, guess_sums = self.sums
        guess_sums = guess_sums or expr_sums
        return (
            expr_sums.plus(term.expr, self.k),
            None if shared else guess_sums.plus(term.guess, self.k),
        )


class _Sums(NamedTuple):
    """Stabilised sums of a flat smooth max: running max, ``sum e^{k(r-M)}``, ``sum r e^{..}``."""

    high: ca.SX
    weights: ca.SX
    weighted: ca.SX
    count: int

    @staticmethod
    def of(value: ca.SX) -> _Sums:
        return _Sums(value, ca.SX(1.0), value, 1)

    def plus(self, value: ca.SX, k: float) -> _Sums:
        high = ca.fmax(self.high, value)
        old = ca.exp(k * (self.high - high))
        new = ca.exp(k * (value - high))
        return _Sums(
            high, self.weights * old + new, self.weighted * old + value * new, self.count + 1
        )

    def value(self, kind: str, k: float) -> ca.SX:
        if kind == "boltzmann":
            return self.weighted / self.weights
        return self.high + (ca.log(self.weights) - math.log(self.count)) / k


def _smooth(parts: list[_Term], combine: Callable[[ca.SX], ca.SX]) -> _Term:
    """An expression node (all-constant parts fold to a constant through SX arithmetic)."""
    if len(parts) == 1:
        return parts[0]
    expr = combine(ca.horzcat(*[p.expr for p in parts]))
    if all(p.guess is p.expr for p in parts):  # no auxiliary variable below: guess = value
        return _Term(expr, expr)
    return _Term(expr, combine(ca.horzcat(*[p.guess for p in parts])))


def _split(terms: list[_Term]) -> tuple[list[ca.SX], list[_Term]]:
    consts = [t.expr for t in terms if t.expr.is_constant()]
    syms = [t for t in terms if not t.expr.is_constant()]
    return consts, syms


def _const(value: ca.SX) -> _Term:
    return _Term(value, value)


def _one_hot_argmax(values: ca.SX, high: ca.SX) -> ca.SX:
    """Per row, simplex weights ``e_j`` for the first ``j`` attaining the row max ``high``."""
    is_max = ca.ge(values, _spread(high, values))
    taken = ca.cumsum(is_max, 1) - is_max  # how many maxima come before each entry
    return is_max * ca.eq(taken, 0)


def _stack(blocks: list[tuple], n_sx: int) -> tuple:
    """Concatenate blocks ``(sx_1 .. sx_n, lower, upper)`` into columns and bound arrays."""
    if not blocks:
        empty = np.zeros(0)
        return (*([ca.SX(0, 1)] * n_sx), empty, empty)
    columns = [ca.vertcat(*[b[idx] for b in blocks]) for idx in range(n_sx)]
    sizes = [b[0].numel() for b in blocks]
    lower = np.repeat([b[n_sx] for b in blocks], sizes).astype(float)
    upper = np.repeat([b[n_sx + 1] for b in blocks], sizes).astype(float)
    return (*columns, lower, upper)
