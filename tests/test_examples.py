"""mpc_stl.examples: stlpy's benchmarks agree with stlpy's own formulas; random problems are
deterministic; the MILP certificate is a true optimum."""

import dataclasses

import numpy as np
import pytest

from mpc_stl import ProblemError
from mpc_stl.examples import (
    KINDS,
    certified_problems,
    certify,
    door_puzzle,
    either_or,
    multitarget_geometry,
    random_multitarget,
    random_problem,
    reach_avoid,
    stlpy_benchmarks,
)
from mpc_stl.stl.semantics import robustness

stlpy_benchmarks_module = pytest.importorskip("stlpy.benchmarks")


def stlpy_formula(example):
    name, args = example.stlpy
    return getattr(stlpy_benchmarks_module, name)(*args).GetSpecification()


def stlpy_robustness(formula, x: np.ndarray, u: np.ndarray) -> float:
    """stlpy's judge: its signal is y = (states, inputs), shape (6, T + 1)."""
    y = np.vstack([x.T, np.vstack([u, u[-1:]]).T])
    return float(formula.robustness(y, 0)[0])


def random_rollouts(example, count: int, seed: int):
    """Seeded input sequences at several scales (near the start, across the map, wild)."""
    rng = np.random.default_rng(seed)
    dyn = example.dynamics
    for i in range(count):
        scale = (0.1, 0.4, 2.0)[i % 3]
        u = rng.uniform(-scale, scale, size=(example.horizon, 2))
        yield dyn.simulate(example.x0, u), u


CASES = [*stlpy_benchmarks(), door_puzzle(N=2), door_puzzle(T=15, N=3), either_or(T=12, dwell=3)]


@pytest.mark.parametrize("example", CASES, ids=lambda e: f"{e.name}-{e.stlpy[1]}"[:40])
def test_spec_equals_stlpy_formula(example):
    formula = stlpy_formula(example)
    problem = example.problem()
    values = []
    for x, u in random_rollouts(example, 30, seed=7):
        ours = robustness(problem.formula, problem.trajectory_signals(x, u), dt=1.0)
        theirs = stlpy_robustness(formula, x, u)
        assert ours == pytest.approx(theirs, abs=1e-9)
        values.append(ours)
    assert max(values) - min(values) > 0.1  # the rollouts do exercise the spec


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_multitarget_geometry_is_stlpys(seed):
    ours = multitarget_geometry(3, 4, 2, seed)
    theirs = stlpy_benchmarks_module.RandomMultitarget(3, 4, 2, 10, seed=seed)
    assert ours == (theirs.obstacles, theirs.targets)


def test_benchmark_parameters():
    ex = random_multitarget()
    assert ex.horizon == 25 and ex.stlpy == ("RandomMultitarget", (1, 5, 2, 25, 0))
    problem = ex.problem()
    assert problem.dt == 1.0 and problem.N == 25
    np.testing.assert_array_equal(problem.u_bounds[1], [2, 2])
    np.testing.assert_array_equal(problem.Q, 0.1 * np.diag([0, 0, 1, 1]))
    np.testing.assert_array_equal(problem.R, 0.1 * np.eye(2))
    np.testing.assert_array_equal(problem.S, np.zeros((2, 2)))
    assert ex.problem(margin=np.inf).margin == np.inf


@pytest.mark.parametrize(
    ("factory", "kwargs"),
    [
        (reach_avoid, {"T": 0}),
        (reach_avoid, {"T": 2.5}),
        (reach_avoid, {"x0": (1, 2)}),
        (either_or, {"T": 5, "dwell": 6}),
        (either_or, {"dwell": -1}),
        (door_puzzle, {"N": 5}),
        (random_multitarget, {"num_groups": 0}),
        (random_multitarget, {"seed": -1}),
        (random_problem, {"seed": 0, "kind": "spiral", "horizon": 10}),
        (random_problem, {"seed": 0, "kind": "reach-avoid", "horizon": 9}),
        (random_problem, {"seed": 0, "kind": "reach-avoid", "horizon": 41}),
        (random_problem, {"seed": True, "kind": "reach-avoid", "horizon": 20}),
    ],
)
def test_factories_reject_bad_arguments(factory, kwargs):
    with pytest.raises(ProblemError):
        factory(**kwargs)


@pytest.mark.parametrize("kind", KINDS)
def test_random_problems_are_deterministic(kind):
    a, b = random_problem(3, kind, 20), random_problem(3, kind, 20)
    assert a.spec == b.spec and a.name == b.name
    np.testing.assert_array_equal(a.x0, b.x0)
    np.testing.assert_array_equal(a.u_bounds, b.u_bounds)
    np.testing.assert_array_equal(a.x_bounds, b.x_bounds)
    assert random_problem(4, kind, 20).spec != a.spec
    # the geometry (the region definitions) depends on seed and kind, not on the horizon
    longer = random_problem(3, kind, 35)
    assert longer.spec.split("\n")[:-1] == a.spec.split("\n")[:-1]
    np.testing.assert_array_equal(longer.x0, a.x0)
    assert longer.u_bounds[1][0] < a.u_bounds[1][0]


def test_certificate_of_reach_avoid_is_half_the_goal():
    cert = certify(reach_avoid())
    assert cert.proven and cert.positive
    # the goal box is 1 m wide: no trajectory is more robust than 0.5
    assert cert.optimum == pytest.approx(0.5, abs=1e-6)
    assert cert.solution.robustness == cert.optimum


@pytest.mark.parametrize("kind", KINDS)
def test_certificate_is_an_upper_bound_of_random_plans(kind):
    example = random_problem(1, kind, 10)
    cert = certify(example)
    assert cert.proven
    problem = example.problem()
    lo, hi = example.u_bounds
    rng = np.random.default_rng(0)
    for _ in range(200):
        u = rng.uniform(lo, hi, size=(example.horizon, 2))
        x = example.dynamics.simulate(example.x0, u)
        if np.all(x >= example.x_bounds[0]) and np.all(x <= example.x_bounds[1]):
            rho = robustness(problem.formula, problem.trajectory_signals(x, u), dt=1.0)
            assert rho <= cert.optimum + 1e-6
    # the optimal plan is feasible and its exact robustness is the optimum
    sol = cert.solution
    np.testing.assert_allclose(example.dynamics.simulate(example.x0, sol.u), sol.x, atol=1e-6)
    assert np.all(np.abs(sol.u) <= hi + 1e-6)


def test_impossible_task_is_not_certified():
    stuck = dataclasses.replace(
        random_problem(0, "reach-avoid", 10), u_bounds=(np.full(2, -1e-3), np.full(2, 1e-3))
    )
    cert = certify(stuck)
    assert cert.proven and cert.optimum < 0 and not cert.positive


def test_certified_problems_are_deterministic_and_positive():
    first = certified_problems(3, horizons=[10], time_limit=30)
    again = certified_problems(3, horizons=[10], time_limit=30)
    assert [e.spec for e, _ in first] == [e.spec for e, _ in again]
    assert all(c.positive and c.optimum > 0 for _, c in first)
    assert {e.name.split(" seed")[0] for e, _ in first} == set(KINDS)


def test_certified_problems_give_up_with_a_clear_error():
    with pytest.raises(ProblemError, match="MILP-certified"):
        certified_problems(5, horizons=[10], max_tries=2)
