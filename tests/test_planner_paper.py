"""The ``paper`` baseline planner: verified rollouts, never worse than the plain reproduction,
exact robustness fields, budgets, determinism, mid-task requests, bad input."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

import scenarios
from hsmm import HSMM
from mpc_stl.dynamics import Unicycle
from mpc_stl.errors import ProblemError
from mpc_stl.planners import paper
from mpc_stl.planners.base import PlanRequest
from mpc_stl.planners.paper import PaperPlanner, PaperSettings
from mpc_stl.receding import RunSettings, run
from mpc_stl.references import fit_demonstrations, reproduce
from mpc_stl.stl.semantics import robustness
from mpc_stl.tracking import DeadlinePassed
from mpc_stl.world import ego_signals, true_signals

SMALL = PaperSettings(budget=6, initial_points=2, target=None, seed=3)


@pytest.fixture(scope="module")
def setup():
    scenario = scenarios.load("valet-a")
    model = fit_demonstrations(scenario.demonstrations(seed=0), 8)
    return scenario, model, true_signals(scenario)


def start_request(scenario, signals, budget_s=None) -> PlanRequest:
    return PlanRequest(0, scenario.ego.start[None, :3], np.zeros((0, 2)), signals, budget_s)


@pytest.fixture(scope="module")
def plain(setup):
    """A plan with a budget of one reproduction: the unmodified model only."""
    scenario, model, signals = setup
    planner = PaperPlanner(scenario, model, dataclasses.replace(SMALL, budget=1))
    return planner, planner.plan(start_request(scenario, signals))


@pytest.fixture(scope="module")
def searched(setup):
    scenario, model, signals = setup
    return PaperPlanner(scenario, model, SMALL).plan(start_request(scenario, signals))


def spec_values(scenario, signals, x, u) -> dict:
    trajectory = np.hstack([x, np.vstack([u, u[-1:]])])
    return dict(signals) | ego_signals(trajectory, scenario.ego)


def assert_rollout(scenario, x, u):
    assert x.shape == (scenario.n_samples, 3) and u.shape == (scenario.n_samples - 1, 2)
    np.testing.assert_allclose(Unicycle(scenario.dt).simulate(x[0], u), x, atol=1e-9)


def assert_executable(scenario, u, u_prev):
    """The world would apply the inputs unchanged (bounds and rate limits hold)."""
    vehicle = scenario.ego.vehicle
    previous = np.vstack([u_prev, u[:-1]])
    limited = np.array([vehicle.limit(a, b) for a, b in zip(u, previous, strict=True)])
    np.testing.assert_allclose(limited, u, atol=1e-12)


def test_plain_plan_is_the_unoptimised_reproduction(setup, plain):
    scenario, _, _ = setup
    planner, plan = plain
    assert plan.evaluations == 1
    assert plan.robustness == plan.initial_robustness
    np.testing.assert_array_equal(plan.x, planner.unoptimised_trajectory())
    assert_rollout(scenario, plan.x, plan.u)
    assert_executable(scenario, plan.u, np.zeros(2))


def test_search_is_a_verified_rollout_never_worse(setup, plain, searched):
    scenario, _, _ = setup
    _, nominal = plain
    assert_rollout(scenario, searched.x, searched.u)
    assert_executable(scenario, searched.u, np.zeros(2))
    np.testing.assert_allclose(searched.x[0], scenario.ego.start[:3])
    assert searched.info["reward"] >= nominal.info["reward"]
    assert searched.info["initial_reward"] == nominal.info["reward"]
    assert 1 <= searched.evaluations <= SMALL.budget
    assert searched.status == "evaluation budget spent"


def test_robustness_fields_are_exact_space_robustness(setup, plain, searched):
    scenario, _, signals = setup
    formula = scenario.formula()
    values = spec_values(scenario, signals, searched.x, searched.u)
    assert searched.robustness == pytest.approx(robustness(formula, values, scenario.dt), abs=1e-12)
    assert searched.info["reward"] == pytest.approx(
        robustness(formula, values, scenario.dt, semantics="varnai", nu=5.0), abs=1e-12
    )
    assert searched.info["reward_semantics"] == "varnai" and searched.info["nu"] == 5.0
    _, nominal = plain
    plain_values = spec_values(scenario, signals, nominal.x, nominal.u)
    exact = robustness(formula, plain_values, scenario.dt)
    assert searched.initial_robustness == pytest.approx(exact, abs=1e-12)


def test_same_seed_same_plan(setup, searched):
    scenario, model, signals = setup
    again = PaperPlanner(scenario, model, SMALL).plan(start_request(scenario, signals))
    np.testing.assert_array_equal(again.x, searched.x)
    np.testing.assert_array_equal(again.u, searched.u)
    assert again.info["delta"] == searched.info["delta"]


def test_mid_task_keeps_the_history(setup, plain):
    scenario, model, signals = setup
    _, nominal = plain
    s = 50
    request = PlanRequest(s, nominal.x[: s + 1], nominal.u[:s], signals)
    settings = dataclasses.replace(SMALL, budget=3, initial_points=1)
    plan = PaperPlanner(scenario, model, settings).plan(request)
    np.testing.assert_array_equal(plan.x[: s + 1], nominal.x[: s + 1])
    np.testing.assert_array_equal(plan.u[:s], nominal.u[:s])
    assert_rollout(scenario, plan.x, plan.u)
    assert_executable(scenario, plan.u[s:], nominal.u[s - 1])
    assert plan.evaluations <= settings.budget
    # mid-task only the states still ahead are searched
    translated = plan.info["delta"]["translations"]
    assert not translated or min(translated) > 0


def test_skips_search_the_full_delta(setup):
    scenario, model, signals = setup
    settings = dataclasses.replace(SMALL, budget=4, initial_points=3, skips=True)
    plan = PaperPlanner(scenario, model, settings).plan(start_request(scenario, signals))
    assert_rollout(scenario, plan.x, plan.u)
    assert set(plan.info["delta"]["skipped"]) <= set(range(1, model.n_states - 1))


def test_time_budget_and_target_stop_the_search(setup):
    scenario, model, signals = setup
    planner = PaperPlanner(scenario, model, SMALL)
    timed = planner.plan(start_request(scenario, signals, budget_s=1e-6))
    assert timed.status == "time budget spent" and timed.evaluations == 1
    easy = PaperPlanner(scenario, model, dataclasses.replace(SMALL, target=-1e9))
    reached = easy.plan(start_request(scenario, signals))
    assert reached.status == "target reached" and reached.evaluations == 1


def test_a_reproduction_past_the_time_budget_is_abandoned(setup, monkeypatch):
    """Every reproduction of the search gets the plan's deadline; one that runs past it (here
    the third, made to raise as the tracker does) is dropped, and the plan is the best of those
    finished in time, marked as stopped by the budget."""
    scenario, model, signals = setup
    deadlines = []

    def late(*args, deadline, **kwargs):
        deadlines.append(deadline)
        if len(deadlines) == 3:
            raise DeadlinePassed
        return reproduce(*args, deadline=deadline, **kwargs)

    monkeypatch.setattr(paper, "reproduce", late)
    started = time.perf_counter()
    plan = PaperPlanner(scenario, model, SMALL).plan(start_request(scenario, signals, 1e6))
    assert plan.evaluations == 2 and plan.timed_out and plan.status == "time budget spent"
    assert deadlines[0] == float("inf")  # the unmodified reproduction: every plan has it
    assert all(started + 1e6 <= d <= time.perf_counter() + 1e6 for d in deadlines[1:])
    assert_rollout(scenario, plan.x, plan.u)
    assert plan.robustness == pytest.approx(
        robustness(scenario.formula(), spec_values(scenario, signals, plan.x, plan.u), scenario.dt)
    )


@pytest.mark.parametrize(
    "change",
    [
        {"budget": 0},
        {"budget": 2.5},
        {"initial_points": -1},
        {"max_translation": -0.1},
        {"max_shift": 1.5},
        {"nu": 0.0},
        {"input_weight": float("nan")},
        {"track_iterations": 0},
        {"target": float("inf")},
        {"acquisition_samples": 0},
        {"max_translation": 0.0, "max_shift": 0, "skips": False},
    ],
)
def test_bad_settings_raise_problem_error(change):
    with pytest.raises(ProblemError, match="PaperSettings"):
        PaperSettings(**change)


def test_bad_requests_and_models_raise_problem_error(setup):
    scenario, model, signals = setup
    planner = PaperPlanner(scenario, model, SMALL)
    with pytest.raises(ProblemError, match="x_history"):
        planner.plan(PlanRequest(2, np.zeros((2, 3)), np.zeros((2, 2)), signals))
    with pytest.raises(ProblemError, match="step"):
        planner.plan(PlanRequest(scenario.n_samples - 1, np.zeros((1, 3)), np.zeros((0, 2)), {}))
    xy_model = HSMM(4).fit([d[:, :2] for d in scenario.demonstrations(seed=0)])
    with pytest.raises(ProblemError, match="pose features"):
        PaperPlanner(scenario, xy_model)


def test_single_mode_drives_the_plan_as_planned(setup):
    """``--mode single``: the one plan, made on the true obstacle motion, is what the world
    executes, and the run's robustness is the plan's."""
    scenario, model, _ = setup
    planner = PaperPlanner(scenario, model, dataclasses.replace(SMALL, budget=2))
    result = run(scenario, planner, RunSettings(mode="single"))
    (row,) = result.cycles
    np.testing.assert_allclose(result.trajectory[:, :3], row.planned, atol=1e-9)
    assert row.budget_s is None and row.fallback is None
    assert row.optimized_robustness == pytest.approx(result.spec_robustness)
