"""The parts of ``mpc_stl.problem`` checked against independent numpy computations.

Written for the gaps a mutation run of the package found (docs/testing.md): each objective
term and the constraint rows at a known point against their formulas, the pinned history's
bounds, batched rollouts against ``Dynamics.simulate``, the cross-entropy search's documented
stopping rules, the ranking of solutions, and every argument error's whole message. No NLP is
solved here except one short local solve, so the file takes about a second.
"""

from __future__ import annotations

import re
import time

import casadi as ca
import numpy as np
import pytest

from mpc_stl import DoubleIntegrator, Problem, ProblemError, Unicycle
from mpc_stl.problem.backends import Backend, check_solver
from mpc_stl.problem.builds import Transcription
from mpc_stl.problem.rollouts import Rollouts
from mpc_stl.problem.solution import better, judge, rank, reached
from mpc_stl.problem.solve import Run, bounds
from mpc_stl.problem.strategies import SearchSettings, cross_entropy, knot_inputs
from mpc_stl.problem.transcription import dynamics_residual, parameters, point
from mpc_stl.stl.semantics import robustness
from tests.test_strategies import either_or

N = 6
SPEC = "always[0,3](y < wall) and eventually[0,3](x > 1)"
WALL = np.linspace(2.0, 0.5, N + 1)


def _spd(rng: np.random.Generator, d: int) -> np.ndarray:
    a = rng.standard_normal((d, d))
    return a @ a.T + 0.1 * np.eye(d)


def small(rng: np.random.Generator | None = None, **options) -> Problem:
    """A 6-step double integrator with a moving wall, a 2-D reference and every weight set."""
    rng = np.random.default_rng(0) if rng is None else rng
    args = {
        "u_bounds": ([-1.0, -2.0], [1.5, 2.0]),
        "x_bounds": ([-5, -5, -3, -3], [5, 5, 3, 3]),
        "Q": np.diag([0.1, 0.2, 0.3, 0.4]),
        "R": _spd(rng, 2),
        "S": _spd(rng, 2),
        "reference": (rng.normal(size=(N + 1, 2)), np.stack([_spd(rng, 2) for _ in range(N + 1)])),
        "reference_weight": 0.7,
        "robustness_weight": 3.0,
        "margin": 0.5,
        "signals": {"wall": WALL},
    }
    return Problem(DoubleIntegrator(2, dt=0.5), SPEC, np.zeros(4), N, **(args | options))


def _trajectory(prob: Problem, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    us = rng.uniform(-1, 1, size=(prob.N, prob.dynamics.nu))
    return prob.dynamics.simulate(prob.x0, us), us


def _info() -> dict:
    return {"status": "test", "success": True, "iterations": 0, "solve_time": 0.0}


@pytest.mark.parametrize("referenced", [True, False])
def test_every_cost_term_at_a_point_equals_its_formula(referenced: bool) -> None:
    """Each term against numpy; without a reference (D = 0) the tracking term is exactly 0."""
    rng = np.random.default_rng(1)
    prob = small(rng) if referenced else small(rng, reference=None)
    built = Transcription(prob).built("smooth")
    u_prev = np.array([0.3, -0.2])
    p = parameters(prob, built, prob.signals, prob.reference, u_prev)
    xs, us = _trajectory(prob, rng)
    z = point(prob, built, p, xs, us)
    info = _info() | {"solver": "ipopt", "encoding": built.description}
    sol = judge(prob, built, p, prob.signals, z, z * 0, np.zeros(built.lbg.shape[0]), info)

    tracking = 0.0
    if referenced:
        means, prec = prob.reference
        err = xs[:, :2] - means
        tracking = 0.7 / (N + 1) * np.einsum("ki,kij,kj->", err, prec, err)
    du = np.diff(np.vstack([u_prev, us]), axis=0)
    effort = sum(
        np.einsum("ki,ij,kj->", a, w, a) for a, w in ((xs, prob.Q), (us, prob.R), (du, prob.S))
    )
    rho = robustness(prob.formula, {"wall": WALL} | prob.trajectory_signals(xs, us), dt=0.5)
    s = min(sol.encoded_robustness, 0.5)
    assert sol.costs["tracking"] == pytest.approx(tracking, rel=1e-9)
    assert sol.tracking_cost == sol.costs["tracking"]
    assert sol.costs["effort"] == pytest.approx(effort, rel=1e-9)
    assert sol.costs["robustness"] == pytest.approx(-3.0 * s, rel=1e-9)
    assert sol.objective == pytest.approx(sum(sol.costs.values()), rel=1e-9)
    assert z[-1] == pytest.approx(s)
    assert sol.robustness == pytest.approx(rho, abs=1e-12)
    assert sol.encoded_robustness <= sol.robustness + 1e-9  # the smooth encoding is sound
    np.testing.assert_array_equal(sol.t, np.arange(N + 1) * 0.5)
    np.testing.assert_array_equal(sol.x, xs)
    np.testing.assert_array_equal(sol.u, us)


def test_constraint_rows_and_bounds_of_the_transcription() -> None:
    rng = np.random.default_rng(2)
    du = ([-0.4, -0.5], [0.6, 0.7])
    prob = small(rng, du_bounds=du)
    built = Transcription(prob).built("bilinear")
    lay = built.layout
    p = parameters(prob, built, prob.signals, prob.reference, np.zeros(2))
    xs, us = _trajectory(prob, rng)
    bent = xs + rng.normal(scale=0.1, size=xs.shape)
    z = point(prob, built, p, bent, us)
    g = np.asarray(ca.Function("g", [built.nlp["x"], built.nlp["p"]], [built.nlp["g"]])(z, p))
    g = g.ravel()
    # dynamics rows: x_{k+1} - f(x_k, u_k), sample after sample
    residual = bent[1:] - np.array(
        [prob.dynamics.next_state(x, u) for x, u in zip(bent, us, strict=False)]
    )
    np.testing.assert_allclose(g[: 4 * N], residual.ravel(), atol=1e-12)
    assert dynamics_residual(prob, built, z) == pytest.approx(np.abs(residual).max())
    assert dynamics_residual(prob, built, point(prob, built, p, xs, us)) < 1e-12
    # rate rows: u_0 - u_prev, u_1 - u_0, ... within the tiled rate bounds
    rows = built.du_rows
    np.testing.assert_allclose(g[rows], np.diff(np.vstack([np.zeros(2), us]), axis=0).ravel())
    np.testing.assert_array_equal(built.lbg[rows], np.tile(du[0], N))
    np.testing.assert_array_equal(built.ubg[rows], np.tile(du[1], N))
    # the last row: encoded robustness - s >= 0
    assert g[-1] == pytest.approx(float(built.encoded(z, p)) - z[-1])
    assert (built.lbg[-1], built.ubg[-1]) == (0.0, np.inf)
    # decision bounds: states, inputs, s <= margin
    np.testing.assert_array_equal(built.lbz[lay.states], np.tile(prob.x_bounds[0], N + 1))
    np.testing.assert_array_equal(built.ubz[lay.inputs], np.tile(prob.u_bounds[1], N))
    assert (built.lbz[-1], built.ubz[-1]) == (-np.inf, 0.5)
    assert lay.n_z == built.lbz.shape[0] == z.shape[0]
    back_x, back_u = lay.trajectory(z)
    np.testing.assert_array_equal(back_x, bent)
    np.testing.assert_array_equal(back_u, us)


def test_a_pinned_history_fixes_its_entries_and_frees_its_rows() -> None:
    rng = np.random.default_rng(3)
    prob = small(rng, du_bounds=([-0.4, -0.5], [0.6, 0.7]))
    built = Transcription(prob).built("smooth")
    xs, us = _trajectory(prob, rng)
    m = 2
    fixed_x, fixed_u = prob.check_fixed(m, xs[: m + 1], us[:m], prob.x0)
    lbz, ubz, lbg, ubg = bounds(prob, built, prob.x0, fixed_x, fixed_u)
    lay = built.layout
    states, inputs = lay.pinned(m)
    assert (states, inputs) == (slice(0, 4 * (m + 1)), slice(4 * (N + 1), 4 * (N + 1) + 2 * m))
    np.testing.assert_array_equal(lbz[states], xs[: m + 1].ravel())
    np.testing.assert_array_equal(ubz[inputs], us[:m].ravel())
    free = np.ones(lay.n_z, bool)
    free[states] = free[inputs] = False
    np.testing.assert_array_equal(lbz[free], built.lbz[free])
    np.testing.assert_array_equal(ubz[free], built.ubz[free])
    past = np.zeros(built.lbg.shape[0], bool)
    past[: 4 * m] = True
    past[built.du_rows.start : built.du_rows.start + 2 * m] = True
    assert np.all(np.isneginf(lbg[past])) and np.all(np.isposinf(ubg[past]))
    np.testing.assert_array_equal(lbg[~past], built.lbg[~past])
    np.testing.assert_array_equal(ubg[~past], built.ubg[~past])
    # without a history only x0 is pinned and every row keeps its bounds
    lbz, _, lbg, _ = bounds(prob, built, prob.x0, prob.x0[None], np.zeros((0, 2)))
    np.testing.assert_array_equal(lbz[:4], prob.x0)
    np.testing.assert_array_equal(lbg, built.lbg)


def test_batched_rollouts_equal_one_by_one_simulation() -> None:
    rng = np.random.default_rng(4)
    du = (np.array([-0.3, -0.2]), np.array([0.25, 0.4]))
    prob = small(rng, du_bounds=du)
    rollouts = Rollouts(prob)
    xs, us = _trajectory(prob, rng)
    m = 2
    u_free = rng.uniform(-3, 3, size=(5, N - m, 2))  # beyond the bounds and the rates
    bx, bu = rollouts.trajectories(xs[: m + 1], us[:m], np.zeros(2), u_free)
    for b in range(5):
        last, limited = us[m - 1], []
        for target in u_free[b]:  # rate-limited from the last pinned input, then clipped
            last = last + np.clip(target - last, *du)
            limited.append(np.clip(last, *prob.u_bounds))
        np.testing.assert_allclose(bu[b], np.vstack([us[:m], limited]))
        np.testing.assert_allclose(bx[b], prob.dynamics.simulate(prob.x0, bu[b]), atol=1e-12)
    # without a history the rates start from u_prev
    u_prev = np.array([1.0, -1.0])
    _, bu = rollouts.trajectories(prob.x0[None], np.zeros((0, 2)), u_prev, np.zeros((1, N, 2)))
    np.testing.assert_allclose(bu[0, 0], u_prev + np.clip(-u_prev, *du))


def test_batched_scores_are_exact_and_penalise_leaving_the_state_bounds() -> None:
    rng = np.random.default_rng(5)
    prob = small(rng, x_bounds=([-5, -5, -0.6, -3], [5, 5, 0.6, 3]))
    us = rng.uniform(-1, 1, size=(6, N, 2))
    xs = np.stack([prob.dynamics.simulate(prob.x0, u) for u in us])
    scores, feasible = Rollouts(prob).score(prob.signals, xs, us)
    rho = [
        robustness(prob.formula, {"wall": WALL} | prob.trajectory_signals(x, u), dt=0.5)
        for x, u in zip(xs, us, strict=True)
    ]
    violation = np.maximum(np.abs(xs[:, :, 2]) - 0.6, 0).max(axis=1)
    assert feasible.tolist() == (violation == 0).tolist() and 0 < feasible.sum() < 6
    np.testing.assert_allclose(scores, np.where(feasible, rho, np.minimum(rho, -violation)))
    np.testing.assert_allclose(prob.robustness_of(xs, us), scores)
    other = {"wall": WALL - 1.0}
    np.testing.assert_allclose(
        prob.robustness_of(xs, us, other)[feasible],
        [
            robustness(prob.formula, other | prob.trajectory_signals(x, u), dt=0.5)
            for x, u in zip(xs[feasible], us[feasible], strict=True)
        ],
    )


def test_batched_outputs_equal_the_trajectory_signals() -> None:
    rng = np.random.default_rng(6)
    prob = Problem(
        Unicycle(0.2),
        "eventually[0,1](fx > 0.5)",
        [0, 0, 0.3],
        N,
        u_bounds=([0, -1], [2, 1]),
        outputs={"fx": lambda x, u: x[0] + ca.cos(x[2]) * u[0], "fy": lambda x, u: x[1] * u[1]},
    )
    us = rng.uniform(-1, 2, size=(3, N, 2))
    xs = np.stack([prob.dynamics.simulate(prob.x0, u) for u in us])
    batched = Rollouts(prob).signals(xs, us)
    for b in range(3):
        one = prob.trajectory_signals(xs[b], us[b])
        assert set(one) == set(batched)
        for name, row in one.items():
            np.testing.assert_allclose(batched[name][b], row, atol=1e-12)


def test_knot_inputs_interpolate_linearly_between_evenly_spread_knots() -> None:
    rng = np.random.default_rng(7)
    knots = rng.normal(size=(3, 4, 2))
    u = knot_inputs(knots, 10)
    pos = np.linspace(0, 3, 10)
    for b in range(3):
        for j in range(2):
            np.testing.assert_allclose(u[b, :, j], np.interp(pos, np.arange(4), knots[b, :, j]))


class _Counter:
    """``evaluate`` for the cross-entropy search: a score per sequence, and the calls made."""

    def __init__(self, score) -> None:
        self.score, self.calls, self.seen = score, 0, []

    def __call__(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        self.seen.append(u)
        return self.score(u), np.ones(len(u), bool)


def _search(evaluate, *, target=np.inf, out_of_time=lambda: False, seeds=(), **settings):
    low, high = np.array([-1.0, -2.0]), np.array([1.0, 0.5])
    options = {"samples": 20, "iterations": 30, "patience": 3} | settings
    return cross_entropy(
        evaluate,
        low,
        high,
        12,
        SearchSettings(**options),
        np.random.default_rng(0),
        target=target,
        out_of_time=out_of_time,
        seeds=seeds,
    )


def test_cross_entropy_finds_the_maximum_inside_the_box() -> None:
    goal = np.array([0.4, -1.5])
    evaluate = _Counter(lambda u: -((u - goal) ** 2).mean(axis=(1, 2)))
    best = _search(evaluate, samples=64, patience=30)
    assert best.score > -0.01 and best.feasible
    np.testing.assert_allclose(best.inputs, np.broadcast_to(goal, (12, 2)), atol=0.25)
    seen = np.concatenate(evaluate.seen)
    assert seen.shape[1:] == (12, 2) and seen.shape[0] == 64 * evaluate.calls
    assert np.all(seen >= [-1.0, -2.0]) and np.all(seen <= [1.0, 0.5])


def test_cross_entropy_stops_as_documented() -> None:
    flat = _Counter(lambda u: np.zeros(len(u)))
    _search(flat)
    assert flat.calls == 4  # the first population, then 3 (patience) without improvement
    capped = _Counter(lambda u: -np.abs(u).sum(axis=(1, 2)))
    _search(capped, iterations=2, patience=30)
    assert capped.calls == 2
    timed = _Counter(lambda u: -np.abs(u).sum(axis=(1, 2)))
    _search(timed, out_of_time=lambda: True)
    assert timed.calls == 1
    # a seed that reaches the target is scored first, and the search stops there
    seed = np.full((12, 2), 0.25)
    reach = _Counter(lambda u: -np.abs(u - 0.25).max(axis=(1, 2)))
    best = _search(reach, target=0.0, seeds=(seed,))
    assert reach.calls == 1 and len(reach.seen[0]) == 21
    np.testing.assert_array_equal(best.inputs, seed)
    assert best.score == 0.0


def test_solutions_rank_by_robustness_up_to_the_margin_then_by_objective() -> None:
    prob = small()
    sol = prob.solve(strategy="local", search=SearchSettings(rounds=1))
    assert prob.rank(sol) == rank(sol, 0.5) == (min(sol.robustness, 0.5), -sol.objective)
    high = sol.__class__(**(vars(sol) | {"robustness": 2.0, "objective": 10.0}))
    low_cost = sol.__class__(**(vars(sol) | {"robustness": 0.6, "objective": 1.0}))
    weak = sol.__class__(**(vars(sol) | {"robustness": 0.4, "objective": 0.0}))
    assert better(high, low_cost, 0.5) is low_cost  # both beyond the margin: the cheaper
    assert better(low_cost, weak, 0.5) is low_cost
    assert better(None, weak, 0.5) is weak
    assert better(low_cost, low_cost.__class__(**vars(low_cost)), 0.5) is low_cost  # ties keep
    assert reached(low_cost, 0.5) and not reached(weak, 0.5) and not reached(None, 0.5)
    near = sol.__class__(**(vars(sol) | {"robustness": 3.0 - 2e-6}))
    assert reached(near, 3.0) and not reached(near, 3.0 + 1e-5)
    near = sol.__class__(**(vars(sol) | {"robustness": 0.5 - 0.5e-6}))
    assert reached(near, 0.5) and not reached(
        near.__class__(**(vars(near) | {"robustness": 0.5 - 2e-6})), 0.5
    )


def test_default_features_and_the_sample_box() -> None:
    rng = np.random.default_rng(8)
    x = rng.normal(size=4)
    assert small().features(ca.SX.sym("x", 4)).shape == (2, 1)
    np.testing.assert_allclose(np.asarray(ca.DM(small().features(ca.DM(x)))).ravel(), x[:2])
    full = small(reference=(np.zeros((N + 1, 4)), np.tile(np.eye(4), (N + 1, 1, 1))))
    np.testing.assert_allclose(np.asarray(full.features(ca.DM(x))).ravel(), x)
    pose = Problem(
        Unicycle(0.5),
        "eventually[0,1](x > 1)",
        [0, 0, 0],
        4,
        reference=(np.zeros((5, 4)), np.tile(np.eye(4), (5, 1, 1))),
    )
    q = np.array([1.0, 2.0, 0.7])
    np.testing.assert_allclose(
        np.asarray(pose.features(ca.DM(q))).ravel(), [1.0, 2.0, np.cos(0.7), np.sin(0.7)]
    )
    message = (
        "no default feature map from states ('x', 'y', 'vx', 'vy') to a 3-D reference; "
        "pass features=..."
    )
    with pytest.raises(ProblemError, match=re.escape(message)):
        small(reference=(np.zeros((N + 1, 3)), np.tile(np.eye(3), (N + 1, 1, 1))))
    box = small(u_bounds=([-2.0, -np.inf], [np.inf, 3.0])).sample_box()
    np.testing.assert_array_equal(box[0], [-2.0, -1.0])
    np.testing.assert_array_equal(box[1], [1.0, 3.0])


BAD_DEFINITIONS = [
    (
        {"dynamics": "unicycle"},
        "dynamics must be a Dynamics (Unicycle, DoubleIntegrator or Dynamics.from_casadi), got str",
    ),
    ({"spec": 3}, "spec must be STL text or a Formula, got int"),
    ({"solver_options": [1]}, "solver_options must be a mapping of option names, got a list"),
    ({"margin": 0.0}, "margin must be positive (use np.inf for no cap), got 0"),
    ({"margin": float("nan")}, "margin must be positive (use np.inf for no cap), got nan"),
    ({"features": 3}, "features must be a function of the state, got 3"),
    ({"signals": [1]}, "signals must be a mapping name -> array, got a list"),
    (
        {"signals": {}},
        "the spec reads unknown signal(s) ['wall']; known: states/inputs "
        "['ax', 'ay', 'vx', 'vy', 'x', 'y'] and given signals []",
    ),
    (
        {"signals": {"wall": np.zeros(N)}},
        f"signal 'wall' must be 1-D with N + 1 = {N + 1} samples, got shape ({N},)",
    ),
    ({"signals": {"wall": np.full(N + 1, np.inf)}}, "signal 'wall' contains NaN or inf"),
    (
        {"spec": "always[0,3.5](y < wall)"},
        "the spec needs 3.5 s of trajectory but the horizon covers only 6 steps x 0.5 s = 3 s",
    ),
    ({"x0": [0, 0, 9, 0]}, "x0[2] (vx) = 9 lies outside x_bounds [-3, 3]"),
    ({"x0": [0, 0, np.nan, 0]}, "x0 contains NaN or inf"),
    ({"x0": np.zeros(3)}, "x0 must have 4 entries, got shape (3,)"),
    ({"u_bounds": "ab"}, "u_bounds must be a (lower, upper) pair, got 'ab'"),
    ({"u_bounds": (1, 2, 3)}, "u_bounds must be a (lower, upper) pair"),
    (
        {"u_bounds": ([0, 0, 0], [1, 1, 1])},
        "u_bounds must be two arrays of 2 entries, got (3,), (3,)",
    ),
    ({"u_bounds": ([0, np.nan], 1)}, "u_bounds contains NaN"),
    (
        {"u_bounds": ([0, 2], 1)},
        "u_bounds must satisfy lower <= upper: entry 1 has lower 2 > upper 1",
    ),
    ({"Q": np.full(4, np.inf)}, "Q contains NaN or inf"),
    ({"R": np.ones(3)}, "R must be (2, 2) or a diagonal of 2, got (3,)"),
    ({"reference": 3}, "reference must be (means, precisions) arrays: "),
    (
        {"reference": (np.zeros((N, 2)), np.zeros((N, 2, 2)))},
        f"reference means must have shape ({N + 1}, D), got ({N}, 2)",
    ),
    (
        {"reference": (np.zeros((N + 1, 2)), np.zeros((N + 1, 2, 3)))},
        f"reference precisions must have shape ({N + 1}, 2, 2), got ({N + 1}, 2, 3)",
    ),
    (
        {"reference": (np.full((N + 1, 2), np.nan), np.zeros((N + 1, 2, 2)))},
        "reference contains NaN or inf",
    ),
    (
        {"reference": (np.zeros((N + 1, 2)), np.full((N + 1, 2, 2), np.inf))},
        "reference contains NaN or inf",
    ),
    ({"features": lambda x: x[:3]}, "features(x) has shape (3, 1), reference has D = 2"),
    ({"outputs": {"x": lambda x, u: x[0]}}, "outputs ['x'] clash with state / input names"),
    ({"outputs": {"o": lambda x, u: x[:2]}}, "every output must be a scalar expression of (x, u)"),
]


@pytest.mark.parametrize(("change", "message"), BAD_DEFINITIONS)
def test_bad_definitions_name_the_argument_in_one_message(change: dict, message: str) -> None:
    args = {"dynamics": DoubleIntegrator(2, dt=0.5), "spec": SPEC, "x0": np.zeros(4), "horizon": N}
    args |= {
        "x_bounds": ([-5, -5, -3, -3], [5, 5, 3, 3]),
        "signals": {"wall": WALL},
        "reference": (np.zeros((N + 1, 2)), np.tile(np.eye(2), (N + 1, 1, 1))),
    }
    tail = "" if message.endswith(" ") else "$"  # an error of numpy's follows the colon
    with pytest.raises(ProblemError, match="^" + re.escape(message) + tail):
        Problem(**(args | change))


def test_bad_fixed_histories() -> None:
    prob = small()
    xs, us = _trajectory(prob, np.random.default_rng(9))
    for m in (0, N + 1):
        with pytest.raises(
            ProblemError, match=re.escape(f"fixed_steps must be in 1..{N}, got {m}") + "$"
        ):
            prob.check_fixed(m, xs, us, prob.x0)
    message = "fixed_x must be (3, 4) and fixed_u (2, 2), got (4, 4) and (2, 2)"
    with pytest.raises(ProblemError, match="^" + re.escape(message) + "$"):
        prob.check_fixed(2, xs[:4], us[:2], prob.x0)
    with pytest.raises(ProblemError, match=r"^fixed_x\[0\] must equal x0$"):
        prob.check_fixed(2, xs[:3] + 1, us[:2], prob.x0)


def test_bad_solvers() -> None:
    with pytest.raises(
        ProblemError,
        match=re.escape("unknown solver 'cplex'; choose one of ('ipopt', 'fatrop', 'sqpmethod')")
        + "$",
    ):
        check_solver("cplex")
    message = (
        "solver 'fatrop' cannot be stopped at a time limit (it has no iteration callback); "
        "use ipopt or sqpmethod, or give no time_limit"
    )
    with pytest.raises(ProblemError, match="^" + re.escape(message) + "$"):
        check_solver("fatrop", timed=True)
    check_solver("fatrop")
    check_solver("sqpmethod", timed=True)
    check_solver("ipopt", timed=True, realtime=True)
    check_solver("sqpmethod", realtime=True)  # untimed: any solver
    message = (
        "solver 'sqpmethod' cannot be stopped at the budget (it stops only between SQP "
        "iterations, and one iteration, a qrqp QP solve, took over 6 min on valet-a); use "
        "ipopt, or run untimed"
    )
    with pytest.raises(ProblemError, match="^" + re.escape(message) + "$"):
        check_solver("sqpmethod", True, limit="the budget", remedy="run untimed", realtime=True)
    built = Transcription(small()).built("smooth")
    with pytest.raises(ProblemError, match=r"^solver 'ipopt' cannot be built for this problem: "):
        Backend("ipopt", built.nlp, {"no_such_option": 1})
    with pytest.raises(
        ProblemError,
        match=r"^unknown strategy 'best'; choose one of \('auto', 'local', 'sampling', 'continuation'\)$",
    ):
        small().solve(strategy="best")
    with pytest.raises(
        ProblemError, match=r"^unknown encoding 'milp'; choose one of \('smooth', 'bilinear'\)$"
    ):
        small().prepare(encoding="milp")
    with pytest.raises(ProblemError, match=r"^unknown solver 'cplex'"):
        small().prepare(solver="cplex")


def _bowl() -> tuple[dict, dict]:
    """min (x0 - p)^2 + (x1 - 2p)^2 s.t. x0^2 + x1 <= 1, x1 >= 0.95: at p = 1 both constraints
    are active, so the optimum is (sqrt(0.05), 0.95)."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] - 2 * p) ** 2, "g": x[0] ** 2 + x[1]}
    args = {"x0": [3.0, -2.0], "p": 1.0, "lbx": [-10, 0.95], "ubx": [10, 10], "ubg": 1.0}
    return nlp, args | {"lbg": -np.inf}


@pytest.mark.parametrize("solver", ["sqpmethod", "fatrop"])
def test_solvers_without_warm_multipliers_ignore_the_given_ones(solver: str, capfd) -> None:
    """Only IPOPT reads the start multipliers; the others solve from the given start point,
    parameters and bounds alone (given multipliers change sqpmethod's iterates, measured).
    Quietly: no solver output and no timing table."""
    nlp, args = _bowl()
    backend = Backend(solver, nlp, {})
    plain = backend.solve(args)
    assert capfd.readouterr().out == ""
    a = np.sqrt(0.05)
    np.testing.assert_allclose(plain.z, [a, 0.95], atol=1e-6)
    # KKT at the optimum: grad f + lam_g grad g + lam_x = 0, with x0's bounds inactive
    lam_g = (1 - a) / a
    np.testing.assert_allclose(plain.lam_g, [lam_g], rtol=1e-5)
    np.testing.assert_allclose(plain.lam_x, [0.0, 2.1 - lam_g], rtol=1e-5, atol=1e-6)
    assert plain.success and not plain.interrupted
    assert (
        plain.status == {"sqpmethod": "Solve_Succeeded", "fatrop": "fatrop return code 0"}[solver]
    )
    for lam in ({"lam_x0": [30.0, -40.0]}, {"lam_g0": [50.0]}):
        warm = backend.solve(args | lam)
        np.testing.assert_array_equal(warm.z, plain.z)
        assert warm.iterations == plain.iterations


@pytest.mark.parametrize("solver", ["ipopt", "sqpmethod"])
def test_a_call_the_solver_refuses_comes_back_unsuccessful_at_the_start_point(solver: str) -> None:
    """With the given multipliers for IPOPT; none for sqpmethod, which does not take them."""
    nlp, args = _bowl()
    start = {"x0": [1.0, 2.0, 3.0], "lam_x0": [4.0, 5.0, 6.0], "lam_g0": [7.0]}  # x0: 3 != 2
    raw = Backend(solver, nlp, {}).solve(args | start)
    np.testing.assert_array_equal(raw.z, start["x0"])
    kept = solver == "ipopt"
    np.testing.assert_array_equal(raw.lam_x, start["lam_x0"] if kept else np.zeros(0))
    np.testing.assert_array_equal(raw.lam_g, start["lam_g0"] if kept else np.zeros(0))
    assert raw.status.startswith(f"solver error: Error in Function::call for 'stl_{solver}'")
    assert "\n" not in raw.status  # the first line of CasADi's message
    assert raw.success is False and raw.iterations == -1 and raw.interrupted is False


def test_a_built_fatrop_refuses_a_deadline() -> None:
    nlp, args = _bowl()
    message = (
        "solver 'fatrop' cannot be stopped at a time limit (it has no iteration callback); "
        "use ipopt or sqpmethod, or give no time_limit"
    )
    with pytest.raises(ProblemError, match="^" + re.escape(message) + "$"):
        Backend("fatrop", nlp, {}).solve(args, deadline=time.perf_counter() + 60.0)


def _stay(**options) -> Problem:
    """At rest the box is satisfied by 0.05; any other input sequence moves the point and does
    worse."""
    return Problem(
        DoubleIntegrator(2, dt=0.5),
        "always[0,3](abs(x) < 0.05 and abs(y) < 0.05)",
        np.zeros(4),
        N,
        u_bounds=([-1, -1], [1, 1]),
        **options,
    )


def test_sampling_scores_the_zero_inputs_in_its_first_population() -> None:
    # the best of a first population of 4 random sequences + the zero seed is the seed
    prob = _stay()
    search = SearchSettings(samples=4, elite=0.5, rounds=1)
    sol = prob.solve(strategy="sampling", search=search, time_limit=1e-9)
    assert sol.status == "sampled rollout (ranked above its NLP refinements)"
    np.testing.assert_array_equal(sol.u, 0.0)
    assert sol.robustness == pytest.approx(0.05)


def test_a_failed_solve_after_a_pinned_history_keeps_the_history() -> None:
    prob = small(solver_options={"ipopt.max_iter": 1})
    xs, us = _trajectory(prob, np.random.default_rng(10))
    m = 2
    sol = prob.solve(strategy="local", fixed_steps=m, fixed_x=xs[: m + 1], fixed_u=us[:m])
    assert not sol.success and sol.status.endswith("(best verified rollout kept)")
    np.testing.assert_array_equal(sol.u[:m], us[:m])
    np.testing.assert_allclose(sol.x, prob.dynamics.simulate(prob.x0, sol.u), atol=1e-12)


def test_continuation_out_of_time_after_its_first_stage_returns_that_stage(monkeypatch) -> None:
    prob = small()
    guess = _trajectory(prob, np.random.default_rng(11))
    monkeypatch.setattr(Run, "out_of_time", lambda self: True)  # also no second start
    first = small(k=1.0).solve(strategy="local", initial_guess=guess)
    search = SearchSettings(continuation=(1.0, 3.0))
    sol = prob.solve(strategy="continuation", search=search, initial_guess=guess)
    np.testing.assert_allclose(sol.x, first.x, atol=1e-9)
    assert sol.iterations == first.iterations
    # judged by the problem's own NLP (k = 10), not the stage's
    built = Transcription(prob).built("smooth")
    assert sol.encoding == built.description != first.encoding
    p = parameters(prob, built, prob.signals, prob.reference, np.zeros(2))
    z = point(prob, built, p, sol.x, sol.u)
    assert sol.encoded_robustness == pytest.approx(float(built.encoded(z, p)), abs=1e-12)
    assert sol.objective == pytest.approx(float(built.objective(z, p)), abs=1e-12)


def test_sampling_stops_after_the_first_round_that_reaches_the_margin() -> None:
    prob = _stay(margin=0.04)  # the zero seed reaches it in the first round
    one = prob.solve(strategy="sampling", search=SearchSettings(rounds=1))
    five = prob.solve(strategy="sampling", search=SearchSettings(rounds=5))
    assert one.robustness >= 0.04 and one.iterations > 0
    assert five.iterations == one.iterations
    np.testing.assert_array_equal(five.x, one.x)


def test_auto_and_sampling_use_an_initial_guess_as_documented() -> None:
    prob = either_or(k=20.0)  # at k = 20 the local solve from rest misses (test_strategies)
    # the default start point (rest at x0) given as a guess: its local solve misses the spec
    guess = (np.tile(prob.x0, (prob.N + 1, 1)), np.zeros((prob.N, 2)))
    local = prob.solve(strategy="local", initial_guess=guess)
    # auto: a local solve from the guess, then sampling because it misses the margin
    auto = prob.solve(initial_guess=guess)
    assert local.robustness < 0 < auto.robustness
    assert auto.iterations > local.iterations
    # sampling ignores the guess
    plain = prob.solve(strategy="sampling")
    guessed = prob.solve(strategy="sampling", initial_guess=guess)
    assert guessed.iterations == plain.iterations
    np.testing.assert_array_equal(guessed.x, plain.x)
    # auto from a guess whose local solve reaches the margin is that local solve
    stay = _stay(margin=0.04)
    near = _trajectory(stay, np.random.default_rng(12))
    near = (near[0] * 1e-3, near[1] * 1e-3)
    one = stay.solve(strategy="local", initial_guess=near)
    assert one.robustness >= 0.04
    auto = stay.solve(initial_guess=near)
    assert auto.iterations == one.iterations
    np.testing.assert_array_equal(auto.x, one.x)


def _runaway(**options) -> Problem:
    """Moving at 1 m/s towards x = 0.5 with at most 0.1 m/s^2 of braking: every trajectory
    leaves the state bounds, while the spec (y above 1 within 3 s) can be met."""
    return Problem(
        DoubleIntegrator(2, dt=0.5),
        "eventually[0,3](y > 1)",
        np.array([0.0, 0.0, 1.0, 0.0]),
        N,
        u_bounds=([-0.1, -1], [0.1, 1]),
        x_bounds=([-1, -5, -3, -3], [0.5, 5, 3, 3]),
        **options,
    )


def test_sampling_out_of_time_outside_the_state_bounds_returns_its_penalised_rollout() -> None:
    # out of time after the first population, no NLP solve runs
    prob = _runaway()
    sol = prob.solve(strategy="sampling", time_limit=1e-9)  # it raised a TypeError
    assert sol.status == "sampled rollout outside the state bounds (no time for an NLP solve)"
    assert not sol.success and sol.iterations == 0
    np.testing.assert_allclose(sol.x, prob.dynamics.simulate(prob.x0, sol.u), atol=1e-12)
    assert sol.robustness == prob.robustness_of(sol.x[None], sol.u[None])[0] < 0


def test_the_seed_makes_sampling_reproducible_and_auto_stops_once_sampling_reaches_it() -> None:
    prob = small()
    one, two = (prob.solve(strategy="sampling", seed=3) for _ in range(2))
    np.testing.assert_array_equal(one.x, two.x)
    assert one.iterations == two.iterations
    # without a guess auto samples first; reaching the margin, it adds no NLP solve
    stay = _stay(margin=0.04)
    sampled = stay.solve(strategy="sampling")
    assert sampled.robustness >= 0.04
    assert stay.solve().iterations == sampled.iterations


def test_a_failed_solve_keeps_its_rollout_penalised_for_leaving_the_state_bounds() -> None:
    # an NLP stopped after one iteration keeps a rollout, which must rank as robustness_of
    # ranks it, not by the spec alone
    prob = _runaway(solver_options={"ipopt.max_iter": 1})
    us = np.tile([-0.1, 1.0], (N, 1))
    xs = prob.dynamics.simulate(prob.x0, us)
    sol = prob.solve(strategy="local", initial_guess=(xs, us))
    assert not sol.success and "best verified rollout kept" in sol.status
    values = prob.signals | prob.trajectory_signals(sol.x, sol.u)
    assert robustness(prob.formula, values, dt=0.5) > 0  # the spec alone is satisfied
    violation = float(np.max(sol.x[:, 0] - 0.5))
    assert violation > 0
    assert sol.robustness == pytest.approx(-violation)
    assert sol.robustness == prob.robustness_of(sol.x[None], sol.u[None])[0]
