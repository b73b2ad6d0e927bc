"""The receding-horizon loop: segments, budgets, the fallback policy under injected failures."""

import numpy as np
import pytest

import scenarios
from mpc_stl.errors import ProblemError
from mpc_stl.planners import NLPPlanner, NLPSettings
from mpc_stl.receding import RunSettings, _boundaries, run
from mpc_stl.references import fit_demonstrations


@pytest.fixture(scope="module")
def valet_a():
    scenario = scenarios.load("valet-a")
    model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
    return scenario, model


def test_boundaries_cover_the_task():
    assert _boundaries(200, "cycles", 4, 5) == [0, 50, 100, 150, 200]
    edges = _boundaries(200, "periodic", 4, 5)
    assert edges[0] == 0 and edges[-1] == 200 and np.all(np.diff(edges) == 5)


def test_bad_settings():
    with pytest.raises(ProblemError, match="mode"):
        RunSettings(mode="sometimes")
    with pytest.raises(ProblemError, match="cycles"):
        RunSettings(cycles=0)
    with pytest.raises(ProblemError, match="period"):
        RunSettings(period=0)


def test_failure_without_previous_plan_brakes_and_never_crashes(valet_a):
    scenario, model = valet_a
    planner = NLPPlanner(scenario, model, NLPSettings(screen_budget=1))
    result = run(scenario, planner, RunSettings(cycles=2, inject_failures=frozenset({0})))
    first = result.cycles[0]
    assert first.fallback == "brake" and first.solver_status == "injected failure"
    v = result.trajectory[: int(first.t_end / scenario.dt), 3]
    assert np.all(np.diff(v) <= 1e-12) and v[-1] == pytest.approx(0.0)
    assert not result.geometry.collision
    assert result.trajectory.shape == (scenario.n_samples, 5)


def test_failure_with_valid_previous_plan_keeps_it(valet_a):
    scenario, model = valet_a
    planner = NLPPlanner(scenario, model)
    result = run(scenario, planner, RunSettings(cycles=4, inject_failures=frozenset({2})))
    assert result.cycles[1].optimized_robustness > 0  # so the previous plan is still valid
    log = result.cycles[2]
    assert log.fallback == "kept previous plan" and log.solver_status == "injected failure"
    assert [c.fallback for c in result.cycles].count(None) == 3
    assert not result.geometry.collision and result.spec_robustness > 0
