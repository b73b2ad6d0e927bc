"""A timed NLP solve returns by its deadline: the solver is stopped before an iteration that
would end past it, and the time to judge a stopped solve is kept in reserve (fake clocks)."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest

from mpc_stl.problem import backends
from mpc_stl.problem.backends import _Deadline
from mpc_stl.problem.solve import JudgingTime, SolveLoop
from tests.test_problem import reach_avoid as reach_avoid_with
from tests.test_strategies import reach_avoid


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _iterations_until_stop(callback: _Deadline, clock: Clock, durations: list[float]) -> int:
    """Run iterations of the given durations; the number done when the callback says stop."""
    for done, seconds in enumerate(durations, start=1):
        clock.now += seconds
        if callback.stop():
            return done
    return len(durations)


def test_the_solver_is_stopped_before_an_iteration_that_would_end_late() -> None:
    clock = Clock()
    callback = _Deadline(2, 1, 0, clock=clock)
    callback.arm(35.0)
    # iterations of 10 s: after the third (t = 30) a fourth would end at 40 > 35
    assert _iterations_until_stop(callback, clock, [10.0] * 10) == 3
    assert callback.fired and clock.now <= 35.0
    # the longest of the last three predicts: a slow iteration (12 s) keeps it cautious
    clock.now = 0.0
    callback.arm(30.0)
    assert _iterations_until_stop(callback, clock, [5.0, 12.0, 5.0, 5.0, 5.0, 5.0]) == 3
    assert clock.now == 22.0  # 22 + 12 > 30 (the last one alone would allow 22 + 5)
    # arming again resets the stop and the measured iterations; no deadline never stops
    clock.now = 0.0
    callback.arm(np.inf)
    assert not callback.fired
    assert _iterations_until_stop(callback, clock, [1e6] * 5) == 5 and not callback.fired


def test_the_judging_reserve_follows_the_measurements() -> None:
    judging = JudgingTime()
    assert not judging.measured and judging.seconds == 0.0
    judging.record(0.05)
    assert judging.measured and judging.seconds == pytest.approx(0.05)
    judging.record(0.01)  # a shorter one halves it
    assert judging.seconds == pytest.approx(0.025)
    judging.record(0.04)  # a longer one is kept
    assert judging.seconds == pytest.approx(0.04)


def test_a_timed_solve_stops_its_solver_the_judging_reserve_before_the_deadline(
    monkeypatch,
) -> None:
    prob = reach_avoid()
    runs, stops = [], []
    attempt, solve = SolveLoop.attempt, backends.Backend.solve

    def spy_attempt(self, run, *args):
        runs.append(run.deadline)
        return attempt(self, run, *args)

    def spy_solve(self, args, deadline=np.inf, second_start=False, polish=False):
        stops.append(deadline)
        return solve(self, args, deadline, second_start, polish)

    monkeypatch.setattr(SolveLoop, "attempt", spy_attempt)
    monkeypatch.setattr(backends.Backend, "solve", spy_solve)
    # without prepare, the first timed solve measures the judging before its solver starts
    assert not prob._judging.measured
    cut = prob.solve(strategy="local", time_limit=1e-4)
    assert cut.timed_out and prob._judging.measured
    assert stops[0] < runs[0] < np.inf
    runs.clear(), stops.clear()
    prob.solve(strategy="local")
    # untimed: no deadline, nothing kept (a cold solve that misses the margin runs twice)
    assert runs == [np.inf] and stops and set(stops) == {np.inf}
    # prepare measures the judging and the first iteration: the solver gets the deadline
    # minus the judging reserve, and a candidate solve needs both
    prob.prepare()
    reserve = prob._judging.seconds
    assert prob.shortest_solve_s() > reserve > 0
    runs.clear(), stops.clear()
    prob.solve(strategy="local", time_limit=30.0)
    assert stops[0] == pytest.approx(runs[0] - reserve, abs=1e-12)


def test_the_first_iteration_is_measured_and_a_solve_it_does_not_fit_is_not_started() -> None:
    clock = Clock()
    callback = _Deadline(2, 1, 0, clock=clock)
    assert not callback.too_short(0.0)  # nothing measured: every solve starts
    callback.arm(np.inf)
    _iterations_until_stop(callback, clock, [3.0, 7.0, 1.0, 1.0])  # set-up 3 s, iteration 1 7 s
    assert callback.first_s == {False: 10.0}
    assert callback.too_short(clock.now + 9.0) and not callback.too_short(clock.now + 11.0)
    assert not callback.too_short(clock.now + 9.0, warm=True)  # warm starts: not measured yet
    callback.arm(np.inf)
    _iterations_until_stop(callback, clock, [1.0, 1.0])  # a quicker one halves the estimate
    assert callback.first_s == {False: 5.0}
    callback.arm(np.inf, warm=True)
    _iterations_until_stop(callback, clock, [0.5, 1.0])  # warm starts are timed apart
    assert callback.first_s == {False: 5.0, True: 1.5}
    assert callback.too_short(clock.now + 1.0, warm=True)
    assert not callback.too_short(clock.now + 2.0, warm=True)


def _small_nlp() -> tuple[dict, dict]:
    """A two-variable NLP with a parameter, and the arguments of a cold solve of it."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] - 2 * p) ** 2, "g": x[0] ** 2 + x[1]}
    args = {"x0": [3.0, -2.0], "p": 1.0, "lbx": [-10, 0.95], "ubx": [10, 10], "ubg": 1.0}
    return nlp, args | {"lbg": -np.inf}


def test_a_backend_with_no_time_for_its_first_iteration_returns_the_start_point() -> None:
    nlp, args = _small_nlp()
    args |= {"lam_x0": [1.0, 2.0], "lam_g0": [3.0]}
    backend = backends.Backend("ipopt", nlp, {})
    full = backend.solve(args)
    assert full.success and full.iterations > 1
    skipped = backend.solve(args, deadline=time.perf_counter())
    assert skipped.interrupted and not skipped.success and skipped.iterations == 0
    assert skipped.status == "time limit reached before the first iteration"
    np.testing.assert_array_equal(skipped.z, args["x0"])
    np.testing.assert_array_equal(skipped.lam_x, args["lam_x0"])
    np.testing.assert_array_equal(skipped.lam_g, args["lam_g0"])


def test_prepare_measures_the_first_iteration_once() -> None:
    prob = reach_avoid()
    prob.prepare()
    backend = prob._transcription.backend(prob._transcription.built("smooth"), "smooth", "ipopt")
    first = backend._deadline.first_s[False]  # a cold start's
    assert first > 0 and backend.first_iteration_s == first
    prob.prepare()  # measured already: not again
    assert backend._deadline.first_s[False] == first


def test_a_solve_that_fails_before_iterating_reports_no_iterations() -> None:
    # IPOPT ends at once (it cannot reuse a structure it never saw); CasADi's iter_count then
    # keeps the previous solve's count, the iteration callback counts what was done
    nlp, args = _small_nlp()
    plain = backends.Backend("ipopt", nlp, {})
    done = plain.solve(args)
    assert done.success and done.iterations > 1
    failing = backends.Backend("ipopt", nlp, {"ipopt.warm_start_same_structure": "yes"})
    failing.solve(args)  # the first solve of the instance: its stats are now set
    failed = failing.solve(args)
    assert not failed.success and failed.iterations == 0
    assert failed.status == "Unrecoverable_Exception"


def test_no_second_start_follows_a_solve_the_deadline_stopped(monkeypatch) -> None:
    # a margin out of reach: untimed, the cold start is solved once more on the second start;
    # stopped by the deadline, it is not (the solver stopped one judging before the deadline,
    # so a second start would only be refused and judged again, past it)
    prob = reach_avoid_with(margin=50.0)
    prob.prepare()
    calls, solve = [], backends.Backend.solve

    def spy_solve(self, args, deadline=np.inf, second_start=False, polish=False):
        raw = solve(self, args, deadline, second_start, polish)
        calls.append((second_start, raw.interrupted))
        return raw

    monkeypatch.setattr(backends.Backend, "solve", spy_solve)
    prob.solve(strategy="local")
    assert [second for second, _ in calls] == [False, True]
    for _ in range(5):
        calls.clear()
        cut = prob.solve(strategy="local", time_limit=2.0 * prob.shortest_solve_s())
        assert cut.timed_out and calls == [(False, True)]
