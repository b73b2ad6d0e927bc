"""Exact rewrites that make a formula friendlier to gradient-based solvers.

``split_abs`` removes the kink of ``abs`` in predicates: ``abs(e) < r`` has robustness
``r - |e| = min(r - e, r + e)``, so it equals ``(e < r) and (-e < r)``; likewise ``abs(e) > r``
equals ``(e > r) or (-e > r)``. Space robustness is unchanged, but each piece is smooth, so the
epigraph / smooth-max encodings replace a non-differentiable point (where optima of "be at the
centre of a box" sit) by constraints IPOPT handles well.
"""

from __future__ import annotations

from mpc_stl.stl.ast import (
    Abs,
    Always,
    And,
    Eventually,
    Expr,
    Formula,
    Neg,
    Or,
    Predicate,
    Release,
    Until,
)

_UPPER = ("<", "<=")  # margin = rhs - lhs


def _split_predicate(node: Predicate) -> Formula:
    lhs, op, rhs = node.lhs, node.op, node.rhs
    if isinstance(rhs, Abs) and not _has_abs(lhs):  # r op |e|  ->  |e| flipped-op r
        flipped = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}[op]
        return _split_predicate(Predicate(rhs, flipped, lhs))
    if not isinstance(lhs, Abs) or _has_abs(rhs) or _has_abs(lhs.operand):
        return node
    e = lhs.operand
    pieces = (Predicate(e, op, rhs), Predicate(Neg(e), op, rhs))
    return And(pieces) if op in _UPPER else Or(pieces)


def _has_abs(expr: Expr) -> bool:
    if isinstance(expr, Abs):
        return True
    return any(_has_abs(getattr(expr, f)) for f in ("left", "right", "operand") if hasattr(expr, f))


def split_abs(formula: Formula) -> Formula:
    """The negation normal form of ``formula`` with ``abs`` predicates split (see module doc)."""
    return _rewrite(formula.nnf())


def _rewrite(node: Formula) -> Formula:
    if isinstance(node, Predicate):
        return _split_predicate(node)
    if isinstance(node, And | Or):
        return type(node)(tuple(_rewrite(c) for c in node.operands))
    if isinstance(node, Always | Eventually):
        return type(node)(_rewrite(node.child), node.a, node.b)
    if isinstance(node, Until | Release):
        return type(node)(_rewrite(node.left), _rewrite(node.right), node.a, node.b)
    raise TypeError(f"unexpected node in negation normal form: {node!r}")
