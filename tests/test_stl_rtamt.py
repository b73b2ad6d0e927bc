"""``space`` robustness at t = 0 equals rtamt's offline discrete-time robustness.

A seeded generator builds formulas with every operator (until included), nested intervals and
arithmetic predicates with ``abs``; each gets signals long enough for its horizon. Unbounded
operators only wrap children with zero horizon: past the end of the signal rtamt pads bounded
windows with truncated values, which is not our reference.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

from mpc_stl.stl import (
    Abs,
    Always,
    And,
    BinOp,
    Const,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Predicate,
    Until,
    Var,
    parse,
    robustness,
)

rtamt = pytest.importorskip("rtamt")

NAMES = ("x", "y", "z")
N_FORMULAS = 150


def random_expr(rng: random.Random, depth: int):
    if depth == 0 or rng.random() < 0.3:
        return Var(rng.choice(NAMES)) if rng.random() < 0.7 else Const(round(rng.uniform(-2, 2), 3))
    kind = rng.choice(["+", "-", "*", "/", "abs", "neg"])
    if kind == "abs":
        return Abs(random_expr(rng, depth - 1))
    if kind == "neg":  # rtamt has no unary minus on signals
        return 0.0 - Var(rng.choice(NAMES))
    if kind == "/":  # never divide by zero
        return BinOp("/", random_expr(rng, depth - 1), Abs(Var(rng.choice(NAMES))) + 1.0)
    return BinOp(kind, random_expr(rng, depth - 1), random_expr(rng, depth - 1))


def random_formula(rng: random.Random, depth: int, dt: float) -> Formula:
    """A formula whose longest branch has ``depth`` operators above its predicates."""
    if depth == 0:
        return Predicate(
            random_expr(rng, 2), rng.choice(["<", "<=", ">", ">="]), random_expr(rng, 1)
        )
    kind = rng.choice(["not", "and", "or", "implies", "always", "eventually", "until"])
    child = random_formula(rng, depth - 1, dt)
    other = random_formula(rng, rng.randint(0, depth - 1), dt)
    if kind == "not":
        return Not(child)
    if kind in ("and", "or"):
        extra = [
            random_formula(rng, rng.randint(0, depth - 1), dt) for _ in range(rng.randint(0, 1))
        ]
        return (And if kind == "and" else Or)((child, other, *extra))
    if kind == "implies":
        return Implies(child, other)
    unbounded = rng.random() < 0.2 and child.horizon == 0 and other.horizon == 0
    lo = rng.randint(0, 3)
    a, b = (0.0, None) if unbounded else (round(lo * dt, 12), round(rng.randint(lo, 4) * dt, 12))
    if kind == "until":
        return Until(child, other, a, b)
    return (Always if kind == "always" else Eventually)(child, a, b)


def rtamt_text(node) -> str:
    """rtamt syntax with every arithmetic operation parenthesised (rtamt's own arithmetic
    precedence is ambiguous: ``0 - x + x`` reads as ``0 - (x + x)``)."""
    if isinstance(node, Var | Const):
        return str(node)
    if isinstance(node, BinOp):
        return f"({rtamt_text(node.left)} {node.op} {rtamt_text(node.right)})"
    if isinstance(node, Abs):
        return f"abs({rtamt_text(node.operand)})"
    if isinstance(node, Predicate):
        return f"{rtamt_text(node.lhs)} {node.op} {rtamt_text(node.rhs)}"
    if isinstance(node, Not):
        return f"not ({rtamt_text(node.child)})"
    if isinstance(node, And | Or):
        joiner = " and " if isinstance(node, And) else " or "
        return joiner.join(f"({rtamt_text(c)})" for c in node.operands)
    if isinstance(node, Implies):
        return f"({rtamt_text(node.left)}) implies ({rtamt_text(node.right)})"
    interval = "" if node.b is None else f"[{node.a!r}:{node.b!r}]"
    if isinstance(node, Until):
        return f"({rtamt_text(node.left)}) until{interval} ({rtamt_text(node.right)})"
    name = "always" if isinstance(node, Always) else "eventually"
    return f"{name}{interval}({rtamt_text(node.child)})"


def rtamt_robustness(formula: Formula, signals: dict[str, np.ndarray], dt: float) -> float:
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in signals:
        spec.declare_var(name, "float")
    spec.spec = rtamt_text(formula)
    spec.set_sampling_period(dt, "s", 0.1)
    spec.parse()
    n = len(signals["x"])
    data = {"time": list(np.arange(n) * dt), **{k: list(v) for k, v in signals.items()}}
    return float(spec.evaluate(data)[0][1])


def node_types(node) -> set[type]:
    """Types of every formula and expression node below ``node``."""
    if isinstance(node, Predicate):
        kids = (node.lhs, node.rhs)
    elif isinstance(node, BinOp):
        kids = (node.left, node.right)
    elif isinstance(node, Abs):
        kids = (node.operand,)
    else:
        kids = node.children() if isinstance(node, Formula) else ()
    return {type(node)}.union(*(node_types(k) for k in kids))


@pytest.mark.parametrize("dt", [1.0, 0.1])
def test_space_equals_rtamt_on_random_formulas(dt: float) -> None:
    rng = random.Random(20240 + int(10 * dt))
    values = np.random.default_rng(int(10 * dt))
    seen: set[type] = set()
    unbounded = 0
    for _ in range(N_FORMULAS):
        formula = random_formula(rng, rng.randint(4, 5), dt)
        seen |= node_types(formula)
        unbounded += not formula.bounded
        n = round(formula.horizon / dt) + 2 + rng.randint(0, 3)  # rtamt needs 2 samples
        signals = {name: values.normal(scale=2.0, size=n) for name in NAMES}
        ours = robustness(formula, signals, dt)
        assert ours == pytest.approx(rtamt_robustness(formula, signals, dt), abs=1e-9), str(formula)
    assert {Not, And, Or, Implies, Always, Eventually, Until, Abs, BinOp} <= seen
    assert unbounded > 0


def test_space_equals_rtamt_on_parsed_text_with_long_windows() -> None:
    formula = parse(
        "always[0.5,3](eventually[0,1.2](x > abs(y)) or (x < 0.5) until[0.3,2] (y > 0)) "
        "and eventually[1,2.5](not (z > 1) -> always[0,0.8](x - y >= -1))"
    )
    values = np.random.default_rng(7)
    dt = 0.1
    n = round(formula.horizon / dt) + 1
    signals = {name: values.normal(size=n) for name in NAMES}
    assert robustness(formula, signals, dt) == pytest.approx(
        rtamt_robustness(formula, signals, dt), abs=1e-9
    )
