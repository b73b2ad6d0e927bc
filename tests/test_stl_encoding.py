"""The CasADi encoding of STL robustness: exactness, soundness, sizes, errors, toy NLPs."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc_stl.errors import ProblemError, SignalError, SpecError
from mpc_stl.stl import encoding as encoding_module
from mpc_stl.stl.ast import (
    Abs,
    Always,
    And,
    Eventually,
    Formula,
    Not,
    Or,
    Release,
    Until,
    Var,
)
from mpc_stl.stl.encoding import Encoding, encode
from mpc_stl.stl.parser import parse
from mpc_stl.stl.semantics import robustness

COMBOS = [(lo, hi) for lo in ("epigraph", "smooth") for hi in ("smooth", "bilinear")]
NAMES = ("a", "b", "c")
# IPOPT relaxes bounds by 1e-8 by default: a weight lambda_i = -1e-8 on an epigraph child that
# it drives to -1e4 (free below, and it no longer matters) adds 1e-4 of unsound robustness.
QUIET = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.bound_relax_factor": 0.0,
}

# --------------------------------------------------------------------------- random formulas


def _predicates() -> st.SearchStrategy[Formula]:
    name = st.sampled_from(NAMES)
    level = st.integers(-3, 3).map(lambda v: v / 2)
    return st.one_of(
        st.builds(lambda n, c: Var(n) > c, name, level),
        st.builds(lambda n, c: Var(n) <= c, name, level),
        st.builds(lambda n, m, c: Var(n) - Var(m) < c, name, name, level),
        st.builds(lambda n, m, c: Abs(Var(n) - 0.5 * Var(m)) >= c, name, name, level),
    )


def _interval(draw) -> tuple[float, float | None]:
    """Bounds in seconds; 1 in 6 unbounded (from 0, the only unbounded form text can write)."""
    if draw(st.integers(0, 5)) == 0:
        return 0.0, None
    a = draw(st.integers(0, 2))
    return float(a), float(a + draw(st.integers(0, 3)))


@st.composite
def _temporal(draw, children: st.SearchStrategy[Formula]) -> Formula:
    kind = draw(st.sampled_from(["always", "eventually", "until", "release", "not"]))
    a, b = _interval(draw)
    if kind == "always":
        return Always(draw(children), a, b)
    if kind == "eventually":
        return Eventually(draw(children), a, b)
    if kind == "not":
        return Not(draw(children))
    node = Until if kind == "until" else Release
    return node(draw(children), draw(children), a, b)


def _formulas() -> st.SearchStrategy[Formula]:
    return st.recursive(
        _predicates(),
        lambda kids: st.one_of(
            st.lists(kids, min_size=1, max_size=3).map(lambda c: And(tuple(c))),
            st.lists(kids, min_size=1, max_size=3).map(lambda c: Or(tuple(c))),
            _temporal(kids),
        ),
        max_leaves=6,
    )


@st.composite
def _cases(draw):
    """A formula, dt, evaluation step, and seeded signal values long enough for its horizon."""
    formula = draw(_formulas())
    dt = draw(st.sampled_from([1.0, 0.5]))
    start = draw(st.integers(0, 2))
    extra = draw(st.integers(0, 3))
    n = start + round(formula.horizon / dt) + 1 + extra
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    # half-integer values make ties (exercises the argmax tie-breaking of the guesses)
    coarse = draw(st.booleans())
    values = {
        name: (rng.integers(-4, 5, n) / 2 if coarse else rng.normal(0, 1.5, n)) for name in NAMES
    }
    return formula, dt, start, values


# --------------------------------------------------------------------------- helpers


def _symbols(n: int, names=NAMES) -> dict[str, ca.SX]:
    return {name: ca.SX.sym(name, n) for name in names}


def _functions(enc: Encoding, symbols: dict[str, ca.SX]) -> ca.Function:
    sig = ca.vertcat(*symbols.values())
    return ca.Function("enc", [sig, enc.w], [enc.robustness, enc.g, enc.w_guess])


def _stack(values: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([values[name] for name in NAMES])


def _feasible_point(enc: Encoding, f: ca.Function, sig: np.ndarray, rng) -> np.ndarray:
    """A random feasible ``w``: random simplex weights, epigraph variables below their bounds.

    Epigraph rows are ``r - child <= 0`` where the child only uses earlier variables, so the
    variables are set in order: ``r = min(children) - slack``.
    """
    n_w = enc.w.numel()
    w = np.zeros(n_w)
    rows, cols = ca.jacobian(enc.g, enc.w).sparsity().get_triplet()
    rows, cols = np.asarray(rows, dtype=int), np.asarray(cols, dtype=int)
    equality = enc.lbg == enc.ubg
    for row in np.flatnonzero(equality):  # one simplex per equality row
        block = cols[rows == row]
        w[block] = rng.dirichlet(np.full(block.size, 0.5)) if rng.random() < 0.7 else 0.0
        if not w[block].any():
            w[block[rng.integers(block.size)]] = 1.0
    last = np.full(enc.g.numel(), -1)
    np.maximum.at(last, rows, cols)
    for var in np.flatnonzero(np.isinf(enc.lbw)):
        mine = np.flatnonzero((last == var) & ~equality)
        w[var] = 0.0
        _, g, _ = f(sig, w)
        children = -np.asarray(g).ravel()[mine]
        slack = rng.exponential(0.5) if rng.random() < 0.6 else 0.0
        w[var] = min(children.min(), enc.ubw[var]) - slack
    return w


def _check_feasible(enc: Encoding, g: np.ndarray, w: np.ndarray, tol: float = 1e-9) -> None:
    assert np.all(g >= enc.lbg - tol) and np.all(g <= enc.ubg + tol)
    assert np.all(w >= enc.lbw - tol) and np.all(w <= enc.ubw + tol)


# --------------------------------------------------------------------------- properties


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    case=_cases(), k=st.sampled_from([0.5, 3.0, 10.0]), kind=st.sampled_from(["boltzmann", "lse"])
)
def test_smooth_encoding_equals_numpy_smooth_semantics(case, k, kind):
    formula, dt, start, values = case
    symbols = _symbols(len(values["a"]))
    enc = encode(
        formula,
        symbols,
        dt,
        start * dt,
        min_encoding="smooth",
        max_encoding="smooth",
        k=k,
        smooth_max=kind,
    )
    assert enc.w.numel() == 0 and enc.g.numel() == 0
    value = float(_functions(enc, symbols)(_stack(values), [])[0])
    expected = robustness(formula, values, dt, start * dt, "smooth", k=k, smooth_max=kind)
    assert value == pytest.approx(expected, rel=1e-9, abs=1e-9)


WIDE = [
    Release(Var("a") > 0.5, Var("b") < 0.0, 0.2, 1.5),
    Until(Var("a") > -1.0, Var("b") > 1.0, 0.0, 2.0),
    Always(Eventually((Var("a") > 0) | (Var("c") < 0), 0.0, 0.8) & (Var("b") < 1.0), 0.5, 1.5),
    Not(Until(Var("a") < 1.0, Eventually(Var("b") > 0.5, 0.0, 0.5), 0.0)),  # unbounded
    Eventually(Release(Var("c") > 0, Var("a") + Var("b") < 1.0, 0.0, 1.0), 0.0, 1.0),
]


@pytest.mark.parametrize("formula", WIDE, ids=range(len(WIDE)))
@pytest.mark.parametrize("kind", ["boltzmann", "lse"])
def test_smooth_encoding_equals_numpy_smooth_on_wide_windows(formula, kind):
    rng = np.random.default_rng(7)
    n, dt = 41, 0.1
    values = {name: rng.normal(0.0, 1.0, n) for name in NAMES}
    symbols = _symbols(n)
    for t in (0.0, 0.3):
        enc = encode(
            formula, symbols, dt, t, min_encoding="smooth", max_encoding="smooth", smooth_max=kind
        )
        value = float(_functions(enc, symbols)(_stack(values), [])[0])
        expected = robustness(formula, values, dt, t, "smooth", k=10.0, smooth_max=kind)
        assert value == pytest.approx(expected, rel=1e-9, abs=1e-9)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    case=_cases(),
    combo=st.sampled_from(COMBOS),
    seed=st.integers(0, 2**32 - 1),
    known=st.sampled_from([(), ("c",)]),
)
def test_encoded_robustness_is_sound_at_random_feasible_points(case, combo, seed, known):
    """Also with ``known=("c",)``: disjunctions with operands that read only ``c`` are built as
    a lower bound with the max's sign; still sound, and at the exact warm start positive
    exactly where the exact value is (away from a tie at 0)."""
    formula, dt, start, values = case
    symbols = _symbols(len(values["a"]))
    kwargs = {"min_encoding": combo[0], "max_encoding": combo[1], "known": known}
    enc = encode(formula, symbols, dt, start * dt, **kwargs)
    f = _functions(enc, symbols)
    sig = _stack(values)
    exact = robustness(formula, values, dt, start * dt)
    # the warm start is feasible; with exact min / max encodings it is the exact robustness
    rob, g, w_guess = (np.asarray(v).ravel() for v in f(sig, np.zeros(enc.w.numel())))
    rob, g, _ = (np.asarray(v).ravel() for v in f(sig, w_guess))
    _check_feasible(enc, g, w_guess)
    assert not ca.depends_on(enc.w_guess, enc.w)  # a warm start from the signals alone
    if combo == ("epigraph", "bilinear") and not known:
        assert rob[0] == pytest.approx(exact, abs=1e-9)
    exact_combo = combo == ("epigraph", "bilinear") and known
    if exact_combo and abs(exact) > 1e-9 and not np.any(np.isclose(values["c"], 0.0)):
        assert (rob[0] > 0) == (exact > 0) or abs(rob[0]) < 1e-9
    assert rob[0] <= exact + 1e-9
    rng = np.random.default_rng(seed)
    for _ in range(3):
        w = _feasible_point(enc, f, sig, rng)
        rob, g, _ = (np.asarray(v).ravel() for v in f(sig, w))
        _check_feasible(enc, g, w)
        assert rob[0] <= exact + 1e-9


# release's inner max over a prefix of children that have auxiliary variables of their own
NESTED_RELEASE = [
    Release(Always(Var("a") > 0, 0.0, 0.3), Eventually(Var("b") < 0, 0.0, 0.2) & (Var("c") > 0)),
    Release(Var("a") > 0.5, Always(Var("b") < 0.0, 0.0, 0.2), 0.1, 1.0),
    Release(Always(Var("a") > 0, 0.0, 0.3) | (Var("c") < 0), Var("b") > 0, 0.0, 1.5),
]


@pytest.mark.parametrize("formula", NESTED_RELEASE, ids=range(len(NESTED_RELEASE)))
@pytest.mark.parametrize("combo", COMBOS)
def test_warm_start_of_nested_release(formula, combo):
    """The warm start ``w_guess`` is a function of the signals only and feasible, also where
    release's smooth inner max runs over children with auxiliary variables; with the exact
    encodings it gives the exact robustness."""
    rng = np.random.default_rng(3)
    n, dt = 31, 0.1
    values = {name: rng.normal(0.0, 1.0, n) for name in NAMES}
    symbols = _symbols(n)
    enc = encode(formula, symbols, dt, 0.2, min_encoding=combo[0], max_encoding=combo[1])
    assert not ca.depends_on(enc.w_guess, enc.w)
    f = _functions(enc, symbols)
    w_guess = np.asarray(f(_stack(values), np.zeros(enc.w.numel()))[2]).ravel()
    rob, g, _ = (np.asarray(v).ravel() for v in f(_stack(values), w_guess))
    _check_feasible(enc, g, w_guess)
    exact = robustness(formula, values, dt, 0.2)
    if combo == ("epigraph", "bilinear"):
        assert rob[0] == pytest.approx(exact, abs=1e-9)
    else:
        assert rob[0] <= exact + 1e-9


# --------------------------------------------------------------------------- structure and sizes


def _obstacle_spec(n_obstacles: int) -> Formula:
    """The planner's typical safety part: stay out of each obstacle's box for 20 s."""
    inside = "x > o{0}_xlb and x < o{0}_xub and y > o{0}_ylb and y < o{0}_yub"
    return parse(
        " and ".join(f"always[0,20](not ({inside.format(o)}))" for o in range(n_obstacles))
    )


def _obstacle_signals(n: int, n_obstacles: int) -> dict[str, ca.SX]:
    signals = {"x": ca.SX.sym("x", n), "y": ca.SX.sym("y", n)}
    for o in range(n_obstacles):
        for side in ("xlb", "xub", "ylb", "yub"):
            signals[f"o{o}_{side}"] = ca.SX.sym(f"o{o}_{side}", n)
    return signals


@pytest.mark.parametrize("combo", COMBOS)
def test_planner_spec_sizes_are_linear_and_sparse(combo):
    n, n_obs = 201, 5
    signals = _obstacle_signals(n, n_obs)
    enc = encode(_obstacle_spec(n_obs), signals, 0.1, min_encoding=combo[0], max_encoding=combo[1])
    n_or = n * n_obs  # one 4-way disjunction per obstacle and sample
    # the windows' epigraph nodes are read by the root's only: merged into it, one variable
    expected = {
        ("epigraph", "smooth"): (1, n_or),
        ("epigraph", "bilinear"): (1 + 4 * n_or, n_or + n_or),
        ("smooth", "smooth"): (0, 0),
        ("smooth", "bilinear"): (4 * n_or, n_or),
    }[combo]
    assert (enc.w.numel(), enc.g.numel()) == expected
    assert enc.lbw.shape == enc.ubw.shape == (enc.w.numel(),)
    assert enc.lbg.shape == enc.ubg.shape == (enc.g.numel(),)
    decision = ca.vertcat(signals["x"], signals["y"], enc.w)
    if enc.g.numel():
        jac = ca.jacobian(enc.g, decision).sparsity()
        assert jac.nnz() <= 12 * enc.g.numel()  # a handful of entries per row: sparse
    assert f"{enc.w.numel()} auxiliary variables" in enc.describe()


@pytest.mark.parametrize(
    ("spec", "combo", "sizes"),
    [
        # a chain r(i) = min(x(i), r(i+1)) read by the root only: merged into one variable
        ("always(x > 0)", ("epigraph", "smooth"), lambda n: (1, n)),
        # read by a smooth max at 0..5 too: r(0..5) kept (two rows each but r(5), which holds
        # the merged rest of the chain, x(5) .. x(n-1))
        ("eventually[0,5](always(x > 0))", ("epigraph", "smooth"), lambda n: (6, 10 + n - 5)),
        # r(i) = max(x(i), r(i+1)) with two simplex weights and one row per sample
        ("eventually(x > 0)", ("epigraph", "bilinear"), lambda n: (2 * (n - 1), n - 1)),
    ],
)
def test_unbounded_windows_with_exact_encodings_are_chains(spec, combo, sizes):
    """One flat node per sample over the rest of the signal would be quadratic in its length;
    the exact encodings of unbounded windows are chains, linear in it, with the same value."""
    rng = np.random.default_rng(5)
    for n in (20, 40):
        x = ca.SX.sym("x", n)
        enc = encode(spec, {"x": x}, 1.0, min_encoding=combo[0], max_encoding=combo[1])
        assert (enc.w.numel(), enc.g.numel()) == sizes(n)
        values = rng.normal(0.0, 1.0, n)
        f = ca.Function("enc", [x, enc.w], [enc.robustness, enc.w_guess])
        w_guess = f(values, np.zeros(enc.w.numel()))[1]
        assert float(f(values, w_guess)[0]) == pytest.approx(robustness(spec, {"x": values}, 1.0))


def test_min_nodes_with_one_reader_merge_into_it_and_shared_ones_keep_their_variable():
    """and(j) is read by up to three sliding windows: kept where shared (j = 1, 2, 3), merged
    into its only reader at j = 0 and 4; the windows merge into the root. Same value."""
    x, y = ca.SX.sym("x", 6), ca.SX.sym("y", 6)
    spec = "always[0,2](always[0,2](x > 0 and y > 0))"
    enc = encode(spec, {"x": x, "y": y}, 1.0)
    # root rows: and(0)'s two leaves, and(1), and(2) | and(1..3) | and(2), and(3), and(4)'s two
    assert (enc.w.numel(), enc.g.numel()) == (4, 11 + 3 * 2)
    f = ca.Function("enc", [x, y, enc.w], [enc.robustness, enc.g, enc.w_guess])
    rng = np.random.default_rng(3)
    for _ in range(5):
        xv, yv = rng.normal(size=6), rng.normal(size=6)
        w_guess = f(xv, yv, np.zeros(4))[2]
        rob, g, _ = f(xv, yv, w_guess)
        assert np.all(np.asarray(g) <= 1e-12)
        assert float(rob) == pytest.approx(robustness(spec, {"x": xv, "y": yv}, 1.0), abs=1e-12)
    # a nested and: one variable, one row per leaf, whatever the nesting
    nested = encode("always[0,3](x > 0 and (y > 1 and (x < 2 and y < 3)))", {"x": x, "y": y}, 1.0)
    assert (nested.w.numel(), nested.g.numel()) == (1, 4 * 4)


@pytest.mark.parametrize("max_encoding", ["smooth", "bilinear"])
def test_a_min_node_read_by_one_min_node_and_by_a_max_keeps_its_variable(max_encoding):
    """``x > 0 and y > 0`` at t = 0 is read by the window (its only min-node reader) and by the
    or, an expression inside the root's rows: it keeps its variable (merged away, the or would
    read a symbol that is not in ``w``). At the guess the exact encodings give the exact value,
    the smooth or at most it (docs/stl.md)."""
    x, y, z = (ca.SX.sym(name, 5) for name in "xyz")
    spec = "always[0,2](x > 0 and y > 0) and ((x > 0 and y > 0) or z > 0)"
    enc = encode(spec, {"x": x, "y": y, "z": z}, 1.0, max_encoding=max_encoding)
    # the kept and(0) and the root (the window and and(1), and(2) merge into it); the
    # bilinear or adds its two weights
    assert enc.w.numel() == (2 if max_encoding == "smooth" else 4)
    f = ca.Function("enc", [x, y, z, enc.w], [enc.robustness, enc.g, enc.w_guess])
    rng = np.random.default_rng(4)
    for _ in range(5):
        v = {name: rng.normal(size=5) for name in "xyz"}
        w_guess = f(v["x"], v["y"], v["z"], np.zeros(enc.w.numel()))[2]
        rob, g, _ = f(v["x"], v["y"], v["z"], w_guess)
        _check_feasible(enc, np.asarray(g).ravel(), np.asarray(w_guess).ravel())
        exact = robustness(spec, v, 1.0)
        if max_encoding == "bilinear":
            assert float(rob) == pytest.approx(exact, abs=1e-12)
        else:
            assert float(rob) <= exact + 1e-12


_TWO_DISCS_OUT_OF_A_BOX = (
    "always[0,30](((x0 < 1) or (x0 > 2) or (y0 < 1) or (y0 > 2))"
    " and ((x1 < 1) or (x1 > 2) or (y1 < 1) or (y1 > 2)) and ((x0 > 0 and y1 > 0) or y0 > 3)"
    " and ((x1 > 0 and y0 > 0) or y1 > 3))"
)


@pytest.mark.parametrize(
    ("min_encoding", "max_encoding"),
    [("epigraph", "smooth"), ("smooth", "smooth"), ("epigraph", "bilinear")],
)
def test_or_of_predicates_below_an_and_is_built_for_all_samples_at_once(
    monkeypatch, min_encoding, max_encoding
):
    """``always(not in_box)`` over two cover discs: the window reads an and of or-of-predicates.
    Each smooth or is built for all 31 samples with one matrix operation, and the encoding is
    the one built sample by sample: the same variables in the same order (the epigraph ands
    inside the last two ors stay per sample), the same rows and bounds, the same values."""
    sym = {name: ca.SX.sym(name, 40) for name in ("x0", "y0", "x1", "y1")}
    calls = []
    boltzmann = encoding_module._SMOOTH_MAX["boltzmann"]

    def counted(values, k):
        calls.append(values.size1())
        return boltzmann(values, k)

    monkeypatch.setitem(encoding_module._SMOOTH_MAX, "boltzmann", counted)
    options = {"min_encoding": min_encoding, "max_encoding": max_encoding}
    enc = encode(_TWO_DISCS_OUT_OF_A_BOX, sym, 1.0, **options)
    vectorised = list(calls)
    monkeypatch.setattr(encoding_module._Builder, "_prefetch_operands", lambda *args: None)
    calls.clear()
    per_sample = encode(_TWO_DISCS_OUT_OF_A_BOX, sym, 1.0, **options)
    if max_encoding == "smooth":
        # the two disc ors at once (62 rows in 2 calls instead of 62), the last two (of an and)
        # sample by sample as before; the same rows in all
        assert vectorised[:2] == [31, 31] and 31 not in calls
        assert len(calls) - len(vectorised) == 60 and sum(calls) == sum(vectorised)
    else:
        assert vectorised == calls == []
    assert (enc.w.numel(), enc.g.numel()) == (per_sample.w.numel(), per_sample.g.numel())
    for name in ("lbw", "ubw", "lbg", "ubg"):
        assert np.array_equal(getattr(enc, name), getattr(per_sample, name))
    inputs = [*sym.values(), enc.w]
    f = ca.Function("f", inputs, [enc.robustness, enc.g, enc.w_guess])
    g = ca.Function(
        "g",
        [*sym.values(), per_sample.w],
        [per_sample.robustness, per_sample.g, per_sample.w_guess],
    )
    rng = np.random.default_rng(5)
    for _ in range(3):
        point = [rng.normal(1.5, 2.0, 40) for _ in sym] + [rng.normal(size=enc.w.numel())]
        for a, b in zip(f(*point), g(*point), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_only_the_samples_the_root_reads_are_built():
    x = ca.SX.sym("x", 100)
    enc = encode(Always(Var("x") > 0, 0.0, 2.0), {"x": x}, 1.0, t=5.0)
    assert enc.w.numel() == 1 and enc.g.numel() == 3
    used = set(np.asarray(ca.jacobian(enc.g, x).sparsity().get_triplet()[1]).tolist())
    assert used == {5, 6, 7}
    # nested windows read only the union of their ranges
    enc = encode(Eventually(Always(Var("x") > 0, 0.0, 1.0), 1.0, 2.0), {"x": x}, 1.0)
    used = set(np.asarray(ca.jacobian(enc.g, x).sparsity().get_triplet()[1]).tolist())
    assert used == {1, 2, 3}


def test_single_children_pass_through_and_constants_fold():
    x = ca.SX.sym("x", 5)
    enc = encode(And((Or((Var("x") > 1,)),)), {"x": x}, 1.0, t=2.0)
    assert enc.w.numel() == 0 and ca.is_equal(enc.robustness, x[2] - 1, 2)
    light = np.array([1.0, 1.0, 0.0, 0.0, 0.0])
    enc = encode(
        Eventually(Var("red") < 0.5, 0.0, 4.0), {"red": light}, 1.0, max_encoding="bilinear"
    )
    assert enc.w.numel() == 0 and float(enc.robustness) == pytest.approx(0.5)
    # constants merge into an epigraph's upper bound instead of constraints
    enc = encode(Always((Var("red") < 0.5) & (Var("x") < 3), 0.0, 4.0), {"red": light, "x": x}, 1.0)
    assert enc.ubw.min() == pytest.approx(-0.5)


def test_predicates_of_constants_inside_windows():
    """A predicate of constants (``2 > 1``) has its margin at every sample, and bounds the
    epigraph variable and its warm start: the guess stays feasible where the signal is larger."""
    x = ca.SX.sym("x", 6)
    spec = parse("always[1,4](x > 0 and 2 > 1) and eventually[0,5](3 > 1)")
    values = np.array([0.0, 5.0, 6.0, 7.0, 8.0, 9.0])
    for combo in COMBOS:
        enc = encode(spec, {"x": x}, 1.0, min_encoding=combo[0], max_encoding=combo[1])
        f = ca.Function("enc", [x, enc.w], [enc.robustness, enc.g, enc.w_guess])
        w_guess = np.asarray(f(values, np.zeros(enc.w.numel()))[2]).ravel()
        rob, g, _ = (np.asarray(v).ravel() for v in f(values, w_guess))
        _check_feasible(enc, g, w_guess)
        exact = robustness(spec, {"x": values}, 1.0)
        assert exact == 1.0
        if combo[0] == "epigraph":
            assert rob[0] == pytest.approx(exact, abs=1e-9)
        else:
            assert rob[0] <= exact + 1e-9
    # no signal at all: any length fits
    assert float(encode("always[0,3](2 > 1)", {}, 1.0, t=2.0).robustness) == 1.0


def test_describe_names_the_encodings():
    x = ca.SX.sym("x", 4)
    spec = Eventually(Var("x") > 0, 0.0, 3.0) & Always(Var("x") < 2, 0.0, 3.0)
    text = encode(spec, {"x": x}, 1.0, max_encoding="smooth", smooth_max="lse", k=5).describe()
    assert text.startswith("min: epigraph, max: smooth (log-sum-exp, k=5)")
    text = encode(spec, {"x": x}, 1.0).describe()
    assert text.startswith("min: epigraph, max: smooth (Boltzmann, k=10); ")
    text = encode(spec, {"x": x}, 1.0, min_encoding="smooth", max_encoding="bilinear").describe()
    assert text.startswith("min: smooth (log-sum-exp, k=10), max: bilinear")


def test_numeric_and_mixed_signals():
    x = ca.SX.sym("x", 4)
    spec = Always(Var("x") > Var("lb"), 0.0, 3.0)
    lb = [0.0, 1.0, 2.0, 1.0]
    for given_lb in (lb, np.array(lb), ca.DM(lb), ca.SX(ca.DM(lb)).T):
        enc = encode(spec, {"x": x, "lb": given_lb}, 1.0)
        f = ca.Function("g", [x, enc.w], [enc.g])
        g = np.asarray(f([5.0, 5.0, 5.0, 5.0], [0.0])).ravel()
        np.testing.assert_allclose(-g, [5.0, 4.0, 3.0, 4.0])
    elements = [x[0], 1.0, x[2], 2.0]  # a list of SX scalars and numbers
    enc = encode(Eventually(Var("z") > 0, 0.0, 3.0), {"z": elements}, 1.0, max_encoding="bilinear")
    assert enc.w.numel() == 3  # x0, x2 and the merged constants


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("signals", "kwargs", "error", "match"),
    [
        ({"y": np.zeros(5)}, {}, SignalError, r"unknown signal\(s\) x; known signals: y"),
        ({"x": np.zeros(3)}, {}, SignalError, "too short"),
        (
            {"x": np.zeros(9)},
            {"t": 1.0, "dt": 0.5},
            SignalError,
            r"^signals too short: the formula needs samples up to t = 5 s \(evaluated at t = 1 s, "
            r"horizon 4 s\), but they cover only \[0, 4\] s \(9 samples, dt = 0.5\)$",
        ),
        ({"x": np.zeros(50)}, {"dt": 0.3}, SignalError, "not a multiple of dt"),
        ({"x": np.zeros(50)}, {"t": 0.5}, SignalError, "evaluation time"),
        (
            {"x": [0, 1, np.nan, 0, 0]},
            {},
            SignalError,
            "^signal 'x' has a non-finite value at sample 2$",
        ),
        ({}, {}, SignalError, r"^unknown signal\(s\) x; known signals: none$"),
        ({"x": np.zeros(0)}, {}, SignalError, "^signals are empty$"),
        ({"x": ca.DM([0, 1, 0, np.inf, 0])}, {}, SignalError, "non-finite value at sample 3"),
        (
            {"x": ca.vertcat(ca.SX.sym("a", 2), np.nan, ca.SX.sym("b", 2))},
            {},
            SignalError,
            "^signal 'x' has a non-finite value at sample 2$",
        ),
        ({"x": np.zeros((5, 2))}, {}, SignalError, "must be 1-D"),
        ({"x": ["a"] * 5}, {}, SignalError, "not numeric"),
        ({"x": ca.MX.sym("x", 5)}, {}, SignalError, "MX"),
        ({"x": ca.SX.sym("x", 5, 2)}, {}, SignalError, "must be a vector"),
        ({"x": np.zeros(5)}, {"dt": 0.0}, SignalError, "dt must be"),
        (
            {"x": np.zeros(5)},
            {"dt": True},
            SignalError,
            "^dt must be a finite number > 0, got True$",
        ),
        ({"x": np.zeros(5)}, {"dt": "1"}, SignalError, "^dt must be a finite number > 0, got '1'$"),
        (
            {"x": np.zeros(5)},
            {"t": -1.0},
            SignalError,
            "^t must be a finite number >= 0, got -1.0$",
        ),
        (
            {"x": np.zeros(5)},
            {"min_encoding": "bilinear"},
            ProblemError,
            "^unknown min_encoding 'bilinear'; choose one of epigraph, smooth$",
        ),
        ({"x": np.zeros(5)}, {"max_encoding": "epigraph"}, ProblemError, "max_encoding"),
        ({"x": np.zeros(5)}, {"smooth_max": "softmax"}, ProblemError, "smooth_max"),
        ({"x": np.zeros(5)}, {"k": -1.0}, ProblemError, "k must be"),
    ],
)
def test_bad_input_raises_one_clear_error(signals, kwargs, error, match):
    spec = Always(Var("x") > 0, 0.0, 4.0)
    kwargs = {"dt": 1.0, **kwargs}
    with pytest.raises(error, match=match):
        encode(spec, signals, **kwargs)


def test_not_a_formula_and_the_size_limit(monkeypatch):
    import mpc_stl.stl.encoding as encoding

    x = np.zeros(5)
    with pytest.raises(SpecError, match=r"^expected an STL formula or its text, got int$"):
        encode(42, {"x": x}, 1.0)  # type: ignore[arg-type]
    spec = Always(Var("x") > 0, 0.0, 4.0)  # 4 nodes (always, comparison, x, 0) on 5 samples
    monkeypatch.setattr(encoding, "MAX_ENCODING_TERMS", 20)
    assert float(encode(spec, {"x": x}, 1.0).robustness) == 0.0
    monkeypatch.setattr(encoding, "MAX_ENCODING_TERMS", 19)
    with pytest.raises(SignalError) as info:
        encode(spec, {"x": x}, 1.0)
    assert str(info.value) == (
        "encoding too large: a formula of 4 nodes on 5 samples; the limit is 19 node-samples "
        "(shorten the horizon or the formula)"
    )


def test_spec_text_is_parsed_and_bad_arguments_rejected():
    x = ca.SX.sym("x", 6)
    text = "eventually[0,2](x > 1 or x < -1) and (x < 2 until[1,3] x > 0)"
    values = np.array([0.5, -0.2, 1.4, 0.3, 1.1, -0.7])
    for spec in (text, parse(text)):
        enc = encode(spec, {"x": x}, 1.0, min_encoding="smooth", k=4.0)
        value = float(ca.Function("r", [x], [enc.robustness])(values))
        expected = robustness(text, {"x": values}, 1.0, semantics="smooth", k=4.0)
        assert value == pytest.approx(expected, rel=1e-9)
    with pytest.raises(SpecError):
        encode("always[0,2](x >", {"x": x}, 1.0)
    with pytest.raises(SpecError, match="expected an STL formula"):
        encode(Var("x"), {"x": x}, 1.0)
    with pytest.raises(SignalError, match="mapping"):
        encode(text, [x], 1.0)


def test_length_mismatch_and_division_by_zero():
    with pytest.raises(SignalError, match="same length"):
        encode(Var("x") > Var("y"), {"x": np.zeros(3), "y": np.zeros(4)}, 1.0)
    with pytest.raises(SignalError, match="not finite at sample 0"):
        encode(Var("x") / Var("y") > 0, {"x": np.ones(3), "y": np.zeros(3)}, 1.0)


# --------------------------------------------------------------------------- toy optimisation


def _box(xlo: float, xhi: float, ylo: float, yhi: float) -> Formula:
    return And((Var("x") > xlo, Var("x") < xhi, Var("y") > ylo, Var("y") < yhi))


REACH_AVOID = And(
    (
        Always(Not(_box(1.5, 2.5, -0.6, 0.6)), 0.0, 5.0),
        Eventually(_box(3.5, 4.5, 1.5, 2.5) | _box(3.5, 4.5, -2.5, -1.5), 3.0, 5.0),
    )
)


def _gap_bound(node: Formula, dt: float, min_encoding: str, max_encoding: str, k: float) -> float:
    """Upper bound on (exact - encoded) at an optimum: sum of per-level smoothing gaps.

    Soft-min: ln(m)/k below the min; Boltzmann: at most (m - 1)/(e k) below the max.
    """
    node = node.nnf()
    kids = node.children()
    if not kids:
        return 0.0
    m = len(kids) if isinstance(node, And | Or) else round((node.b - node.a) / dt) + 1
    below = max(_gap_bound(c, dt, min_encoding, max_encoding, k) for c in kids)
    if isinstance(node, And | Always):
        return below + (math.log(m) / k if min_encoding == "smooth" else 0.0)
    return below + ((m - 1) / (math.e * k) if max_encoding == "smooth" else 0.0)


def _solve_signal_nlp(spec, n, dt, rate, x_bounds, y_bounds, guess, combo, k=10.0):
    """Maximise the encoded robustness over free x, y samples with a rate limit, start at 0."""
    x, y = ca.SX.sym("x", n), ca.SX.sym("y", n)
    enc = encode(spec, {"x": x, "y": y}, dt, min_encoding=combo[0], max_encoding=combo[1], k=k)
    rates = ca.vertcat(ca.diff(x), ca.diff(y))
    z = ca.vertcat(x, y, enc.w)
    g = ca.vertcat(rates, enc.g)
    objective = -enc.robustness + 1e-6 * ca.sumsqr(rates)
    solver = ca.nlpsol("toy", "ipopt", {"x": z, "f": objective, "g": g}, QUIET)
    lbz = np.r_[0.0, np.full(n - 1, x_bounds[0]), 0.0, np.full(n - 1, y_bounds[0]), enc.lbw]
    ubz = np.r_[0.0, np.full(n - 1, x_bounds[1]), 0.0, np.full(n - 1, y_bounds[1]), enc.ubw]
    lbg = np.r_[np.full(2 * (n - 1), -rate), enc.lbg]
    ubg = np.r_[np.full(2 * (n - 1), rate), enc.ubg]
    warm = ca.Function("warm", [x, y], [enc.w_guess])
    w0 = np.asarray(warm(guess[0], guess[1])).ravel()
    sol = solver(x0=np.r_[guess[0], guess[1], w0], lbx=lbz, ubx=ubz, lbg=lbg, ubg=ubg)
    assert solver.stats()["success"], solver.stats()["return_status"]
    z_opt = np.asarray(sol["x"]).ravel()
    encoded = -float(sol["f"]) + 1e-6 * float(np.sum(np.diff(z_opt[: 2 * n].reshape(2, n)) ** 2))
    signals = {"x": z_opt[:n], "y": z_opt[n : 2 * n]}
    return encoded, robustness(spec, signals, dt)


@pytest.mark.parametrize("combo", COMBOS)
def test_ipopt_reach_avoid_optimum_is_sound_and_tight(combo):
    n, dt, k = 21, 0.25, 10.0
    guess = (np.linspace(0.0, 4.0, n), np.linspace(0.0, 2.0, n))  # skims the obstacle's corner
    encoded, exact = _solve_signal_nlp(
        REACH_AVOID, n, dt, 0.5, (-5.0, 5.0), (-5.0, 5.0), guess, combo, k
    )
    assert exact > 0.2  # the spec is met with margin: goal reached around the obstacle
    assert encoded <= exact + 1e-6
    assert exact - encoded <= _gap_bound(REACH_AVOID, dt, *combo, k) + 1e-3


def test_bilinear_finds_the_hand_computed_optimum():
    """1-D: x(0) = 0, |dx| <= 0.1 per step; reach x > 0.5 or x < -0.3 in [0.5, 1] s while
    always -0.7 < x < 0.35. Going down, min(-0.3 - x, x + 0.7) peaks at x = -0.5: 0.2
    (reachable from step 5, the window's first sample); going up is capped at 0.35 - 0.5."""
    spec = Eventually((Var("x") > 0.5) | (Var("x") < -0.3), 0.5, 1.0) & Always(
        (Var("x") < 0.35) & (Var("x") > -0.7), 0.0, 1.0
    )
    n = 11
    encoded, exact = _solve_signal_nlp(
        spec,
        n,
        0.1,
        0.1,
        (-2.0, 2.0),
        (0.0, 0.0),
        (np.zeros(n), np.zeros(n)),
        ("epigraph", "bilinear"),
    )
    assert encoded == pytest.approx(0.2, abs=1e-6)
    assert exact == pytest.approx(0.2, abs=1e-6)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_cases(), combo=st.sampled_from([c for c in COMBOS if c != ("smooth", "smooth")]))
def test_the_most_robust_point_the_constraints_allow_is_sound(case, combo):
    """Soundness read from the constraints themselves: IPOPT maximises the encoded robustness
    over every ``w`` that ``lbw <= w <= ubw``, ``lbg <= g <= ubg`` admit (signals fixed), and
    even that point stays <= the exact robustness. A missing or loosened constraint row
    lets the maximum exceed it."""
    formula, dt, start, values = case
    symbols = _symbols(len(values["a"]))
    enc = encode(formula, symbols, dt, start * dt, min_encoding=combo[0], max_encoding=combo[1])
    exact = robustness(formula, values, dt, start * dt)
    sig = ca.vertcat(*symbols.values())
    nlp = {"x": enc.w, "p": sig, "f": -enc.robustness, "g": enc.g}
    solver = ca.nlpsol("adversary", "ipopt", nlp, QUIET)
    w0 = _functions(enc, symbols)(_stack(values), np.zeros(enc.w.numel()))[2]
    res = solver(x0=w0, p=_stack(values), lbx=enc.lbw, ubx=enc.ubw, lbg=enc.lbg, ubg=enc.ubg)
    w, g = np.asarray(res["x"]).ravel(), np.asarray(res["g"]).ravel()
    _check_feasible(enc, g, w, tol=1e-6)
    assert -float(res["f"]) <= exact + 1e-6


# --------------------------------------------------------------------------- known signals


@pytest.mark.parametrize("max_encoding", ["smooth", "bilinear"])
def test_a_known_guard_does_not_flatten_the_robustness(max_encoding):
    """``(red > 0.5) implies (x < 0)`` with the light red and ``x`` deep on the forbidden
    side: the exact robustness is stuck at -0.5 whatever ``x`` does (the plain encoding's
    gradient in ``x`` vanishes); with ``red`` known the value follows ``x`` (a sound lower
    bound with the same sign), and with the light green it is the guard's +0.5."""
    x, red = ca.SX.sym("x"), ca.SX.sym("red")
    spec = "(red > 0.5) implies (x < 0)"
    cases = [  # known, red, value, d value / dx
        ((), 1.0, -0.5, 0.0),
        (("red",), 1.0, -3.0, -1.0),
        (("red",), 0.0, 0.5, 0.0),
    ]
    for known, light, value, slope in cases:
        exact = robustness(spec, {"x": np.array([3.0]), "red": np.array([light])}, 1.0)
        enc = encode(spec, {"x": x, "red": red}, 1.0, max_encoding=max_encoding, known=known)
        rob = enc.robustness
        f = ca.Function("f", [x, red, enc.w], [rob, ca.jacobian(rob, x), enc.w_guess])
        _, _, guess = f(3.0, light, np.zeros(enc.w.numel()))
        r, grad, _ = f(3.0, light, guess)
        assert float(r) <= exact + 1e-9 and (float(r) > 0) == (exact > 0)
        assert float(r) == pytest.approx(value, abs=1e-3)
        if max_encoding == "smooth":  # bilinear: the slope lives in the simplex weights
            assert float(grad) == pytest.approx(slope, abs=1e-3)


@pytest.mark.parametrize("max_encoding", ["smooth", "bilinear"])
def test_a_known_disjunction_with_an_epigraph_operand_guesses_from_the_signals(max_encoding):
    # the fixed operand (o1 > 0 and o2 > 0) is an epigraph variable: the guess must read its
    # guess, not the variable, or w_guess depends on w and is infeasible where w is far off
    spec = "always[0,1](((o1 > 0) and (o2 > 0)) or (x > 0))"
    names = ("o1", "o2", "x")
    values = {"o1": [-1.0, 1.0], "o2": [2.0, 1.0], "x": [3.0, 0.5]}
    symbols = {name: ca.SX.sym(name, 2) for name in names}
    enc = encode(spec, symbols, 1.0, known=("o1", "o2"), max_encoding=max_encoding)
    assert not ca.depends_on(enc.w_guess, enc.w)
    signals = ca.vertcat(*symbols.values())
    f = ca.Function("f", [signals, enc.w], [enc.robustness, enc.g, enc.w_guess])
    point = np.concatenate([values[name] for name in names])
    guess = np.asarray(f(point, np.full(enc.w.numel(), 10.0))[2]).ravel()
    value, g, _ = f(point, guess)
    assert np.all(np.asarray(g).ravel() <= enc.ubg + 1e-12)
    exact = robustness(spec, {k: np.array(v) for k, v in values.items()}, 1.0)
    assert float(value) <= exact + 1e-12


def test_a_formula_without_signals_runs_over_the_given_signals_length():
    # as the numpy semantics: an unbounded window over a constant spans the given samples
    spec = "always(1.0 > 0.0)"
    enc = encode(spec, {"x": ca.SX.sym("x", 5)}, 1.0, min_encoding="smooth", max_encoding="smooth")
    value = robustness(spec, {"x": np.zeros(5)}, 1.0, semantics="smooth")
    assert float(ca.evalf(enc.robustness)) == pytest.approx(value, abs=1e-12)
