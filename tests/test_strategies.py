"""Global strategies of Problem.solve(): batched exact scoring, the strategies themselves, the
whole-solve time limit, and their bad-input errors."""

from __future__ import annotations

import random

import numpy as np
import pytest
from test_stl_rtamt import random_formula

from mpc_stl import DoubleIntegrator, Problem, ProblemError
from mpc_stl.problem.strategies import STRATEGIES, SearchSettings, knot_inputs, rate_limit
from mpc_stl.stl.semantics import batch_robustness, robustness


def _box(x0: float, x1: float, y0: float, y1: float) -> str:
    return f"(x > {x0} and x < {x1} and y > {y0} and y < {y1})"


def either_or(margin: float = 0.2, **options) -> Problem:
    """stlpy's EitherOr geometry (dt = 1, 20 steps, dwell 5): the local solve misses it."""
    dwell = "always[0,5]"
    spec = (
        f"(eventually[0,15]({dwell}{_box(1, 2, 6, 7)}) or "
        f"eventually[0,15]({dwell}{_box(7, 8, 4.5, 5.5)})) and eventually[0,20]{_box(7, 8, 8, 9)}"
        f" and always[0,20](not {_box(3, 5, 4, 6)})"
    )
    return Problem(
        DoubleIntegrator(2, dt=1.0),
        spec,
        np.array([2.0, 2.0, 0.0, 0.0]),
        20,
        u_bounds=([-2, -2], [2, 2]),
        Q=0.1 * np.diag([0, 0, 1, 1]),
        R=0.1 * np.eye(2),
        S=np.zeros(2),
        margin=margin,
        **options,
    )


def _exact(problem: Problem, sol) -> float:
    values = dict(problem.signals) | problem.trajectory_signals(sol.x, sol.u)
    return robustness(problem.formula, values, dt=problem.dt)


@pytest.mark.parametrize("seed", range(40))
def test_batch_robustness_equals_robustness_row_by_row(seed: int) -> None:
    rng = random.Random(seed)
    formula = random_formula(rng, rng.randint(1, 4), 1.0)
    while not formula.signals:  # a batch needs at least one (B, n) signal
        formula = random_formula(rng, rng.randint(1, 4), 1.0)
    n = int(formula.horizon) + 3
    gen = np.random.default_rng(seed)
    batch = {name: gen.normal(size=(7, n)) for name in sorted(formula.signals)}
    if len(batch) > 1:  # one signal shared by all rows, as known signals are
        name = sorted(batch)[0]
        batch[name] = batch[name][0]
    got = batch_robustness(formula, batch, dt=1.0)
    for b in range(7):
        row = {k: (v if v.ndim == 1 else v[b]) for k, v in batch.items()}
        assert got[b] == pytest.approx(robustness(formula, row, dt=1.0), abs=1e-12)


def test_batch_robustness_bad_shapes() -> None:
    with pytest.raises(ValueError, match=r"\(B, n\)"):
        batch_robustness("x > 0 and y > 0", {"x": np.zeros((3, 4)), "y": np.zeros((2, 4))}, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        batch_robustness("x > 0", {"x": np.full((3, 4), np.nan)}, 1.0)
    with pytest.raises(ValueError, match="unknown signal"):
        batch_robustness("x > 0", {"y": np.zeros((3, 4))}, 1.0)


def test_knots_and_rate_limit() -> None:
    knots = np.array([[[0.0], [1.0], [0.0]]])
    u = knot_inputs(knots, 5)
    np.testing.assert_allclose(u[0, :, 0], [0, 0.5, 1, 0.5, 0])
    limited = rate_limit(u, np.array([0.0]), np.array([-0.3]), np.array([0.3]))
    assert np.all(np.abs(np.diff(np.r_[0.0, limited[0, :, 0]])) <= 0.3 + 1e-12)
    np.testing.assert_allclose(limited[0, :, 0], [0, 0.3, 0.6, 0.5, 0.2])


def test_local_solve_misses_either_or_but_every_global_strategy_satisfies_it() -> None:
    # at k = 20 (at k = 5 and 10 the merged epigraph encoding's local solve from rest finds it)
    prob = either_or(k=20.0)
    local = prob.solve(strategy="local")
    assert local.robustness < 0  # the reason this issue exists: a local optimum
    for strategy in ("auto", "sampling", "continuation"):
        sol = prob.solve(strategy=strategy)
        assert sol.robustness > 0, strategy
        assert sol.robustness == pytest.approx(_exact(prob, sol), abs=1e-12)
        np.testing.assert_allclose(prob.dynamics.simulate(sol.x[0], sol.u), sol.x, atol=1e-6)


def test_uncapped_sampling_reaches_the_either_or_optimum() -> None:
    # the goal box is 1 wide, so no trajectory is more robust than 0.5 (stlpy's MICP: 0.5)
    sol = either_or(margin=np.inf).solve()
    assert sol.robustness == pytest.approx(0.5, abs=1e-3)


def test_sampling_respects_a_pinned_history_and_rate_bounds() -> None:
    prob = either_or(du_bounds=([-1, -1], [1, 1]))
    first = prob.solve()
    assert first.robustness > 0
    hist_x, hist_u = first.x[:4], first.u[:3]
    sol = prob.solve(
        strategy="sampling", fixed_steps=3, fixed_x=hist_x, fixed_u=hist_u, u_prev=np.zeros(2)
    )
    np.testing.assert_allclose(sol.x[:4], hist_x)
    np.testing.assert_allclose(sol.u[:3], hist_u)
    du = np.diff(np.vstack([np.zeros(2), sol.u]), axis=0)
    assert np.all(np.abs(du) <= 1 + 1e-6)
    assert sol.robustness > 0


def test_time_limit_stops_the_solve_with_a_verified_trajectory() -> None:
    prob = either_or(margin=np.inf)
    full = prob.solve()
    short = prob.solve(time_limit=1e-3)
    assert short.iterations < full.iterations
    np.testing.assert_allclose(prob.dynamics.simulate(short.x[0], short.u), short.x, atol=1e-6)
    assert short.robustness == pytest.approx(_exact(prob, short), abs=1e-12)


def reach_avoid() -> Problem:
    """The quickstart's problem (30 steps): IPOPT and sqpmethod solve it in 15 - 20 iterations,
    so a cut after the first iteration is seen (EitherOr takes sqpmethod about a minute)."""
    spec = f"always[0,6](not {_box(2, 3, 1.5, 3.5)}) and eventually[4,6]{_box(4, 5, 4, 5)}"
    return Problem(DoubleIntegrator(2, dt=0.2), spec, np.zeros(4), 30, u_bounds=([-2, -2], [2, 2]))


@pytest.mark.parametrize("solver", ["ipopt", "sqpmethod"])
def test_time_limit_interrupts_the_nlp_solver(solver: str) -> None:
    prob = reach_avoid()
    prob.prepare(solver)
    full = prob.solve(solver=solver, strategy="local")
    cut = prob.solve(solver=solver, strategy="local", time_limit=1e-4)
    assert cut.status.startswith("time limit reached")
    assert cut.iterations < full.iterations
    np.testing.assert_allclose(prob.dynamics.simulate(cut.x[0], cut.u), cut.x, atol=1e-6)


def test_continuation_counts_the_iterations_of_every_stage() -> None:
    """Its two stages, solved one by one (k = 1 from rest, then k = 10 from that solution),
    add up to the continuation's count (each stage may take two IPOPT runs: a cold start that
    misses the margin is solved again on the second start)."""
    prob = either_or()
    sol = prob.solve(strategy="continuation", search=SearchSettings(continuation=(1.0,)))
    first = either_or(k=1.0).solve(strategy="local")
    second = prob.solve(strategy="local", initial_guess=(first.x, first.u))
    assert first.iterations > 0 and second.iterations > 0
    assert sol.iterations == first.iterations + second.iterations


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"strategy": "nope"}, "unknown strategy"),
        ({"time_limit": 0}, "time_limit must be positive"),
        ({"time_limit": -1.0}, "time_limit must be positive"),
        ({"time_limit": float("nan")}, "time_limit must be a finite number"),
        ({"time_limit": "1"}, "time_limit must be a number"),
        ({"time_limit": True}, "time_limit must be a number"),
        ({"search": {"samples": 3}}, "search must be a SearchSettings"),
        ({"restarts": -1}, "restarts must be >= 0"),
        ({"seed": 1.5}, "seed must be an integer"),
        ({"solver": "fatrop", "time_limit": 1.0}, "cannot be stopped at a time limit"),
    ],
)
def test_bad_solve_options(kwargs: dict, match: str) -> None:
    with pytest.raises(ProblemError, match=match):
        either_or().solve(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"samples": 0}, "samples must be >= 2"),
        ({"iterations": 2.5}, "iterations must be an integer"),
        ({"knots": 1}, "knots must be >= 2"),
        ({"elite": 1.5}, "elite must be at most 0.5"),
        ({"elite": 0.01, "samples": 50}, "fewer than 2 elites"),
        ({"smoothing": 0.0}, "smoothing must be positive"),
        ({"continuation": (0.0,)}, "continuation temperature must be positive"),
        ({"continuation": 3.0}, "continuation must be a tuple"),
        ({"rounds": True}, "rounds must be an integer"),
        ({"patience": 0}, "patience must be >= 1"),
    ],
)
def test_bad_search_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ProblemError, match=match):
        SearchSettings(**kwargs)


def test_strategy_names_are_public() -> None:
    assert set(STRATEGIES) == {"auto", "local", "sampling", "continuation"}


def test_a_cold_start_that_misses_the_margin_is_solved_again_on_the_second_start(
    monkeypatch,
) -> None:
    """IPOPT's cold and warm instances end in different local optima: a cold local solve that
    misses the margin runs once more from the same point on the warm-start instance, and the
    better result is kept; one that reaches it, and a warm start, run once."""
    from mpc_stl.problem import backends

    calls = []
    original = backends.Backend.solve

    def recording(self, args, deadline=np.inf, second_start=False, polish=False):
        raw = original(self, args, deadline, second_start, polish)
        calls.append((backends.starts_warm(args), second_start, args["x0"].copy(), raw))
        return raw

    monkeypatch.setattr(backends.Backend, "solve", recording)
    prob = either_or(k=20.0)
    missed = prob.solve(strategy="local")
    assert [(warm, second) for warm, second, _, _ in calls] == [(False, False), (False, True)]
    np.testing.assert_array_equal(calls[0][2], calls[1][2])  # from the same point
    assert missed.iterations == sum(raw.iterations for *_, raw in calls)
    assert missed.robustness < prob.margin
    calls.clear()
    easy = Problem(
        DoubleIntegrator(2, dt=1.0),
        f"eventually[4,6]{_box(1, 9, 1, 9)}",
        np.zeros(4),
        20,
        u_bounds=([-2, -2], [2, 2]),
    )
    reached = easy.solve(strategy="local")
    assert [(warm, second) for warm, second, _, _ in calls] == [(False, False)]
    assert reached.robustness >= easy.margin
    calls.clear()
    prob.solve(strategy="local", warm_start=missed)
    assert [(warm, second) for warm, second, _, _ in calls] == [(True, False)]
