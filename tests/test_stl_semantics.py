"""Numpy semantics: vectorised traces against a literal per-sample reference, the smooth and
Varnai properties, hand-computed values, and bad-input errors."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc_stl.errors import SignalError, SpecError
from mpc_stl.stl import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Predicate,
    Release,
    Until,
    Var,
    parse,
    robustness,
    semantics,
    trace,
    windows,
)
from mpc_stl.stl.semantics import (
    IncrementalRobustness,
    boltzmann_max,
    lse_max,
    soft_min,
    space_max,
    space_min,
    varnai_and,
    varnai_or,
)
from mpc_stl.stl.windows import until_extreme

# --------------------------------------------------------------------------- literal reference

LITERAL = {
    "space": (min, max),
    "smooth": (
        lambda r, k: -math.log(sum(math.exp(-k * x) for x in r)) / k,
        lambda r, k: sum(x * math.exp(k * x) for x in r) / sum(math.exp(k * x) for x in r),
    ),
    "lse": (
        None,
        lambda r, k: math.log(sum(math.exp(k * x) for x in r)) / k - math.log(len(r)) / k,
    ),
}


def literal_varnai_and(r: list[float], nu: float) -> float:
    """The paper's Eq. 3-4, written exactly as printed."""
    r_min = min(r)
    if r_min == 0:
        return 0.0
    rho = [(x - r_min) / r_min for x in r]
    if r_min < 0:
        num = sum(r_min * math.exp(p) * math.exp(nu * p) for p in rho)
        return num / sum(math.exp(nu * p) for p in rho)
    return sum(x * math.exp(-nu * p) for x, p in zip(r, rho, strict=True)) / sum(
        math.exp(-nu * p) for p in rho
    )


def literal_ops(semantics: str, params: dict):
    if semantics == "space":
        return min, max
    if semantics == "varnai":
        nu = params["nu"]
        return (lambda r: literal_varnai_and(r, nu)), (
            lambda r: -literal_varnai_and([-x for x in r], nu)
        )
    k = params["k"]
    soft_max = LITERAL["lse" if params.get("smooth_max") == "lse" else "smooth"][1]
    return (lambda r: LITERAL["smooth"][0](r, k)), (lambda r: soft_max(r, k))


def steps(node: Formula) -> int:
    return round(node.horizon)  # dt = 1 in the reference


def reference(node: Formula, signals: dict, n: int, t: int, conj, disj) -> float:
    """Robustness at sample ``t`` straight from the definitions (dt = 1, one sample at a time)."""
    if isinstance(node, Predicate):
        return float(np.broadcast_to(node.margin(signals, np.abs), (n,))[t])
    if isinstance(node, And | Or):
        values = [reference(c, signals, n, t, conj, disj) for c in node.operands]
        return (conj if isinstance(node, And) else disj)(values)
    lo = int(node.a)
    if isinstance(node, Always | Eventually):
        hi = int(node.b) if node.b is not None else n - 1 - steps(node.child) - t
        values = [reference(node.child, signals, n, t + j, conj, disj) for j in range(lo, hi + 1)]
        return (disj if isinstance(node, Eventually) else conj)(values)
    last = (
        int(node.b) if node.b is not None else n - 1 - max(steps(node.left), steps(node.right)) - t
    )
    inner, outer = (disj, conj) if isinstance(node, Release) else (conj, disj)
    terms = []
    for j in range(lo, last + 1):
        values = [reference(node.right, signals, n, t + j, conj, disj)]
        values += [reference(node.left, signals, n, t + i, conj, disj) for i in range(j)]
        terms.append(inner(values))
    return outer(terms)


# --------------------------------------------------------------------------- strategies

NAMES = ("x", "y")
names = st.sampled_from(NAMES)
exprs = st.one_of(
    names.map(Var),
    st.builds(lambda a, b: Var(a) - Var(b), names, names),
    names.map(lambda a: abs(Var(a))),
    names.map(lambda a: -Var(a)),
    st.builds(lambda a, c: Var(a) * c, names, st.sampled_from([0.5, -2.0])),
)
predicates = st.builds(
    Predicate,
    exprs,
    st.sampled_from(["<", "<=", ">", ">="]),
    st.sampled_from([0.0, 0.5, -1.0]).map(Const),
)
intervals = st.one_of(
    st.just((0.0, None)),
    st.tuples(st.integers(0, 2), st.integers(0, 3)).map(
        lambda p: (float(p[0]), float(p[0] + p[1]))
    ),
)


def _extend(kids):
    return st.one_of(
        st.builds(Not, kids),
        st.lists(kids, min_size=1, max_size=3).map(lambda ops: And(tuple(ops))),
        st.lists(kids, min_size=1, max_size=3).map(lambda ops: Or(tuple(ops))),
        st.builds(Implies, kids, kids),
        st.builds(lambda c, i: Always(c, *i), kids, intervals),
        st.builds(lambda c, i: Eventually(c, *i), kids, intervals),
        st.builds(lambda a, b, i: Until(a, b, *i), kids, kids, intervals),
    )


formulas = st.recursive(predicates, _extend, max_leaves=5)
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def draw_signals(data, formula: Formula, dt: float = 1.0, bound: float = 3.0) -> dict:
    n = round(formula.horizon / dt) + 1 + data.draw(st.integers(0, 4))
    value = st.floats(-bound, bound, allow_nan=False, allow_subnormal=False)
    return {name: np.array(data.draw(st.lists(value, min_size=n, max_size=n))) for name in NAMES}


# --------------------------------------------------------------------------- traces


@pytest.mark.parametrize(
    ("semantics", "params"),
    [
        ("space", {}),
        ("smooth", {"k": 3.0}),
        ("smooth", {"k": 3.0, "smooth_max": "lse"}),
        ("varnai", {"nu": 2.0}),
    ],
)
@SETTINGS
@given(formula=formulas, data=st.data())
def test_trace_matches_literal_reference(semantics, params, formula, data) -> None:
    signals = draw_signals(data, formula)
    n = len(signals["x"])
    values = trace(formula, signals, 1.0, semantics, **params)
    assert len(values) == n - steps(formula)
    conj, disj = literal_ops(semantics, params)
    nnf = formula.nnf()
    expected = [reference(nnf, signals, n, t, conj, disj) for t in range(len(values))]
    np.testing.assert_allclose(values, expected, rtol=1e-9, atol=1e-9)


@SETTINGS
@given(formula=formulas, data=st.data())
def test_robustness_at_t_is_the_trace_and_time_invariant(formula, data) -> None:
    dt = 0.5
    signals = draw_signals(data, formula, dt)
    values = trace(formula, signals, dt, "smooth", k=4.0)
    assert len(values) == len(signals["x"]) - round(formula.horizon / dt)
    for i in range(len(values)):
        at_t = robustness(formula, signals, dt, t=i * dt, semantics="smooth", k=4.0)
        shifted = {name: v[i:] for name, v in signals.items()}
        assert at_t == pytest.approx(values[i], abs=1e-12)
        assert robustness(formula, shifted, dt, semantics="smooth", k=4.0) == pytest.approx(
            at_t, abs=1e-12
        )


@SETTINGS
@given(formula=formulas, data=st.data())
def test_exact_robustness_of_a_formula_object_is_its_compiled_plan_and_the_tree_walk(
    formula, data
) -> None:
    """A Formula's exact robustness at t = 0 runs a compiled plan kept per formula object; it
    equals the tree walk (``trace``) bit for bit, and another dt compiles anew."""
    dt = 0.5
    signals = draw_signals(data, formula, dt)
    value = robustness(formula, signals, dt)
    assert value == trace(formula, signals, dt)[0]
    assert semantics._compiled(formula, dt) is semantics._compiled(formula, dt)
    assert semantics._compiled(formula, 0.25) is not semantics._compiled(formula, dt)


@pytest.mark.parametrize("smooth_max", ["boltzmann", "lse"])
@SETTINGS
@given(formula=formulas, data=st.data(), k=st.sampled_from([0.5, 5.0, 50.0]))
def test_smooth_never_exceeds_space(smooth_max, formula, data, k) -> None:
    signals = draw_signals(data, formula, bound=20.0)
    space = trace(formula, signals, 1.0)
    smooth = trace(formula, signals, 1.0, "smooth", k=k, smooth_max=smooth_max)
    assert np.all(smooth <= space + 1e-9)


@SETTINGS
@given(formula=formulas, data=st.data())
def test_smooth_and_varnai_tend_to_space(formula, data) -> None:
    signals = draw_signals(data, formula)
    space = trace(formula, signals, 1.0)
    gaps = [np.max(space - trace(formula, signals, 1.0, "smooth", k=k)) for k in (1e2, 1e4, 1e6)]
    assert gaps[2] <= 1e-3
    assert gaps[2] <= gaps[0] + 1e-12
    varnai = trace(formula, signals, 1.0, "varnai", nu=1e6)
    np.testing.assert_allclose(varnai, space, atol=1e-3)


@pytest.mark.parametrize(
    ("lo", "hi"), [(0, 0), (0, 1), (0, 37), (5, 5), (3, 64), (7, None), (0, None)]
)
def test_exact_until_kernel_on_long_windows(lo: int, hi: int | None) -> None:
    rng = np.random.default_rng(lo + (hi or 99))
    p, q = rng.normal(size=(2, 150))
    got = until_extreme(p, q, lo, hi)
    n_out = 150 - (lo if hi is None else hi)
    expected = [
        max(min([q[t + j], *p[t : t + j]]) for j in range(lo, (149 - t if hi is None else hi) + 1))
        for t in range(n_out)
    ]
    np.testing.assert_allclose(got, expected, rtol=0, atol=0)


def test_long_signal_trace() -> None:
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=100_000)) * 0.01
    window = np.lib.stride_tricks.sliding_window_view
    expected = window(window(x, 11).max(axis=1), 51).min(axis=1)
    values = trace("always[0,5](eventually[0,1](x > 0))", {"x": x}, 0.1)
    np.testing.assert_array_equal(values, expected)
    spec = "always[0,5](eventually[0,1](x > 0)) and (x > -10) until (x > 1)"
    assert trace(spec, {"x": x}, 0.1)[0] == robustness(spec, {"x": x}, 0.1)


@SETTINGS
@given(formula=formulas, data=st.data())
def test_incremental_robustness_equals_the_full_evaluation_after_random_changes(
    formula, data
) -> None:
    """``IncrementalRobustness.update`` re-evaluates only what reads a changed signal; its value
    is the full evaluation's, to the bit, after every change (and after none)."""
    signals = draw_signals(data, formula)
    n = len(signals["x"])
    incremental = IncrementalRobustness(formula, 1.0)
    assert incremental.evaluate(signals) == robustness(formula, signals, 1.0)
    value = st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=False)
    for _ in range(3):
        changed = data.draw(st.lists(st.sampled_from(NAMES), max_size=2, unique=True))
        changes = {
            name: np.array(data.draw(st.lists(value, min_size=n, max_size=n))) for name in changed
        }
        signals = signals | changes
        assert incremental.update(changes) == robustness(formula, signals, 1.0)


def test_incremental_robustness_recomputes_only_the_readers_of_a_changed_signal(
    monkeypatch,
) -> None:
    spec = "always[0,3](x > 0) and eventually[0,2](y > 1) and (x < 5 until y > 0)"
    rng = np.random.default_rng(1)
    signals = {"x": rng.normal(size=12), "y": rng.normal(size=12)}
    incremental = IncrementalRobustness(spec, 1.0)
    incremental.evaluate(signals)
    ran: list[list[int]] = []
    run = incremental._run
    monkeypatch.setattr(
        incremental,
        "_run",
        lambda ev, tr, entries: (ran.append(list(entries)), run(ev, tr, entries)),
    )
    incremental.update({"x": signals["x"].copy(), "y": signals["y"]})  # equal values: nothing
    assert ran == [[]]
    incremental.update({"y": signals["y"] + 1.0})
    redone = [str(incremental._plan[i][0]) for i in ran[-1]]
    incremental.update({"y": signals["y"] + 1.0})  # the values it keeps now: nothing
    assert ran[-1] == []
    assert redone == [  # what reads y, and the root last; nothing of x's alone
        "y > 1.0",
        "eventually[0,2](y > 1.0)",
        "y > 0.0",
        "(x < 5.0) until (y > 0.0)",
        str(incremental._plan[-1][0]),
    ]


def test_incremental_robustness_bad_input() -> None:
    incremental = IncrementalRobustness("always[0,2](x > y)", 1.0)
    with pytest.raises(SignalError, match="needs an evaluate first"):
        incremental.update({"x": np.zeros(5)})
    incremental.evaluate({"x": np.zeros(5), "y": np.ones(5)})
    with pytest.raises(SignalError, match=r"'x' has shape \(4,\).*\(5,\)"):
        incremental.update({"x": np.zeros(4)})
    with pytest.raises(SignalError, match=r"'y'.*non-finite.*index 1"):
        incremental.update({"y": np.array([0.0, np.nan, 0.0, 0.0, 0.0])})
    with pytest.raises(SignalError, match="mapping"):
        incremental.update([np.zeros(5)])
    # a sample the bounded formula does not read (it reads 0..2 of 5) is checked as evaluate does
    tail = np.array([0.0, 0.0, 0.0, 0.0, np.inf])
    with pytest.raises(SignalError, match=r"'y'.*non-finite.*index 4"):
        incremental.evaluate({"x": np.zeros(5), "y": tail})
    with pytest.raises(SignalError, match=r"'y'.*non-finite.*index 4"):
        incremental.update({"y": tail})
    with pytest.raises(SignalError, match="too short"):
        incremental.evaluate({"x": np.zeros(2), "y": np.ones(2)})
    assert incremental.update({"z": np.zeros(5)}) == -1.0  # a signal it does not read


# --------------------------------------------------------------------------- hand-computed values


def _constant(**values: float) -> dict[str, np.ndarray]:
    return {name: np.array([v]) for name, v in values.items()}


def test_varnai_hand_computed() -> None:
    spec = parse("x > 0 and y > 0 and z > 0")
    positive = (1 + 2 * math.exp(-5) + 3 * math.exp(-10)) / (1 + math.exp(-5) + math.exp(-10))
    assert robustness(spec, _constant(x=1, y=2, z=3), 1, semantics="varnai") == pytest.approx(
        positive, rel=1e-12
    )
    # r = (-1, 1, 1): r_min = -1, rho = (0, -2, -2)
    negative = -(1 + 2 * math.exp(-2) * math.exp(-10)) / (1 + 2 * math.exp(-10))
    assert robustness(spec, _constant(x=-1, y=1, z=1), 1, semantics="varnai") == pytest.approx(
        negative, rel=1e-12
    )
    assert robustness(spec, _constant(x=0, y=2, z=3), 1, semantics="varnai") == 0.0
    dual = parse("x > 0 or y > 0 or z > 0")
    assert robustness(
        dual, _constant(x=-1, y=-2, z=-3), 1, semantics="varnai", nu=5
    ) == pytest.approx(-positive)


def test_smooth_hand_computed() -> None:
    signals = {"x": np.array([1.0, 2.0, 4.0])}
    k = 2.0
    soft_min = -math.log(math.exp(-2) + math.exp(-4) + math.exp(-8)) / k
    boltzmann = (math.exp(2) + 2 * math.exp(4) + 4 * math.exp(8)) / (
        math.exp(2) + math.exp(4) + math.exp(8)
    )
    lse = math.log(math.exp(2) + math.exp(4) + math.exp(8)) / k - math.log(3) / k
    assert robustness("always[0,2](x > 0)", signals, 1, semantics="smooth", k=k) == pytest.approx(
        soft_min
    )
    assert robustness(
        "eventually[0,2](x > 0)", signals, 1, semantics="smooth", k=k
    ) == pytest.approx(boltzmann)
    assert robustness(
        "eventually[0,2](x > 0)", signals, 1, semantics="smooth", k=k, smooth_max="lse"
    ) == pytest.approx(lse)


def test_smooth_is_stable_for_large_values_and_k() -> None:
    signals = {"x": np.array([1e4, 2e4, 3e4])}
    assert robustness("always[0,2](x > 0)", signals, 1, semantics="smooth", k=100) == pytest.approx(
        1e4
    )
    assert robustness(
        "eventually[0,2](x > 0)", signals, 1, semantics="smooth", k=100
    ) == pytest.approx(3e4)


def test_until_follows_rtamt_convention() -> None:
    # (p U[1,2] q)(0) = max(min(q(1), p(0)), min(q(2), p(0), p(1)))
    p, q = np.array([5.0, -1.0, 0.0]), np.array([0.0, 2.0, 7.0])
    assert robustness("(p > 0) until[1,2] (q > 0)", {"p": p, "q": q}, 1.0) == 2.0
    assert robustness("(p > 0) until[0,2] (q > 0)", {"p": p, "q": q}, 1.0) == 2.0
    assert robustness("(p > 0) until (q > 0)", {"p": p, "q": q}, 1.0) == 2.0


def test_bounds_in_seconds() -> None:
    x = np.arange(11.0)
    spec = parse("always[0.2,0.5](x > 3)")
    assert robustness(spec, {"x": x}, 0.1) == -1.0
    assert robustness(spec, {"x": x}, 0.1, t=0.3) == 2.0
    assert list(trace(spec, {"x": x}, 0.1)) == [-1.0, 0.0, 1.0, 2.0, 3.0, 4.0]


# --------------------------------------------------------------------------- errors

X = {"x": np.arange(10.0)}


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda: robustness("y > 0", X, 1), SignalError, "unknown signal.*y.*known signals: x"),
        (
            lambda: robustness("x > 0", {"x": [0, 1, np.nan]}, 1),
            SignalError,
            "'x'.*non-finite.*index 2",
        ),
        (lambda: robustness("x > 0", {"x": [0, np.inf]}, 1), SignalError, "'x'.*index 1"),
        (lambda: robustness("x > 0", {"x": np.zeros((3, 2))}, 1), SignalError, "1-D"),
        (lambda: robustness("x > 0", {"x": []}, 1), SignalError, "empty"),
        (lambda: robustness("x > 0", {"x": ["a", "b"]}, 1), SignalError, "not a numeric"),
        (
            lambda: robustness("x > y", {"x": [1, 2], "y": [1, 2, 3]}, 1),
            SignalError,
            "same length.*x: 2.*y: 3",
        ),
        (
            lambda: robustness("always[0,20](x > 0)", X, 1),
            SignalError,
            r"needs 20 s.*cover 9 s \(10 samples\)",
        ),
        (lambda: robustness("always[0,5](x > 0)", X, 1, t=6), SignalError, "too short.*t = 6"),
        (lambda: trace("always[0,10](x > 0)", X, 1), SignalError, "too short"),
        (
            lambda: robustness("always[0,0.25](x > 0)", X, 0.1),
            SignalError,
            "upper bound.*0.25 s.*multiple of dt",
        ),
        (lambda: robustness("x > 0", X, 0.1, t=0.05), SignalError, "t = 0.05 s is not a multiple"),
        (lambda: robustness("x > 0", X, 1, t=-1), SignalError, "t must be"),
        (lambda: robustness("x > 0", X, 0), SignalError, "dt must be"),
        (
            lambda: robustness("x > 0", X, 1, semantics="fuzzy"),
            SpecError,
            "unknown semantics 'fuzzy'",
        ),
        (lambda: robustness("x > 0", X, 1, semantics="smooth", nu=3), SpecError, "no parameter nu"),
        (
            lambda: robustness("x > 0", X, 1, semantics="smooth", k=0),
            SpecError,
            "k must be a positive",
        ),
        (
            lambda: robustness("x > 0", X, 1, semantics="smooth", smooth_max="max"),
            SpecError,
            "smooth_max",
        ),
        (lambda: trace("1 / (x - 3) > 0", X, 1), SignalError, "not finite at index 3"),
        (lambda: robustness("x > 0", [1, 2], 1), SignalError, "mapping"),
        (lambda: robustness("1 > 0", {}, 1), SignalError, "no signals"),
    ],
)
def test_bad_input_errors(call, error, match) -> None:
    with pytest.raises(error, match=match) as info:
        call()
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("spec", "signals", "dt"),
    [
        ("y > 0", X, 1),
        ("x > 0", {"x": [0, 1, np.nan]}, 1),
        ("x > 0", {"x": np.zeros((3, 2))}, 1),
        ("x > 0", {"x": []}, 1),
        ("x > y", {"x": [1, 2], "y": [1, 2, 3]}, 1),
        ("always[0,20](x > 0)", X, 1),
        ("always[0,0.25](x > 0)", X, 0.1),
        ("x > 0", X, 0),
        ("always[0,5](1 / (x - 3) > 0)", X, 1),
        ("x > 0", [1, 2], 1),
    ],
)
def test_the_compiled_path_rejects_what_the_tree_walk_rejects(spec, signals, dt) -> None:
    with pytest.raises((SignalError, SpecError)) as walked:
        robustness(spec, signals, dt)  # a string: parsed and walked
    with pytest.raises(type(walked.value)) as compiled:
        robustness(parse(spec), signals, dt)
    assert str(compiled.value) == str(walked.value)


# --------------------------------------------------------------------------- reducers and windows

REDUCERS = [
    (space_min, None),
    (space_max, None),
    (soft_min, 3.0),
    (boltzmann_max, 3.0),
    (lse_max, 3.0),
    (varnai_and, 2.0),
    (varnai_or, 2.0),
]


@st.composite
def _masked_rows(draw):
    """Rows of values, a mask with at least one entry kept per row, and values for the rest."""
    rows, cols = draw(st.integers(1, 4)), draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    values = rng.normal(0.0, 2.0, (rows, cols))
    valid = rng.random((rows, cols)) < 0.6
    valid[np.arange(rows), rng.integers(0, cols, rows)] = True
    # what the masked entries hold must not matter: far below and above the kept ones
    values = np.where(valid, values, rng.choice([-15.0, 15.0], (rows, cols)))
    return values, valid


@settings(max_examples=60, deadline=None)
@given(_masked_rows())
@pytest.mark.parametrize(("reduce", "param"), REDUCERS, ids=[r[0].__name__ for r in REDUCERS])
def test_masked_reducers_equal_the_reducer_of_the_kept_entries(reduce, param, rows) -> None:
    """A window cut by the end of the signal is a masked row: each reducer over a masked row is
    the same reducer over only the entries kept."""
    values, valid = rows
    call = (lambda v, m: reduce(v, m)) if param is None else (lambda v, m: reduce(v, m, param))
    masked = call(values, valid)
    for i in range(values.shape[0]):
        kept = values[i][valid[i]][None, :]
        assert masked[i] == pytest.approx(call(kept, None)[0], rel=1e-12, abs=1e-12)


def test_varnai_at_a_zero_minimum_is_zero_without_warnings() -> None:
    """Eq. 3-4 define the value 0 when ``r_min == 0`` (no division by it, no NaN on the way)."""
    values = np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 3.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = varnai_and(values, None, 2.0)
        dual = varnai_or(-values, None, 2.0)
    assert out[:2].tolist() == [0.0, 0.0] and out[2] < 0
    assert dual[:2].tolist() == [0.0, 0.0] and dual[2] > 0


def test_the_last_sample_a_formula_may_start_at() -> None:
    """``always[0,5]`` over 10 samples (0..9 s) can be evaluated up to t = 4 s, not at 5 s."""
    x = np.arange(10.0)
    assert robustness("always[0,5](x > 0)", {"x": x}, 1.0, t=4) == 4.0
    with pytest.raises(SignalError) as info:
        robustness("always[0,5](x > 0)", {"x": x}, 1.0, t=5)
    assert str(info.value) == (
        "signal too short: the formula needs 5 s after t = 5 s (11 samples), the signals cover "
        "9 s (10 samples)"
    )


@pytest.mark.parametrize("t", [0, 2, 4])
def test_unbounded_operators_read_to_the_end_of_the_signal(t) -> None:
    """Only the last sample satisfies ``x > 8``: ``eventually`` without bounds sees it from any
    start; ``always`` without bounds sees the last sample's low value."""
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 9.0, -1.0, 10.0])
    assert robustness("eventually(x > 8)", {"x": x}, 1.0, t=t) == 2.0
    assert robustness("always(x > -5)", {"x": x}, 1.0, t=t) == 4.0
    assert robustness("eventually[0,2](always(x > -5))", {"x": x}, 1.0, t=t) == 4.0


@pytest.mark.parametrize("hi", [3, None])
def test_chunked_window_reductions_equal_one_block(monkeypatch, hi) -> None:
    """The generic kernels cut long signals into blocks of at most ``CHUNK`` window values;
    with tiny blocks (a few rows each) the trace is the same."""
    rng = np.random.default_rng(11)
    x = rng.normal(0.0, 1.0, 40)
    bounds = "" if hi is None else f"[1,{hi}]"
    spec = f"eventually{bounds}(x > 0) and always{bounds}(x < 1)"
    whole = trace(spec, {"x": x}, 1.0, semantics="smooth", k=4.0)
    monkeypatch.setattr(windows, "CHUNK", 7)
    assert trace(spec, {"x": x}, 1.0, semantics="smooth", k=4.0) == pytest.approx(
        whole, rel=1e-12, abs=1e-12
    )


def test_the_window_work_limit(monkeypatch) -> None:
    """The work of a generic window reduction is samples x window length, halved for an
    unbounded window (it shrinks to one value at the end): 12 samples reduce 72 values, 15
    reduce 112.5. The limit is checked before anything is allocated."""
    monkeypatch.setattr(windows, "MAX_WINDOW_WORK", 100)
    assert windows.window_reduce(np.arange(12.0), 0, None, space_min).tolist() == list(
        np.arange(12.0)
    )
    with pytest.raises(SignalError) as info:
        windows.window_reduce(np.arange(15.0), 0, None, space_min)
    assert str(info.value) == (
        "too much to evaluate: a temporal operator reduces 112 window values; the limit is 100 "
        "(use the space semantics, or shorter windows or signals)"
    )
    with pytest.raises(
        SignalError, match=r"^too much to evaluate: a temporal operator reduces 140 "
    ):
        windows.window_reduce(np.arange(20.0), 0, 6, space_min)  # 20 samples x 7
    # an until: outputs x offsets x (offsets + 1) / 2 values, 7 x 4 x 5 / 2 = 70 for [0, 3]
    p = q = np.arange(10.0)
    assert windows.until_reduce(p, q, 0, 3, space_min, space_max).shape == (7,)
    with pytest.raises(SignalError) as info:
        windows.until_reduce(np.arange(14.0), np.arange(14.0), 0, 3, space_min, space_max)
    assert str(info.value).startswith("too much to evaluate: an until reduces 110 window values")


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            "always[0,0.25](x > 0)",
            "the upper bound of 'always[0,0.25](x > 0.0)' = 0.25 s is not a multiple of dt = 0.1 s",
        ),
        (
            "(x > 0) until[0.05,0.3] (x < 2)",
            "the lower bound of '(x > 0.0) until[0.05,0.3] (x < 2.0)' = 0.05 s is not a "
            "multiple of dt = 0.1 s",
        ),
        (
            "always[0,0.3](eventually[0.12,0.2](x > 0))",
            "the lower bound of 'eventually[0.12,0.2](x > 0.0)' = 0.12 s is not a multiple of "
            "dt = 0.1 s",
        ),
        (
            "always[0.25,inf](x > 0 and x < 3 and x < 4 and x < 5 and x < 6 and x < 7)",
            "the lower bound of 'always[0.25,inf]((x > 0.0) and (x < 3.0) and (x < 4.0) an...' "
            "= 0.25 s is not a multiple of dt = 0.1 s",
        ),
    ],
)
def test_a_bound_off_the_sampling_grid_names_its_operator(spec, message) -> None:
    with pytest.raises(SignalError) as info:
        robustness(spec, X, 0.1)
    assert str(info.value) == message


def test_an_incremental_update_reads_values_not_bytes_of_another_dtype():
    # int64 ones have other bytes than float64 ones, and the same bytes as no float: compared
    # as bytes without a conversion, the update kept the old value
    spec = "always[0,2](x < 2)"
    incremental = IncrementalRobustness(spec, 1.0)
    incremental.evaluate({"x": np.ones(3)})
    new = np.ones(3).view(np.int64)
    assert incremental.update({"x": new}) == robustness(spec, {"x": new}, 1.0)
