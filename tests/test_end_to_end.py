"""End to end: the built-in scenarios with default settings reach the goal without collision and
satisfy the spec; the paper baseline runs in the loop; fatrop and sqpmethod solve.

Runs are untimed (``RunSettings(timed=False)``): with a wall-clock budget the planner's search
depends on the machine's load, and a test's verdict must not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import scenarios
from mpc_stl import DoubleIntegrator, Problem
from mpc_stl.planners import NLPPlanner
from mpc_stl.planners.paper import PaperPlanner, PaperSettings
from mpc_stl.receding import RunResult, RunSettings, run
from mpc_stl.references import fit_demonstrations
from tests.test_monitor import LaggingWorld

_MODELS: dict[str, tuple] = {}


def _scenario(name: str) -> tuple:
    """The scenario and its HSMM (fitted once per test session)."""
    if name not in _MODELS:
        scenario = scenarios.load(name)
        _MODELS[name] = scenario, fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
    return _MODELS[name]


def _nlp_run(name: str, **settings) -> RunResult:
    scenario, model = _scenario(name)
    return run(scenario, NLPPlanner(scenario, model), RunSettings(timed=False, **settings))


def _assert_clean(result: RunResult) -> None:
    geometry = result.geometry
    assert geometry.reached_goal, "goal not reached"
    assert not geometry.collision, f"collision with {geometry.collision_obstacle}"
    assert not any(geometry.forbidden_entries.values()) and not any(geometry.red_entries.values())
    assert result.spec_robustness > 0


def _assert_rows_honest(result: RunResult) -> None:
    """Executed rows are verified; rejected plans say why."""
    for cycle in result.cycles:
        if cycle.fallback is None:
            assert cycle.rejected is None and cycle.optimized_robustness > 0
        else:
            assert cycle.rejected is not None and not cycle.rejected.verification.verified


@pytest.fixture(scope="module", params=["valet-a", "valet-b"])
def default_run(request) -> RunResult:
    return _nlp_run(request.param)


def test_valet_scenarios_with_defaults_are_clean(default_run):
    _assert_clean(default_run)
    _assert_rows_honest(default_run)
    scheduled = [c for c in default_run.cycles if c.trigger is None]
    assert len(scheduled) == default_run.scenario.cycles


@pytest.fixture(scope="module")
def crosswalk_periodic() -> RunResult:
    return _nlp_run("crosswalk", mode="periodic", period=1.0)


def test_crosswalk_replanned_every_second_is_clean(crosswalk_periodic):
    """crosswalk's pedestrians stop and go, so every constant-velocity prediction is wrong at
    some point; replanning every second copes."""
    assert sum(c.trigger is None for c in crosswalk_periodic.cycles) == 20
    _assert_clean(crosswalk_periodic)
    _assert_rows_honest(crosswalk_periodic)


def test_a_single_plan_made_at_the_start_collides_on_the_crosswalk():
    """The contrast for the test above: the same planner, open loop (no monitor either)."""
    result = _nlp_run("crosswalk", cycles=1, monitor=False)
    assert result.geometry.collision


def test_crosswalk_with_defaults_is_clean():
    """Default cycles mode: cycle 2's plan drives into ped2 when it walks on at 6 s; the
    runtime monitor sees it in that step, brakes (a verified stop) and replans."""
    result = _nlp_run("crosswalk")
    _assert_clean(result)
    _assert_rows_honest(result)
    assert result.events and result.events[0].trigger.startswith("clearance")


@pytest.mark.slow  # an untimed nlp run of crosswalk: 45 s of CPU here
def test_crosswalk_replanned_every_second_with_a_sensor_one_sample_late_is_clean():
    """IR-SIM's sensor (the velocity of the step just executed) sees the pedestrians' restart
    at 6 s one sample late, so the 6.0 s plan predicts them standing; the monitor's event at
    6.1 s stops the car (verified) and a later plan verifies (docs/safety.md)."""
    scenario, model = _scenario("crosswalk")
    settings = RunSettings(timed=False, mode="periodic", period=1.0)
    result = run(scenario, NLPPlanner(scenario, model), settings, world_factory=LaggingWorld)
    _assert_clean(result)
    _assert_rows_honest(result)
    first = result.events[0]
    assert first.t_start == pytest.approx(6.1) and first.trigger.startswith("clearance")
    assert first.action == "emergency stop" and first.stop_verified


@pytest.mark.slow  # an untimed nlp run of crosswalk: 95 s here
def test_crosswalk_with_the_monitor_off_collides():
    """The contrast for the test above: the same variant, the monitor off (the paper's fixed
    cycles): cycle 2's stale plan drives into ped2."""
    result = _nlp_run("crosswalk", monitor=False)
    assert result.geometry.collision and result.geometry.collision_obstacle == "ped2"
    assert result.events == []


@pytest.mark.slow  # untimed nlp runs, 10 - 35 s each here
@pytest.mark.parametrize("mode", ["cycles", "periodic"])
@pytest.mark.parametrize("name", ["occluded", "pullout"])
def test_the_harder_builtins_with_defaults_are_clean(name, mode):
    """A pedestrian hidden behind a van, a car pulling out ahead: each is a surprise for the
    plan being executed, which the monitor answers."""
    result = _nlp_run(name, mode=mode)
    _assert_clean(result)
    _assert_rows_honest(result)
    if mode == "cycles":  # replanning every 0.5 s may see the surprise at a scheduled step
        assert result.events


def test_paper_planner_in_the_receding_loop():
    """The baseline's plans are rollouts of its inputs, so the loop's verification agrees with
    the planner's own robustness; each row's decision follows from that number."""
    scenario, model = _scenario("valet-a")
    settings = PaperSettings(budget=6, initial_points=2)
    planner = PaperPlanner(scenario, model, settings)
    # the two scheduled plans only: with the monitor a rejected plan's brake is retried
    # every 0.5 s (tests/test_monitor.py)
    result = run(scenario, planner, RunSettings(cycles=2, timed=False, monitor=False))
    assert len(result.cycles) == 2 and result.trajectory.shape == (scenario.n_samples, 5)
    _assert_rows_honest(result)
    for cycle in result.cycles:
        assert cycle.solver_success
        if cycle.rejected is not None:
            assert cycle.rejected.verification.deviation_m < 1e-9
            assert cycle.rejected.reason.startswith("robustness")
    assert np.isfinite(result.spec_robustness)


EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"


@pytest.mark.parametrize(
    ("example", "clean"),
    [("valet-a-late-crossing.toml", False), ("valet-a-late-crossing-early-park.toml", True)],
)
def test_paper_single_cycle_on_the_changed_scenarios_of_docs_paper(example, clean):
    """docs/paper.md: with the crossing car later, the paper's unmodified reproduction (single
    cycle, open loop) misses the slot; with demonstrations that park 1 s earlier it is clean."""
    scenario, model = _scenario(str(EXAMPLES / example))
    planner = PaperPlanner(scenario, model, PaperSettings(budget=1, initial_points=1))
    result = run(scenario, planner, RunSettings(mode="single"))
    assert not result.geometry.collision
    if clean:
        _assert_clean(result)
    else:
        assert result.spec_robustness < 0 and not result.geometry.reached_goal


AVOID = "not (x > 2 and x < 3 and y > 1.5 and y < 3.5)"
REACH = "x > 4 and x < 5 and y > 4 and y < 5"


@pytest.mark.parametrize("solver", ["fatrop", "sqpmethod"])
def test_other_solvers_solve_a_small_reach_avoid_problem(solver):
    problem = Problem(
        DoubleIntegrator(2, dt=0.4),
        f"always[0,6]({AVOID}) and eventually[4,6]({REACH})",
        np.zeros(4),
        15,
        u_bounds=([-2, -2], [2, 2]),
    )
    solution = problem.solve(solver=solver, strategy="local")
    assert solution.success and solution.solver == solver
    assert solution.robustness > 0
    assert solution.encoded_robustness <= solution.robustness + 1e-6
    np.testing.assert_allclose(
        problem.dynamics.simulate(solution.x[0], solution.u), solution.x, atol=1e-6
    )
    # the default global solve with this solver: satisfied and verified, converged or not
    best = problem.solve(solver=solver)
    assert best.robustness > 0 and best.solver == solver
    np.testing.assert_allclose(problem.dynamics.simulate(best.x[0], best.u), best.x, atol=1e-6)
