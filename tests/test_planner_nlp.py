"""The nlp planner's timing search: screened candidates best first, the best one solved first."""

from __future__ import annotations

import time

import numpy as np
import pytest

import scenarios
from mpc_stl import bayesopt
from mpc_stl.planners import NLPPlanner, NLPSettings
from mpc_stl.planners.base import PlanRequest
from mpc_stl.planners.nlp import Screening
from mpc_stl.problem import Problem, Solution
from mpc_stl.references import fit_demonstrations
from mpc_stl.world import World


@pytest.fixture(scope="module")
def setting():
    scenario = scenarios.load("valet-a")
    model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
    world = World(scenario, seed=0)
    signals = world.perceive().signals(scenario.n_samples)
    request = PlanRequest(0, world.states, world.inputs, signals)
    return scenario, model, request


def test_screened_timings_are_ranked_best_first(setting):
    scenario, model, request = setting
    planner = NLPPlanner(scenario, model, NLPSettings(screen_budget=12, solve_budget=1))
    signals = planner._signals(request)
    candidates, complete = planner._screen(request, signals)
    assert complete
    scores = [score for score, *_ in candidates]
    assert len(scores) >= 10 and scores[0] > scores[-1]
    assert scores == sorted(scores, reverse=True)
    for score, _, _, (x, u) in candidates[:3]:
        assert score == pytest.approx(planner._exact(x, u, signals))
    # with one solve allowed, the plan follows the best screened timing
    plan = planner.plan(request)
    best_shifts = candidates[0][1].duration_means_ - model.duration_means_
    np.testing.assert_allclose(plan.info["duration_shifts"], best_shifts)
    assert plan.evaluations == 1 and plan.info["timing_candidates_screened"] == len(candidates)


def test_the_budget_is_a_hard_limit_and_the_loop_sees_it(setting):
    """A budget too small for any NLP solve: the planner stops at it, says so in a typed
    field, and hands back its best screened path, which the loop verifies like any plan."""
    scenario, model, request = setting
    planner = NLPPlanner(scenario, model)
    tight = PlanRequest(0, request.x_history, request.u_history, request.signals, budget_s=1e-4)
    plan = planner.plan(tight)
    assert plan.timed_out and not plan.success
    assert plan.info["nlp_solves"] <= 1 and "time limit" in plan.status
    assert plan.x.shape == (scenario.n_samples, 3) and np.all(np.isfinite(plan.u))
    # with room to work the same planner solves and is not marked
    free = planner.plan(request)
    assert not free.timed_out and free.success and free.robustness > 0


def test_screening_in_batches_before_a_deadline_scores_as_one_batch(setting):
    """Under a deadline the probes are reproduced and scored in batches of 1, 2, 4, ...; with
    time for all of them, the ranking is the one batch's without a deadline; with the deadline
    already past nothing is screened."""
    scenario, model, request = setting
    planner = NLPPlanner(scenario, model, NLPSettings(solve_budget=1))
    signals = planner._signals(request)
    whole = planner._screen(request, signals).candidates
    batched = planner._screen(request, signals, time.perf_counter() + 600.0).candidates
    assert len(batched) == len(whole) > 26
    for (a, model_a, _, (x_a, _)), (b, model_b, _, (x_b, _)) in zip(whole, batched, strict=True):
        assert a == pytest.approx(b, abs=1e-12)
        np.testing.assert_array_equal(model_a.duration_means_, model_b.duration_means_)
        np.testing.assert_array_equal(x_a, x_b)
    assert planner._screen(request, signals, time.perf_counter() - 1.0) == Screening([], False)


def test_the_warm_up_does_the_one_time_set_up_and_leaves_no_trace(setting, monkeypatch):
    """Building the planner screens the start once (so the first plan finds the BLAS thread
    pools already found); a planner built without it plans exactly the same."""
    scenario, model, request = setting
    bayesopt._threadpools.cache_clear()
    warmed = NLPPlanner(scenario, model, NLPSettings(solve_budget=1))
    assert bayesopt._threadpools.cache_info().currsize == 1
    monkeypatch.setattr(NLPPlanner, "_warm_up", lambda self, signals: None)
    cold = NLPPlanner(scenario, model, NLPSettings(solve_budget=1))
    first, second = warmed.plan(request), cold.plan(request)
    np.testing.assert_array_equal(first.x, second.x)
    np.testing.assert_array_equal(first.u, second.u)
    assert first.info == second.info


@pytest.mark.slow  # the fast version: test_the_search_again_rule_with_scripted_solves
def test_a_search_that_ended_below_the_margin_is_not_repeated(setting):
    """With a margin no plan reaches, the first plan's search ends below it; the next step keeps
    the warm plan (it satisfies the spec and keeps the robustness the search ended at) instead
    of searching again; a warm plan that lost robustness searches again."""
    scenario, model, request = setting
    planner = NLPPlanner(scenario, model, NLPSettings(margin=5.0))
    first = planner.plan(request)
    assert 0 < first.robustness < 5.0 and first.info["timing_candidates_screened"] > 0
    s = 10
    later = PlanRequest(s, first.x[: s + 1], first.u[:s], request.signals)
    warm = planner.plan(later)
    assert warm.robustness > 0
    assert warm.info["nlp_solves"] == 1 and warm.info["timing_candidates_screened"] == 0
    # a warm plan below what the last search ended at (as if it had ended at +1) searches
    planner._search_ceiling = 1.0
    again = planner.plan(later)
    assert again.info["timing_candidates_screened"] > 0


def _scripted(setting, monkeypatch, robustness: list[float]) -> tuple[NLPPlanner, list[int]]:
    """An nlp planner (margin 5, one solve per search) whose timing screen and NLP solves are
    scripted: each solve returns the next value of ``robustness``, each screen one candidate,
    and the NLP is never built. It runs the search-again rule alone, in milliseconds; returns
    the planner and the list of the steps at which it screened."""
    scenario, model, _ = setting
    monkeypatch.setattr(Problem, "prepare", lambda self, solver, encoding: None)
    planner = NLPPlanner(scenario, model, NLPSettings(margin=5.0, solve_budget=1))
    screened: list[int] = []
    values = iter(robustness)

    def screen(request, signals, deadline=np.inf):
        screened.append(request.step)
        candidate = (100.0, model, planner.nominal, planner.initial_candidate(request))
        return Screening([candidate], complete=True)

    def solve(request, signals, reference, deadline, guess=None, warm=None, strategy="local"):
        x, u = planner.initial_candidate(request)
        r, none = next(values), np.zeros(0)
        t = np.arange(len(x)) * planner.dt
        return Solution(
            x, u, t, r, r, "scripted", True, 1, 0.0, "ipopt", "-", 0, 0, none, none, none
        )

    monkeypatch.setattr(planner, "_screen", screen)
    monkeypatch.setattr(planner, "_solve", solve)
    return planner, screened


def test_the_search_again_rule_with_scripted_solves(setting, monkeypatch) -> None:
    """docs/planners.md: a search that ran to its end satisfying the spec but missing the margin
    is not repeated while the warm plan keeps that robustness within 1e-3; a search that ended
    unsatisfied is no such ceiling, so the next warm plan that misses the margin searches."""
    _, _, request = setting
    script = [0.3, 0.2995, 0.2985, -1.0, -0.5, -0.2, 0.3, 0.1]
    planner, screened = _scripted(setting, monkeypatch, script)
    x, u = planner.initial_candidate(request)
    step = PlanRequest(10, x[:11], u[:10], request.signals)
    planner.plan(request)  # searches, ends at 0.3
    planner.plan(step)  # warm 0.2995 >= 0.3 - 1e-3: kept
    assert screened == [0]
    planner.plan(step)  # warm 0.2985 < 0.3 - 1e-3: searches (its -1.0 loses to the warm plan)
    assert screened == [0, 10]
    planner.plan(step)  # warm -0.5 <= 0: searches, ends unsatisfied at -0.2
    planner.plan(step)  # warm 0.3 misses the margin, and no search ended in (0, margin): searches
    assert screened == [0, 10, 10, 10]


def test_a_search_the_budget_cut_sets_no_ceiling(setting, monkeypatch) -> None:
    """A first search with no time for an NLP solve: the next step goes on from its best
    screened timing, and that plan, missing the margin, searches (no search has ended yet)."""
    _, _, request = setting
    planner, screened = _scripted(setting, monkeypatch, [0.3, 0.1])
    tight = PlanRequest(0, request.x_history, request.u_history, request.signals, budget_s=1e-6)
    cut = planner.plan(tight)
    assert cut.timed_out and cut.info["nlp_solves"] == 0 and screened == [0]
    again = planner.plan(request)  # solves from the screened timing: 0.3, then searches
    assert again.robustness == 0.3 and again.info["nlp_solves"] == 2 and screened == [0, 0]


def test_a_search_cut_before_its_candidate_solve_sets_no_ceiling(setting, monkeypatch) -> None:
    """A budgeted step whose search screens but has no time left for a candidate solve did
    not run to its end: the warm plan it keeps (0.2) is no ceiling, so an unbudgeted step
    whose warm plan stays at 0.2 searches."""
    _, _, request = setting
    planner, screened = _scripted(setting, monkeypatch, [-1.0, 0.2, 0.2, 0.1])
    planner.plan(request)  # searches, ends unsatisfied at -1: no ceiling
    x, u = planner.initial_candidate(request)
    monkeypatch.setattr(planner.problem, "shortest_solve_s", lambda *a: 10.0)
    tight = PlanRequest(10, x[:11], u[:10], request.signals, budget_s=0.5)
    cut = planner.plan(tight)  # warm 0.2: screens, then no candidate solve fits
    assert screened == [0, 10] and cut.info["nlp_solves"] == 1
    assert planner._search_ceiling is None
    monkeypatch.setattr(planner.problem, "shortest_solve_s", lambda *a: 0.0)
    planner.plan(PlanRequest(10, x[:11], u[:10], request.signals))  # warm 0.2: searches
    assert screened == [0, 10, 10]


def test_a_search_whose_screening_the_deadline_cut_sets_no_ceiling(setting, monkeypatch):
    """The same for a screening cut short by the deadline (``Screening.complete`` False): its
    candidate's solve ending at 0.2 is no ceiling either."""
    _, _, request = setting
    planner, screened = _scripted(setting, monkeypatch, [-1.0, 0.2, 0.2, 0.2, 0.2])
    planner.plan(request)  # searches, ends unsatisfied at -1
    scripted = planner._screen
    monkeypatch.setattr(planner, "_screen", lambda *a: scripted(*a)._replace(complete=False))
    x, u = planner.initial_candidate(request)
    step = PlanRequest(10, x[:11], u[:10], request.signals)
    planner.plan(step)  # warm 0.2 searches; the cut screening's candidate also ends at 0.2
    assert planner._search_ceiling is None
    planner.plan(step)  # warm 0.2 again: no search ended at 0.2, so it searches
    assert screened == [0, 10, 10]
