"""The big-M MILP baseline: exact optima, soundness, agreement with hand / brute-force optima."""

import itertools

import numpy as np
import pytest
import shapely
from test_problem import EITHER_OR, REACH_AVOID, U_BOUNDS

from mpc_stl import DoubleIntegrator, ProblemError, Unicycle
from mpc_stl.errors import SignalError
from mpc_stl.milp import MILPProblem
from mpc_stl.problem import Problem
from mpc_stl.stl.semantics import robustness

X_BOUNDS = ([-1, -1, -3, -3], [6, 6, 3, 3])
TOL = 1e-6


def _reach_avoid(spec: str, **kwargs) -> MILPProblem:
    dyn = DoubleIntegrator(2, dt=0.4)
    return MILPProblem(dyn, spec, np.zeros(4), 15, u_bounds=U_BOUNDS, x_bounds=X_BOUNDS, **kwargs)


def _check_exact_and_feasible(prob: MILPProblem, sol) -> None:
    assert sol.success and sol.status == "optimal"
    assert sol.robustness == pytest.approx(sol.encoded_robustness, abs=TOL)
    np.testing.assert_allclose(prob.dynamics.simulate(sol.x[0], sol.u), sol.x, atol=1e-6)
    lo, hi = prob.u_bounds
    assert np.all(sol.u >= lo - TOL) and np.all(sol.u <= hi + TOL)
    assert np.all(sol.x >= np.asarray(X_BOUNDS[0]) - TOL)
    assert np.all(sol.x <= np.asarray(X_BOUNDS[1]) + TOL)


@pytest.mark.parametrize("spec", [REACH_AVOID, EITHER_OR], ids=["reach-avoid", "either-or"])
def test_optimal_and_at_least_the_nlp(spec):
    prob = _reach_avoid(spec)
    sol = prob.solve()
    _check_exact_and_feasible(prob, sol)
    # the goal box is 1 m wide: no trajectory can be more robust than 0.5
    assert sol.robustness == pytest.approx(0.5, abs=TOL)
    pts = shapely.points(sol.x[:, :2])
    assert not shapely.intersects(pts, shapely.box(2, 1.5, 3, 3.5)).any()
    assert shapely.within(pts[10:], shapely.box(4, 4, 5, 5)).any()
    assert sol.solver == "highs" and sol.encoding.startswith("big-M MILP")
    assert sol.iterations >= 0 and sol.z.size == 0

    nlp = Problem(
        prob.dynamics, spec, np.zeros(4), 15, u_bounds=U_BOUNDS, x_bounds=X_BOUNDS, margin=np.inf
    )
    local = nlp.solve(encoding="bilinear", restarts=2)
    assert sol.robustness >= local.robustness - TOL


def test_two_sided_encoding_has_the_same_optimum():
    one = _reach_avoid(REACH_AVOID).solve()
    prob = _reach_avoid(REACH_AVOID, encoding="two-sided")
    two = prob.solve()
    _check_exact_and_feasible(prob, two)
    assert two.robustness == pytest.approx(one.robustness, abs=TOL)
    assert "two-sided" in two.encoding and "one-sided" in one.encoding


# 1-D double integrator, dt = 1, |a| <= 1, from rest at 0: x1 = a0 / 2, x2 = 3 a0 / 2 + a1 / 2
HAND = [
    # max(x_k) - 1 against 1.6 - max(x_k): best max(x_k) = 1.3
    ("eventually[0,2](x > 1) and always[0,2](x < 1.6)", None, 0.3),
    # x2 <= 2 at most
    ("eventually[0,2](x > 3)", None, -1.0),
    # the position bound caps the reach
    ("eventually[0,2](x > 3)", 1.2, -1.8),
    # until: max(q0, min(q1, p0), min(q2, p0, p1)); best a0 = 0.45, a1 = 1
    ("(x < 0.4) until[0,2] (x > 1)", None, 0.175),
    # abs split into two linear predicates: x2 = 0.5 with x1 <= 0.25 + ...
    ("eventually[2,2](abs(x - 0.5) < 0.25)", None, 0.25),
]


@pytest.mark.parametrize("encoding", ["one-sided", "two-sided"])
@pytest.mark.parametrize(("spec", "x_max", "expected"), HAND)
def test_hand_computed_optima(spec, x_max, expected, encoding):
    x_bounds = None if x_max is None else ([-5, -5], [x_max, 5])
    prob = MILPProblem(
        DoubleIntegrator(1, dt=1.0),
        spec,
        [0, 0],
        2,
        u_bounds=([-1], [1]),
        x_bounds=x_bounds,
        encoding=encoding,
    )
    sol = prob.solve()
    assert sol.success
    assert sol.encoded_robustness == pytest.approx(expected, abs=TOL)
    assert sol.robustness == pytest.approx(expected, abs=TOL)


GRID_SPECS = [
    "not ((x > 0.3) until[0,2] (x < -0.2))",  # a release in NNF
    "always[0,1](eventually[0,2](x > 0.2) or vx < -0.5)",
    "(x > -0.1 and ax < 0.5) until[1,3] (x < -0.3)",
    "eventually[1,3](always[0,1](x > 0.1)) and always[0,4](abs(vx) < 0.9)",
    # until and release evaluated after t = 0: their prefixes start at the evaluation time
    "always[1,2]((x < 0.5) until[0,2] (x > 0.1))",
    "eventually[0,1](not ((x > -0.2) until[1,2] (vx > 0.4)))",
    # a lower bound > 0: every term of the release's outer min is an inner max
    "not ((x > 0.3) until[1,3] (x < -0.2))",
    # a known signal: predicates of it alone are constants inside the min / max nodes
    "always[0,4](red < 0.5 or x > 0.2) and eventually[0,4](red > 0.5 and vx > 0.1)",
    # a predicate of constants, up to the last sample
    "always[2,4](x > -0.5 or 2 > 3)",
]
RED = np.array([0.0, 1.0, 1.0, 0.0, 0.0])


@pytest.mark.parametrize("encoding", ["one-sided", "two-sided"])
@pytest.mark.parametrize("spec", GRID_SPECS)
def test_matches_brute_force_over_an_input_grid(spec, encoding):
    """The MILP's optimum is exact (two-sided: the root equals the exact robustness at every
    point; one-sided: at the optimum) and at least the best point of a 5^4 input grid."""
    dyn = DoubleIntegrator(1, dt=1.0)
    n = 4
    known = {"red": RED} if "red" in spec else None
    prob = MILPProblem(dyn, spec, [0, 0], n, u_bounds=([-1], [1]), signals=known, encoding=encoding)
    sol = prob.solve()
    assert sol.success
    assert sol.robustness == pytest.approx(sol.encoded_robustness, abs=TOL)
    levels = np.linspace(-1, 1, 5)
    best = -np.inf
    for inputs in itertools.product(levels, repeat=n):
        u = np.asarray(inputs)[:, None]
        x = dyn.simulate([0, 0], u)
        sig = {"x": x[:, 0], "vx": x[:, 1], "ax": np.append(u[:, 0], u[-1, 0]), "red": RED}
        best = max(best, robustness(spec, sig, dt=1.0))
    assert sol.robustness >= best - TOL


def test_known_signals_bound_the_trajectory():
    n = 20
    wall = np.linspace(1.0, -0.5, n + 1)
    prob = MILPProblem(
        DoubleIntegrator(2, dt=0.1),
        "always[0,2](y < wall) and eventually[1.5,2](x > 1)",
        np.zeros(4),
        n,
        u_bounds=U_BOUNDS,
        signals={"wall": wall},
    )
    sol = prob.solve()
    assert sol.success and sol.robustness > 0
    assert sol.robustness == pytest.approx(sol.encoded_robustness, abs=TOL)
    assert np.all(sol.x[:, 1] < wall)


def test_time_limit_is_reported():
    prob = MILPProblem(
        DoubleIntegrator(2, dt=0.2),
        EITHER_OR,
        np.zeros(4),
        30,
        u_bounds=U_BOUNDS,
        x_bounds=X_BOUNDS,
        encoding="two-sided",
        time_limit=0.05,
    )
    sol = prob.solve()
    assert not sol.success
    assert sol.status.startswith("time limit reached")
    if np.isnan(sol.robustness):
        assert "no feasible point" in sol.status and np.isnan(sol.x).all()
    else:  # an incumbent: still sound
        assert sol.encoded_robustness <= sol.robustness + TOL


def test_infeasible_bounds():
    # x must stay in [-5, 0.1] but the spec is unconstrained: only the bounds make it infeasible
    prob = MILPProblem(
        DoubleIntegrator(1, dt=1.0),
        "eventually[0,2](x > 1)",
        [0, 0.5],
        2,
        u_bounds=([-0.1], [0.1]),
        x_bounds=([-5, -5], [0.1, 5]),
    )
    sol = prob.solve()
    assert not sol.success and sol.status == "infeasible" and np.isnan(sol.robustness)


def test_user_big_m_same_optimum_and_too_small_rejected():
    ref = _reach_avoid(REACH_AVOID).solve()
    big = _reach_avoid(REACH_AVOID, big_m=1e3).solve()
    assert big.robustness == pytest.approx(ref.robustness, abs=1e-4)
    with pytest.raises(ProblemError) as info:
        _reach_avoid(REACH_AVOID, big_m=0.5).solve()
    assert str(info.value) == (
        "big_m = 0.5 is below the M = 5 that the bounds require for "
        "'(x <= 2.0) or (x >= 3.0) or (y <= 1.5) or (y >= 3.5)'; it would cut off feasible "
        "trajectories (use big_m=None)"
    )


def test_input_cost_breaks_ties_towards_small_inputs():
    free = _reach_avoid(REACH_AVOID).solve()
    cheap = _reach_avoid(REACH_AVOID, input_cost=1e-4).solve()
    assert np.abs(cheap.u).sum() <= np.abs(free.u).sum() + TOL
    assert cheap.robustness >= free.robustness - 1e-4 * np.abs(free.u).sum() - TOL
    assert cheap.robustness == pytest.approx(cheap.encoded_robustness, abs=TOL)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"dynamics": Unicycle(0.4), "x0": np.zeros(3)}, "linear dynamics"),
        ({"spec": "always[0,2](x * y > 1)"}, "not affine"),
        ({"spec": "always[0,2](abs(x) + y < 1)"}, "not affine"),
        ({"spec": "eventually[0,2](1 / x > 2)"}, "not affine"),
        ({"u_bounds": ([-2, -np.inf], [2, 2])}, "u_bounds must be finite"),
        ({"x_bounds": ([1, 1, -1, -1], [2, 2, 1, 1])}, "outside x_bounds"),
        ({"horizon": 10}, "spec needs 6 s"),
        (
            {"horizon": 14},  # one step short
            r"^the spec needs 6 s of trajectory but the horizon covers only 14 steps x 0.4 s = "
            r"5.6 s$",
        ),
        (
            {"u_bounds": ([-2], [2])},
            r"^u_bounds must be two arrays of 2 entries, got \(1,\), \(1,\)$",
        ),
        ({"horizon": 0}, r"^horizon \(steps\) must be >= 1, got 0$"),
        ({"x0": np.zeros(3)}, r"^x0 must have 4 entries, got shape \(3,\)$"),
        ({"spec": "always[0,1](x > wall)"}, "unknown signal"),
        ({"encoding": "indicator"}, "unknown MILP encoding"),
        ({"time_limit": -1.0}, "time_limit"),
        ({"big_m": float("nan")}, "big_m"),
        ({"input_cost": -1.0}, "input_cost"),
    ],
)
def test_bad_problems_raise_clear_errors(kwargs, message):
    args = {"dynamics": DoubleIntegrator(2, dt=0.4), "spec": REACH_AVOID, "x0": np.zeros(4)}
    args |= {"horizon": 15, "u_bounds": U_BOUNDS}
    args |= kwargs
    with pytest.raises(ProblemError, match=message):
        MILPProblem(**args).solve()


def test_interval_not_a_multiple_of_dt():
    with pytest.raises(SignalError, match="not a multiple of dt"):
        _reach_avoid("eventually[0,0.3](x > 1)").solve()
