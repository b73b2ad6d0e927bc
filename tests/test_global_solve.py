"""Problem.solve() with default settings satisfies disjunctive specs wherever a solution exists:
three stlpy benchmarks (judged by stlpy's own robustness too) and ten random problems whose
optimum the MILP proves positive. The full comparison is benchmarks/global_stl.py."""

import numpy as np
import pytest
from test_examples import stlpy_formula, stlpy_robustness

from mpc_stl import ProblemError
from mpc_stl.examples import certified_problems, door_puzzle, either_or, random_multitarget

RANDOM_COUNT = 10


def _check_satisfied(example, sol) -> None:
    assert sol.robustness > 0, f"{example.name}: exact robustness {sol.robustness:+.3f}"
    np.testing.assert_allclose(example.dynamics.simulate(example.x0, sol.u), sol.x, atol=1e-6)
    lo, hi = example.u_bounds
    assert np.all(sol.u >= lo - 1e-6) and np.all(sol.u <= hi + 1e-6)


@pytest.mark.parametrize("factory", [either_or, random_multitarget, door_puzzle])
def test_stlpy_benchmark_is_satisfied(factory):
    example = factory()
    sol = example.problem().solve()
    _check_satisfied(example, sol)
    assert stlpy_robustness(stlpy_formula(example), sol.x, sol.u) == pytest.approx(
        sol.robustness, abs=1e-9
    )


@pytest.fixture(scope="module")
def certified():
    return certified_problems(RANDOM_COUNT, horizons=range(10, 15), time_limit=30)


@pytest.mark.parametrize("index", range(RANDOM_COUNT))
def test_certified_random_problem_is_satisfied(certified, index):
    example, cert = certified[index]
    sol = example.problem().solve()
    _check_satisfied(example, sol)
    assert sol.robustness <= cert.optimum + 1e-6
    assert np.all(sol.x >= example.x_bounds[0] - 1e-6)
    assert np.all(sol.x <= example.x_bounds[1] + 1e-6)


@pytest.mark.parametrize(
    "options",
    [{"time_limit": 0}, {"time_limit": -1}, {"time_limit": float("nan")}, {"strategy": "nope"}],
    ids=["time_limit=0", "time_limit=-1", "time_limit=nan", "unknown strategy"],
)
def test_bad_solve_options_raise(options):
    problem = either_or(T=10, dwell=2).problem()
    with pytest.raises(ProblemError):
        problem.solve(**options)
