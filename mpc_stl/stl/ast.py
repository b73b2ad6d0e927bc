"""The STL formula tree: arithmetic expressions, predicates and temporal operators.

Nodes are small frozen dataclasses. Python operators build formulas (``a & b``, ``a | b``,
``~a``, ``a >> b`` for implication); ``str(formula)`` prints text that ``parse`` reads back.
Interval bounds are in seconds; ``b=None`` means unbounded (the rest of the signal).
Every evaluator (numpy semantics, CasADi encoding) works on the negation normal form
``formula.nnf()``, where ``Not`` only survives around nothing: predicates absorb it exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

from mpc_stl.errors import SpecError
from mpc_stl.validate import MAX_FORMULA_DEPTH, MAX_FORMULA_NODES, is_real


def _word(node: object) -> str:
    name = type(node).__name__
    word = {"BinOp": "arithmetic", "Neg": "unary minus", "Predicate": "comparison"}.get(name)
    return word or repr(name.lower())


def _measure(node: object, parts: tuple) -> None:
    """Store the nesting depth and tree size of a new node (its parts are measured already), and
    refuse a node beyond the limits: then no walk over any formula can run into Python's
    recursion limit or take exponential time on shared sub-formulas."""
    depth = 1 + max((p._depth for p in parts), default=0)
    size = 1 + sum(p._size for p in parts)
    if depth > MAX_FORMULA_DEPTH:
        raise SpecError(
            f"formula nested too deeply: {_word(node)} at depth {depth} (levels of operators "
            f"and arithmetic, definitions expanded); the limit is {MAX_FORMULA_DEPTH}"
        )
    if size > MAX_FORMULA_NODES:
        raise SpecError(
            f"formula too large: {size} nodes (every use of a definition counted); the limit "
            f"is {MAX_FORMULA_NODES}"
        )
    object.__setattr__(node, "_depth", depth)
    object.__setattr__(node, "_size", size)


# --------------------------------------------------------------------------- expressions


class _Tree:
    """Depth and size of a tree node, set once when the node is built (nothing walks the
    tree to ask)."""

    _depth: ClassVar[int] = 1
    _size: ClassVar[int] = 1

    @property
    def depth(self) -> int:
        """Nesting depth of the tree, arithmetic included (a leaf is 1; at most
        ``MAX_FORMULA_DEPTH``)."""
        return self._depth

    @property
    def size(self) -> int:
        """Nodes of the tree, arithmetic included, shared sub-trees counted at every use."""
        return self._size


class Expr(_Tree):
    """An arithmetic expression over signals; ``apply`` evaluates it with any array type."""

    precedence: ClassVar[int] = 100

    def signals(self) -> frozenset[str]:
        raise NotImplementedError

    def apply(self, values: dict, abs_fn) -> object:
        """Evaluate with ``values[name]`` as leaves (numpy arrays or CasADi SX) and ``abs_fn``."""
        raise NotImplementedError

    def is_constant(self) -> bool:
        return not self.signals()

    # arithmetic sugar, so predicates can be built in Python: Var("x") - 3 > Var("y")
    def __add__(self, other: Expr | float) -> Expr:
        return BinOp("+", self, as_expr(other))

    def __radd__(self, other: float) -> Expr:
        return BinOp("+", as_expr(other), self)

    def __sub__(self, other: Expr | float) -> Expr:
        return BinOp("-", self, as_expr(other))

    def __rsub__(self, other: float) -> Expr:
        return BinOp("-", as_expr(other), self)

    def __mul__(self, other: Expr | float) -> Expr:
        return BinOp("*", self, as_expr(other))

    def __rmul__(self, other: float) -> Expr:
        return BinOp("*", as_expr(other), self)

    def __truediv__(self, other: Expr | float) -> Expr:
        return BinOp("/", self, as_expr(other))

    def __neg__(self) -> Expr:
        return Neg(self)

    def __abs__(self) -> Expr:
        return Abs(self)

    def __lt__(self, other: Expr | float) -> Predicate:  # type: ignore[override]
        return Predicate(self, "<", as_expr(other))

    def __le__(self, other: Expr | float) -> Predicate:  # type: ignore[override]
        return Predicate(self, "<=", as_expr(other))

    def __gt__(self, other: Expr | float) -> Predicate:  # type: ignore[override]
        return Predicate(self, ">", as_expr(other))

    def __ge__(self, other: Expr | float) -> Predicate:  # type: ignore[override]
        return Predicate(self, ">=", as_expr(other))


def as_expr(value: Expr | float | int) -> Expr:
    if isinstance(value, Expr):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"expected an expression or a number, got {value!r}")
    return Const(float(value))


@dataclass(frozen=True, eq=True)
class Var(Expr):
    name: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise SpecError(f"a signal name must be a non-empty string, got {self.name!r:.60}")

    def signals(self) -> frozenset[str]:
        return frozenset({self.name})

    def apply(self, values: dict, abs_fn) -> object:
        return values[self.name]

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True, eq=True)
class Const(Expr):
    value: float

    def signals(self) -> frozenset[str]:
        return frozenset()

    def apply(self, values: dict, abs_fn) -> object:
        return self.value

    def __str__(self) -> str:
        return repr(self.value) if self.value >= 0 else f"({self.value!r})"


_BINOP_PRECEDENCE = {"+": 1, "-": 1, "*": 2, "/": 2}


@dataclass(frozen=True, eq=True)
class BinOp(Expr):
    op: str
    left: Expr
    right: Expr

    def __post_init__(self) -> None:
        if self.op not in _BINOP_PRECEDENCE:
            raise ValueError(f"unknown arithmetic operator {self.op!r}")
        _measure(self, (_expr(self.left), _expr(self.right)))

    @property
    def precedence(self) -> int:  # type: ignore[override]
        return _BINOP_PRECEDENCE[self.op]

    def signals(self) -> frozenset[str]:
        return self.left.signals() | self.right.signals()

    def apply(self, values: dict, abs_fn) -> object:
        a = self.left.apply(values, abs_fn)
        b = self.right.apply(values, abs_fn)
        if self.op == "+":
            return a + b
        if self.op == "-":
            return a - b
        if self.op == "*":
            return a * b
        return a / b

    def __str__(self) -> str:
        left = _wrap(self.left, self.precedence, strict=False)
        right = _wrap(self.right, self.precedence, strict=True)  # x + (y + z) stays a tree
        return f"{left} {self.op} {right}"


@dataclass(frozen=True, eq=True)
class Neg(Expr):
    operand: Expr
    precedence: ClassVar[int] = 3

    def __post_init__(self) -> None:
        _measure(self, (_expr(self.operand),))

    def signals(self) -> frozenset[str]:
        return self.operand.signals()

    def apply(self, values: dict, abs_fn) -> object:
        return -self.operand.apply(values, abs_fn)

    def __str__(self) -> str:
        return f"-{_wrap(self.operand, self.precedence, strict=True)}"


@dataclass(frozen=True, eq=True)
class Abs(Expr):
    operand: Expr

    def __post_init__(self) -> None:
        _measure(self, (_expr(self.operand),))

    def signals(self) -> frozenset[str]:
        return self.operand.signals()

    def apply(self, values: dict, abs_fn) -> object:
        return abs_fn(self.operand.apply(values, abs_fn))

    def __str__(self) -> str:
        return f"abs({self.operand})"


def _expr(value: object) -> Expr:
    if not isinstance(value, Expr):
        raise SpecError(f"expected an arithmetic expression, got {type(value).__name__}")
    return value


def _formula(value: object) -> Formula:
    if not isinstance(value, Formula):
        raise SpecError(f"expected an STL formula, got {type(value).__name__}")
    return value


def _wrap(expr: Expr, parent: int, strict: bool) -> str:
    inner = str(expr)
    if expr.precedence < parent or (strict and expr.precedence == parent):
        return f"({inner})"
    return inner


# --------------------------------------------------------------------------- formulas


def _fmt_time(value: float) -> str:
    whole = float(value).is_integer() and abs(value) < 1e15  # no 300-digit integers
    return repr(int(value)) if whole else repr(float(value))


def _fmt_interval(a: float, b: float | None) -> str:
    if b is None and a == 0:
        return ""
    if b is None:
        return f"[{_fmt_time(a)},inf]"
    return f"[{_fmt_time(a)},{_fmt_time(b)}]"


class Formula(_Tree):
    """Base of all STL nodes: combinators and metadata (evaluation: ``mpc_stl.stl.robustness``)."""

    # --- combinators
    def __and__(self, other: Formula) -> Formula:
        return And((*_flatten(self, And), *_flatten(other, And)))

    def __or__(self, other: Formula) -> Formula:
        return Or((*_flatten(self, Or), *_flatten(other, Or)))

    def __invert__(self) -> Formula:
        return Not(self)

    def __rshift__(self, other: Formula) -> Formula:
        return Implies(self, other)

    def implies(self, other: Formula) -> Formula:
        return Implies(self, other)

    # --- metadata
    def children(self) -> tuple[Formula, ...]:
        return ()

    @cached_property  # a formula is immutable; planners ask for its signals at every plan
    def signals(self) -> frozenset[str]:
        """Names of all signals the formula reads."""
        out: frozenset[str] = frozenset()
        for child in self.children():
            out |= child.signals
        return out

    @property
    def horizon(self) -> float:
        """Seconds of signal the formula needs after the evaluation time (unbounded: 0 + rest)."""
        return max((c.horizon for c in self.children()), default=0.0)

    @property
    def bounded(self) -> bool:
        """False when some temporal operator is unbounded (it then reads the rest of the signal)."""
        return all(c.bounded for c in self.children())

    def nnf(self) -> Formula:
        """Negation normal form: negations pushed into predicates (exact for robustness)."""
        raise NotImplementedError

    def negated_nnf(self) -> Formula:
        """NNF of ``not self``."""
        raise NotImplementedError


def _flatten(formula: Formula, kind: type) -> tuple[Formula, ...]:
    return formula.children() if type(formula) is kind else (formula,)


_FLIP = {"<": ">=", "<=": ">", ">": "<=", ">=": "<"}


@dataclass(frozen=True)
class Predicate(Formula):
    """``lhs op rhs``; robustness ``rhs - lhs`` for ``<``/``<=``, ``lhs - rhs`` for ``>``/``>=``."""

    lhs: Expr
    op: str
    rhs: Expr

    def __post_init__(self) -> None:
        if self.op not in _FLIP:
            raise ValueError(f"unknown comparison {self.op!r}")
        _measure(self, (_expr(self.lhs), _expr(self.rhs)))

    @cached_property
    def signals(self) -> frozenset[str]:
        return self.lhs.signals() | self.rhs.signals()

    def margin(self, values: dict, abs_fn) -> object:
        """The signed margin (robustness) of the predicate, for arrays or CasADi symbols."""
        lhs = self.lhs.apply(values, abs_fn)
        rhs = self.rhs.apply(values, abs_fn)
        return rhs - lhs if self.op in ("<", "<=") else lhs - rhs

    def nnf(self) -> Formula:
        return self

    def negated_nnf(self) -> Formula:
        return Predicate(self.lhs, _FLIP[self.op], self.rhs)

    def __str__(self) -> str:
        return f"{self.lhs} {self.op} {self.rhs}"


@dataclass(frozen=True)
class Not(Formula):
    child: Formula

    def __post_init__(self) -> None:
        _measure(self, (_formula(self.child),))

    def children(self) -> tuple[Formula, ...]:
        return (self.child,)

    def nnf(self) -> Formula:
        return self.child.negated_nnf()

    def negated_nnf(self) -> Formula:
        return self.child.nnf()

    def __str__(self) -> str:
        return f"not ({self.child})"


@dataclass(frozen=True)
class And(Formula):
    operands: tuple[Formula, ...]

    def __post_init__(self) -> None:
        if isinstance(self.operands, list):
            object.__setattr__(self, "operands", tuple(self.operands))
        if not isinstance(self.operands, tuple) or len(self.operands) < 1:
            raise SpecError("'and' needs a tuple of at least one operand")
        _measure(self, tuple(_formula(c) for c in self.operands))

    def children(self) -> tuple[Formula, ...]:
        return self.operands

    def nnf(self) -> Formula:
        return And(tuple(c.nnf() for c in self.operands))

    def negated_nnf(self) -> Formula:
        return Or(tuple(c.negated_nnf() for c in self.operands))

    def __str__(self) -> str:
        return " and ".join(f"({c})" for c in self.operands)


@dataclass(frozen=True)
class Or(Formula):
    operands: tuple[Formula, ...]

    def __post_init__(self) -> None:
        if isinstance(self.operands, list):
            object.__setattr__(self, "operands", tuple(self.operands))
        if not isinstance(self.operands, tuple) or len(self.operands) < 1:
            raise SpecError("'or' needs a tuple of at least one operand")
        _measure(self, tuple(_formula(c) for c in self.operands))

    def children(self) -> tuple[Formula, ...]:
        return self.operands

    def nnf(self) -> Formula:
        return Or(tuple(c.nnf() for c in self.operands))

    def negated_nnf(self) -> Formula:
        return And(tuple(c.negated_nnf() for c in self.operands))

    def __str__(self) -> str:
        return " or ".join(f"({c})" for c in self.operands)


@dataclass(frozen=True)
class Implies(Formula):
    left: Formula
    right: Formula

    def __post_init__(self) -> None:
        _measure(self, (_formula(self.left), _formula(self.right)))

    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    def nnf(self) -> Formula:
        return Or((self.left.negated_nnf(), self.right.nnf()))

    def negated_nnf(self) -> Formula:
        return And((self.left.nnf(), self.right.negated_nnf()))

    def __str__(self) -> str:
        return f"({self.left}) implies ({self.right})"


def _check_interval(a: float, b: float | None) -> None:
    if not (is_real(a) and math.isfinite(a) and a >= 0):
        raise SpecError(f"interval lower bound must be a finite number >= 0, got {a!r:.40}")
    if b is not None and not (is_real(b) and math.isfinite(b) and b >= a):
        raise SpecError(f"interval [{a!r:.40}, {b!r:.40}] must have upper bound >= lower bound")


@dataclass(frozen=True)
class _Temporal(Formula):
    """Shared metadata of the unary temporal operators."""

    child: Formula
    a: float = 0.0
    b: float | None = None

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)
        _measure(self, (_formula(self.child),))

    def children(self) -> tuple[Formula, ...]:
        return (self.child,)

    @property
    def horizon(self) -> float:
        end = self.a if self.b is None else self.b
        return end + self.child.horizon

    @property
    def bounded(self) -> bool:
        return self.b is not None and self.child.bounded


@dataclass(frozen=True)
class Always(_Temporal):
    def nnf(self) -> Formula:
        return Always(self.child.nnf(), self.a, self.b)

    def negated_nnf(self) -> Formula:
        return Eventually(self.child.negated_nnf(), self.a, self.b)

    def __str__(self) -> str:
        return f"always{_fmt_interval(self.a, self.b)}({self.child})"


@dataclass(frozen=True)
class Eventually(_Temporal):
    def nnf(self) -> Formula:
        return Eventually(self.child.nnf(), self.a, self.b)

    def negated_nnf(self) -> Formula:
        return Always(self.child.negated_nnf(), self.a, self.b)

    def __str__(self) -> str:
        return f"eventually{_fmt_interval(self.a, self.b)}({self.child})"


@dataclass(frozen=True)
class _Binary(Formula):
    left: Formula
    right: Formula
    a: float = 0.0
    b: float | None = None

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)
        _measure(self, (_formula(self.left), _formula(self.right)))

    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @property
    def horizon(self) -> float:
        end = self.a if self.b is None else self.b
        return end + max(self.left.horizon, self.right.horizon)

    @property
    def bounded(self) -> bool:
        return self.b is not None and self.left.bounded and self.right.bounded


@dataclass(frozen=True)
class Until(_Binary):
    """``left until[a,b] right`` with rtamt's discrete-time convention (see DESIGN.md).

    ``r(t) = max_{t' in [t+a, t+b]} min(r_right(t'), min_{t'' in [t, t'-1]} r_left(t''))``.
    """

    def nnf(self) -> Formula:
        return Until(self.left.nnf(), self.right.nnf(), self.a, self.b)

    def negated_nnf(self) -> Formula:
        return Release(self.left.negated_nnf(), self.right.negated_nnf(), self.a, self.b)

    def __str__(self) -> str:
        return f"({self.left}) until{_fmt_interval(self.a, self.b)} ({self.right})"


@dataclass(frozen=True)
class Release(_Binary):
    """The dual of until, only produced by ``nnf``: ``not((not left) until (not right))``.

    ``r(t) = min_{t' in [t+a, t+b]} max(r_right(t'), max_{t'' in [t, t'-1]} r_left(t''))``.
    """

    def nnf(self) -> Formula:
        return Release(self.left.nnf(), self.right.nnf(), self.a, self.b)

    def negated_nnf(self) -> Formula:
        return Until(self.left.negated_nnf(), self.right.negated_nnf(), self.a, self.b)

    def __str__(self) -> str:
        return str(Not(Until(Not(self.left), Not(self.right), self.a, self.b)))
