"""The NLP planner on stlpy-style problems: positive exact robustness, sound certificates."""

import casadi as ca
import numpy as np
import pytest
import shapely

from mpc_stl import DoubleIntegrator, ProblemError, Unicycle
from mpc_stl.problem import Problem


def box(name_x: str, name_y: str, xmin, xmax, ymin, ymax) -> str:
    return f"({name_x} > {xmin} and {name_x} < {xmax} and {name_y} > {ymin} and {name_y} < {ymax})"


REACH_AVOID = f"always[0,6](not {box('x', 'y', 2, 3, 1.5, 3.5)}) and eventually[4,6]({box('x', 'y', 4, 5, 4, 5)})"
EITHER_OR = (
    f"always[0,6](not {box('x', 'y', 2, 3, 1.5, 3.5)}) and eventually[4,6]({box('x', 'y', 4, 5, 4, 5)})"
    f" and (eventually[0,4]({box('x', 'y', 0, 1, 3.5, 4.5)}) or eventually[0,4]({box('x', 'y', 3.5, 4.5, 0, 1)}))"
)
U_BOUNDS = ([-2.0, -2.0], [2.0, 2.0])


def reach_avoid(**options) -> Problem:
    """The double-integrator reach-avoid problem of these tests (30 steps of 0.2 s)."""
    return Problem(DoubleIntegrator(2, dt=0.2), REACH_AVOID, np.zeros(4), 30, **options)


def _outside_obstacle_and_in_goal(x: np.ndarray) -> None:
    pts = shapely.points(x[:, :2])
    obstacle = shapely.box(2, 1.5, 3, 3.5)
    assert not shapely.within(pts, obstacle).any()
    goal = shapely.box(4, 4, 5, 5)
    assert shapely.within(pts[20:], goal).any()


@pytest.mark.parametrize("encoding", ["smooth", "bilinear"])
def test_reach_avoid_double_integrator(encoding):
    prob = reach_avoid(u_bounds=U_BOUNDS)
    single = prob.solve(encoding=encoding)
    sol = prob.solve(encoding=encoding, restarts=4)
    assert sol.robustness >= min(single.robustness, prob.margin)
    assert sol.robustness > 0
    assert sol.encoded_robustness <= sol.robustness + 1e-6  # the NLP's number is a certificate
    _outside_obstacle_and_in_goal(sol.x)
    np.testing.assert_allclose(prob.dynamics.simulate(sol.x[0], sol.u), sol.x, atol=1e-6)


def test_either_or_double_integrator():
    prob = Problem(DoubleIntegrator(2, dt=0.2), EITHER_OR, np.zeros(4), 30, u_bounds=U_BOUNDS)
    sol = prob.solve(encoding="bilinear", restarts=4)
    assert sol.robustness > 0
    _outside_obstacle_and_in_goal(sol.x)
    pts = shapely.points(sol.x[:21, :2])
    visited_a = shapely.within(pts, shapely.box(0, 3.5, 1, 4.5)).any()
    visited_b = shapely.within(pts, shapely.box(3.5, 0, 4.5, 1)).any()
    assert visited_a or visited_b


def test_warm_start_reuses_structure_and_is_faster_in_iterations():
    prob = reach_avoid(u_bounds=U_BOUNDS)
    cold = prob.solve()
    warm = prob.solve(warm_start=cold)
    assert warm.success and warm.robustness > 0
    assert warm.iterations <= cold.iterations


def test_warm_solver_options_apply_to_warm_starts_only():
    # a perturbed warm start needs IPOPT iterations; with at most one on the warm instance
    # the cold solve (which reaches the margin: no second start) is as without the option
    plain = reach_avoid()
    capped = reach_avoid(warm_solver_options={"ipopt.max_iter": 1})
    cold, capped_cold = plain.solve(strategy="local"), capped.solve(strategy="local")
    assert cold.robustness >= plain.margin - 1e-6
    assert capped_cold.iterations == cold.iterations > 1
    np.testing.assert_allclose(capped_cold.u, cold.u, atol=1e-8)
    moved = np.array([0.05, 0.0, 0.02, 0.0])
    warm = plain.solve(strategy="local", x0=moved, warm_start=cold)
    capped_warm = capped.solve(strategy="local", x0=moved, warm_start=capped_cold)
    assert warm.iterations > 1 and capped_warm.iterations == 1


def test_the_nlp_planners_warm_options_end_next_to_the_strict_optimum_in_fewer_iterations():
    # the planner's loose warm starts (tol 1e-3, steps up to 99.99 % of the way to the bounds)
    # from a solution whose start state moved: the strict solve's objective and robustness
    # to 1e-4, in fewer iterations (here 3 against 5 - 7; with tau_min = 0.5 it takes 9 - 10)
    from mpc_stl.planners.nlp import _WARM_OPTIONS

    strict, loose = reach_avoid(), reach_avoid(warm_solver_options=_WARM_OPTIONS["ipopt"])
    cold = strict.solve(strategy="local")
    for moved in ([0.05, 0.0, 0.02, 0.0], [0.2, 0.1, -0.1, 0.05]):
        a = strict.solve(strategy="local", x0=np.array(moved), warm_start=cold)
        b = loose.solve(strategy="local", x0=np.array(moved), warm_start=cold)
        assert a.success and b.success and b.iterations < a.iterations
        assert b.objective == pytest.approx(a.objective, rel=1e-4)
        assert b.robustness == pytest.approx(a.robustness, abs=1e-4)


def _recording_solves(monkeypatch, record=None) -> list:
    """``record(args, second_start, polish, raw)`` of every back-end solve from now on
    (default: ``(warm, second_start, polish)``)."""
    from mpc_stl.problem import backends

    if record is None:

        def record(args, second_start, polish, raw):
            return backends.starts_warm(args), second_start, polish

    seen = []
    solve = backends.Backend.solve

    def recording(self, args, deadline=np.inf, second_start=False, polish=False):
        raw = solve(self, args, deadline, second_start, polish)
        seen.append(record(args, second_start, polish, raw))
        return raw

    monkeypatch.setattr(backends.Backend, "solve", recording)
    return seen


def test_a_second_start_runs_without_the_warm_options(monkeypatch):
    # a margin out of reach: the cold start misses it and is solved once more the other way,
    # as many iterations with the warm options as without them
    seen = _recording_solves(
        monkeypatch, lambda args, second, polish, raw: (second, raw.iterations)
    )
    results = []
    for options in (None, {"ipopt.max_iter": 1}):
        seen.clear()
        reach_avoid(margin=50.0, warm_solver_options=options).solve(strategy="local")
        results.append(list(seen))
    assert [second for second, _ in results[0]] == [False, True]
    assert results[1] == results[0] and results[0][1][1] > 1


def test_cold_solver_options_end_cold_solves_loose_and_the_next_warm_start_polishes(
    monkeypatch,
):
    # cold starts stop at the cold options' tolerance (fewer iterations; the solution says it
    # is loose); a warm start from a loose solution polishes (its inactive multipliers
    # cleared), and the one after it is a plain warm start
    strict = reach_avoid()
    loose = reach_avoid(cold_solver_options={"ipopt.tol": 1e-2})
    cold, rough = strict.solve(strategy="local"), loose.solve(strategy="local")
    assert not cold.loose and rough.loose
    assert rough.robustness >= loose.margin - 1e-6  # no finishing, no second start
    assert 1 < rough.iterations < cold.iterations
    seen = _recording_solves(monkeypatch)
    backend = loose._transcription.backend(loose._transcription.built("smooth"), "smooth", "ipopt")
    given, named = [], backend._warm_call.named
    monkeypatch.setattr(backend._warm_call, "named", lambda **a: given.append(a) or named(**a))
    moved = np.array([0.05, 0.0, 0.02, 0.0])
    polished = loose.solve(strategy="local", x0=moved, warm_start=rough)
    # the polishing start's inactive multipliers are zero, the active ones kept
    start = given[0]["lam_g0"]
    assert np.count_nonzero(start) < np.count_nonzero(rough.lam_g)
    assert np.all((start == 0) | (start == rough.lam_g))
    again = loose.solve(strategy="local", x0=moved, warm_start=polished)
    assert seen == [(True, False, True), (True, False, False)]
    assert polished.success and not polished.loose and not again.loose
    reference = strict.solve(strategy="local", x0=moved, warm_start=cold)
    assert polished.robustness == pytest.approx(reference.robustness, abs=1e-3)


def test_a_polishing_start_refused_by_the_deadline_hands_back_cleared_multipliers():
    # a warm start's first iteration "took" 10 s, so a 1 s limit refuses it; the result is its
    # start, which is not loose: its multipliers must be the cleared ones, or the warm starts
    # after it would keep the loose complementarity for the rest of the run
    prob = reach_avoid(cold_solver_options={"ipopt.tol": 1e-2})
    rough = prob.solve(strategy="local")
    backend = prob._transcription.backend(prob._transcription.built("smooth"), "smooth", "ipopt")
    backend._deadline.first_s[True] = 10.0
    moved = np.array([0.05, 0.0, 0.02, 0.0])
    cut = prob.solve(strategy="local", x0=moved, warm_start=rough, time_limit=1.0)
    assert rough.loose and cut.timed_out and cut.iterations == 0 and not cut.loose
    lam_g = cut.iterate[2]
    assert np.count_nonzero(lam_g) < np.count_nonzero(rough.lam_g)
    assert np.all((lam_g == 0) | (lam_g == rough.lam_g))


@pytest.mark.parametrize("short, finished", [(1e-4, True), (0.5, False)])
def test_a_loose_result_just_short_of_the_margin_is_finished_before_a_second_start(
    monkeypatch, short, finished
):
    # the loose cold result judged ``short`` below the margin: 1e-4 short it is finished by a
    # warm start on the plain instance (which reaches the margin: no second start); 0.5
    # short, the cold second start runs at once (a finish would end next to it)
    from dataclasses import replace

    from mpc_stl.problem import solve

    prob = reach_avoid(cold_solver_options={"ipopt.tol": 1e-2})
    seen = _recording_solves(monkeypatch)
    once = solve.SolveLoop._solve_once

    def judged(self, run, backend, args, second, polish=False):
        sol = once(self, run, backend, args, second, polish)
        if sol.loose:
            sol = replace(sol, robustness=prob.margin - short)
        return sol

    monkeypatch.setattr(solve.SolveLoop, "_solve_once", judged)
    sol = prob.solve(strategy="local")
    second = (True, True, False) if finished else (False, True, False)
    assert seen == [(False, False, False), second]
    assert not sol.loose
    if finished:
        assert sol.robustness >= prob.margin - 1e-6


def test_inactive_multipliers_are_cleared_by_the_slack_indicator():
    from mpc_stl.problem.backends import inactive_cleared

    inf = np.inf
    lam = np.array([-2.0, 1e-3, 0.5, 1e-4, -1e-4, 3.0])
    values = np.array([0.0, 1.0, 2.0, 5.0, 0.0, 0.1])
    lower = np.array([0.0, -inf, -inf, 0.0, -inf, 0.1])
    upper = np.array([0.0, 1.5, 2.0, inf, inf, 4.0])
    # equality (kept), inactive upper row, active upper row (kept), inactive lower bound,
    # a free row (infinitely far from both bounds), an active lower bound (kept)
    cleared = inactive_cleared(lam, values, lower, upper)
    np.testing.assert_array_equal(cleared, [-2.0, 0.0, 0.5, 0.0, 0.0, 3.0])


def test_cold_solver_options_need_a_solver_with_a_cold_instance():
    prob = reach_avoid(u_bounds=U_BOUNDS, cold_solver_options={"fatrop.max_iter": 3})
    with pytest.raises(ProblemError, match="cold_solver_options apply to ipopt only"):
        prob.solve(solver="fatrop")


def test_warm_solver_options_need_a_solver_with_a_warm_instance():
    prob = reach_avoid(u_bounds=U_BOUNDS, warm_solver_options={"fatrop.max_iter": 3})
    with pytest.raises(ProblemError, match="warm_solver_options apply to ipopt only"):
        prob.solve(solver="fatrop")


WALL_STEPS = 20
CLOSING_WALL = np.linspace(1.0, -0.5, WALL_STEPS + 1)  # a wall that closes in over the task


def _below_a_wall(goal: str = "x > 1") -> Problem:
    """A point that must stay below a known wall signal (1 m high unless given) and reach
    ``goal`` at the end."""
    return Problem(
        DoubleIntegrator(2, dt=0.1),
        f"always[0,2](y < wall) and eventually[1.5,2]({goal})",
        np.zeros(4),
        WALL_STEPS,
        u_bounds=U_BOUNDS,
        signals={"wall": np.full(WALL_STEPS + 1, 1.0)},
    )


def test_known_signals_are_parameters():
    # a moving wall: y must stay below a bound that changes over time
    prob = _below_a_wall()
    closing = CLOSING_WALL  # the same structure, a new wall: y must duck
    a = prob.solve()
    b = prob.solve(signals={"wall": closing})
    assert a.robustness > 0 and b.robustness > 0
    assert np.all(b.x[:, 1] < closing)
    assert b.x[-1, 1] < -0.5 < a.x[-1, 1]


def test_a_warm_start_keeps_the_previous_auxiliaries_while_every_row_holds(monkeypatch):
    # the eventually's smooth max reads epigraph variables that the solver pushes below their
    # values (their weights vanish); at their natural values the max, and the root, read less
    prob = _below_a_wall("x > 1 and y > -1")
    first = prob.solve(strategy="local")
    lay = prob._transcription.built("smooth").layout
    starts = _recording_solves(monkeypatch, lambda args, *_: np.array(args["x0"]))
    prob.solve(strategy="local", warm_start=first)  # the same parameters: every row holds
    # the plan now crosses the wall: rows fail
    prob.solve(strategy="local", warm_start=first, signals={"wall": CLOSING_WALL})
    same, moved = starts
    np.testing.assert_array_equal(same[lay.aux], first.z[lay.aux])  # kept as they were
    assert same[-1] <= first.z[-1]
    assert np.all(moved[lay.aux] <= first.z[lay.aux])  # min(previous, natural)
    assert np.any(moved[lay.aux] < first.z[lay.aux])


def test_fixed_prefix_is_kept():
    prob = reach_avoid(u_bounds=U_BOUNDS)
    first = prob.solve()
    m = 5
    second = prob.solve(
        fixed_steps=m, fixed_x=first.x[: m + 1], fixed_u=first.u[:m], warm_start=first
    )
    np.testing.assert_allclose(second.x[: m + 1], first.x[: m + 1])
    np.testing.assert_allclose(second.u[:m], first.u[:m])
    assert second.robustness > 0


def test_unicycle_reach_with_rate_limits():
    spec = "eventually[3,4](abs(x - 3) < 0.3 and abs(y - 1) < 0.3)"
    prob = Problem(
        Unicycle(0.1),
        spec,
        [0, 0, 0],
        40,
        u_bounds=([0, -1], [2, 1]),
        du_bounds=([-0.3, -0.2], [0.3, 0.2]),
    )
    sol = prob.solve()
    assert sol.robustness > 0
    assert np.all(np.abs(np.diff(sol.u, axis=0)) <= np.array([0.3, 0.2]) + 1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"x0": np.zeros(3)}, "x0 must have 4"),
        ({"horizon": 10}, "spec needs 6 s"),
        ({"horizon": 0}, "horizon"),
        ({"spec": "always[0,1](x > obstacle)"}, "unknown signal"),
        ({"u_bounds": ([0, 0, 0], [1, 1, 1])}, "u_bounds"),
        ({"x_bounds": ([1, 1, -1, -1], [2, 2, 1, 1])}, "outside x_bounds"),
        ({"reference": (np.zeros((31, 2)), np.zeros((30, 2, 2)))}, "precisions"),
    ],
)
def test_bad_problems_raise_clear_errors(kwargs, message):
    args = {"dynamics": DoubleIntegrator(2, dt=0.2), "spec": REACH_AVOID, "x0": np.zeros(4)}
    args["horizon"] = 30
    args |= kwargs
    with pytest.raises(ProblemError, match=message):
        Problem(**args)


def test_sizes_count_the_blocks_of_the_nlp():
    sizes = reach_avoid().sizes()
    # the obstacle window's 31 smooth maxes merge into the root's epigraph variable; the goal
    # window's 11 boxes (epigraph variables, 4 rows each) are read by a smooth max: kept
    assert sizes == {
        "variables": 4 * 31 + 2 * 30 + (1 + 11) + 1,
        "states": 4 * 31,
        "inputs": 2 * 30,
        "auxiliaries": 1 + 11,
        "constraints": 4 * 30 + (31 + 1) + 11 * 4 + 1,  # dynamics, root, boxes, s <= rho
        "kkt_rows": sizes["variables"] + sizes["constraints"],
    }
    with pytest.raises(ProblemError, match="unknown encoding"):
        reach_avoid().sizes("milp")


def test_unknown_solver_and_encoding():
    prob = reach_avoid()
    with pytest.raises(ProblemError, match="unknown solver"):
        prob.solve(solver="cplex")
    with pytest.raises(ProblemError, match="unknown encoding"):
        prob.solve(encoding="milp")


def test_solver_failure_returns_best_verified_point():
    prob = reach_avoid(u_bounds=U_BOUNDS, solver_options={"ipopt.max_iter": 1})
    sol = prob.solve(strategy="local")
    assert not sol.success
    assert "best verified" in sol.status
    np.testing.assert_allclose(prob.dynamics.simulate(sol.x[0], sol.u), sol.x, atol=1e-9)
    # the global search falls back on its sampled rollouts, which are exact too
    best = prob.solve()
    assert not best.success and best.robustness >= sol.robustness
    np.testing.assert_allclose(prob.dynamics.simulate(best.x[0], best.u), best.x, atol=1e-9)


def test_outputs_become_signals():
    # the unicycle's front point (1 m ahead of the centre) must reach the box, not the centre
    def front_x(x, u):
        return x[0] + ca.cos(x[2])

    def front_y(x, u):
        return x[1] + ca.sin(x[2])

    spec = "eventually[3,4](abs(fx - 3) < 0.2 and abs(fy - 1) < 0.2)"
    prob = Problem(
        Unicycle(0.1),
        spec,
        [0, 0, 0],
        40,
        u_bounds=([0, -1], [2, 1]),
        outputs={"fx": front_x, "fy": front_y},
    )
    sol = prob.solve()
    assert sol.robustness > 0
    sig = prob.trajectory_signals(sol.x, sol.u)
    np.testing.assert_allclose(sig["fx"], sol.x[:, 0] + np.cos(sol.x[:, 2]))
    # the numpy signals are the symbolic ones' values, for every length
    for n in (len(sol.x), 7):
        x, u = sol.x[:n], sol.u[: n - 1]
        xs, us = ca.SX.sym("x", 3, n), ca.SX.sym("u", 2, n - 1)
        symbolic = prob.trajectory_signals(xs, us)
        values = ca.Function("s", [xs, us], list(symbolic.values()))(x.T, u.T)
        got = prob.trajectory_signals(x, u)
        assert list(got) == list(symbolic) == ["x", "y", "theta", "v", "omega", "fx", "fy"]
        for name, value in zip(symbolic, values, strict=True):
            np.testing.assert_array_equal(got[name], np.asarray(value).ravel())
    with pytest.raises(ProblemError, match="clash"):
        Problem(Unicycle(0.1), spec, [0, 0, 0], 40, outputs={"x": front_x, "fy": front_y})


def test_problems_of_one_structure_share_a_solver_and_solve_alike() -> None:
    import threading

    from mpc_stl.problem.backends import SHARED_BACKENDS, shared_backend
    from mpc_stl.problem.structure import structure_key
    from mpc_stl.problem.transcription import transcribe

    def backend(solver: str = "ipopt", spec: str = REACH_AVOID, n: int = 30, options=None):
        prob = Problem(DoubleIntegrator(2, dt=0.2), spec, np.zeros(4), n, u_bounds=U_BOUNDS)
        key = structure_key(prob, "smooth", prob.k)
        return shared_backend(
            solver, options or {}, key, lambda: transcribe(prob, "smooth", prob.k).nlp
        )

    first = backend()
    assert backend() is first  # another problem of the same structure
    wider_goal = REACH_AVOID.replace("y < 5", "y < 6")
    assert wider_goal != REACH_AVOID
    for change in (
        {"spec": wider_goal},  # another constant in the spec
        {"options": {"ipopt.max_iter": 5}},
        {"solver": "sqpmethod"},
    ):
        assert backend(**change) is not first
        assert backend() is first  # still kept: used last
    other = []
    worker = threading.Thread(target=lambda: other.append(backend()))
    worker.start()
    worker.join()
    assert other[0] is not first  # one cache per thread: IPOPT / MUMPS calls are not shared
    for n in range(31, 31 + SHARED_BACKENDS):  # the least recently used is dropped
        backend(n=n)
    assert backend() is not first
    # a problem whose solver is shared solves exactly as one built first
    one, two = reach_avoid(u_bounds=U_BOUNDS), reach_avoid(u_bounds=U_BOUNDS)
    a, b = one.solve(), two.solve()
    np.testing.assert_array_equal(a.x, b.x)
    assert (a.robustness, a.iterations, a.status) == (b.robustness, b.iterations, b.status)


def test_problems_of_one_structure_share_the_built_nlp_and_solve_alike(monkeypatch) -> None:
    """A later problem of the same structure in the same thread takes the NLP an earlier one
    built (no transcription): another x0 and reference solve exactly as with its own; another
    structure, another thread, or one beyond the kept ones build their own."""
    import threading

    from mpc_stl.problem import builds

    def make(x0=(0.0, 0.0, 0.0, 0.0), spec: str = REACH_AVOID, n: int = 30) -> Problem:
        return Problem(DoubleIntegrator(2, dt=0.2), spec, np.asarray(x0), n, u_bounds=U_BOUNDS)

    first = make()._transcription.built("smooth")
    calls = []
    real = builds.transcribe
    monkeypatch.setattr(builds, "transcribe", lambda *a, **k: calls.append(a) or real(*a, **k))
    shared = make(x0=(0.5, 0.2, 0.0, 0.0))
    assert shared._transcription.built("smooth") is first and not calls
    a = shared.solve(strategy="local")
    monkeypatch.setattr(builds._BUILDS, "get", lambda key: None)  # as in a new process
    own = make(x0=(0.5, 0.2, 0.0, 0.0))
    b = own.solve(strategy="local")
    assert len(calls) == 1 and own._transcription.built("smooth") is not first
    np.testing.assert_array_equal(a.x, b.x)
    assert (a.robustness, a.iterations, a.objective) == (b.robustness, b.iterations, b.objective)
    monkeypatch.undo()
    assert (
        make(spec=REACH_AVOID.replace("y < 5", "y < 6"))._transcription.built("smooth") is not first
    )
    other = []
    worker = threading.Thread(target=lambda: other.append(make()._transcription.built("smooth")))
    worker.start()
    worker.join()
    assert other[0] is not first  # one cache per thread
    for n in range(31, 31 + builds.SHARED_BUILDS):  # the least recently used is dropped
        make(n=n)._transcription.built("smooth")
    assert make()._transcription.built("smooth") is not first


def test_cold_solves_start_further_inside_the_bounds_than_warm_ones() -> None:
    """IPOPT's cold solves run on their own instance, pushed 1e-2 inside the bounds; warm ones
    (given multipliers) keep the 1e-6 pushes. From a guess with every input at its bound, one
    instance with the warm pushes for both took 127 iterations where the cold instance takes 23."""
    from mpc_stl.problem import backends

    prob = reach_avoid(u_bounds=U_BOUNDS)
    built = prob._transcription.built("smooth")
    lay = built.layout
    z0 = np.zeros(lay.n_z)
    z0[lay.inputs] = U_BOUNDS[1][0]  # every input at its upper bound
    lbz, ubz = built.lbz.copy(), built.ubz.copy()
    lbz[: lay.nx] = ubz[: lay.nx] = 0.0
    args = {"x0": z0, "p": np.zeros(built.nlp["p"].numel()), "lbx": lbz, "ubx": ubz}
    args |= {"lbg": built.lbg, "ubg": built.ubg}
    args |= {"lam_x0": np.zeros(lay.n_z), "lam_g0": np.zeros(built.lbg.shape[0])}

    def iterations(pushes: dict, start: dict) -> int:
        options = {"print_time": False} | backends._IPOPT_OPTIONS | backends._IPOPT_WARM
        solver = ca.nlpsol("reference", "ipopt", built.nlp, options | pushes)
        solver(**start)
        return solver.stats()["iter_count"]

    backend = backends.Backend("ipopt", built.nlp, {})
    cold = backend.solve(args)
    assert cold.success
    assert cold.iterations == iterations(backends._IPOPT_COLD, args)
    assert cold.iterations < iterations({}, args) / 2
    warm = args | {"x0": cold.z, "lam_x0": cold.lam_x, "lam_g0": cold.lam_g}
    assert backend.solve(warm).iterations == iterations({}, warm)


def _limited_reach(limit: np.ndarray, weight: float = 1e4) -> Problem:
    """A unicycle that must reach x = 3 within 4 s, its speed limited by a known signal."""
    return Problem(
        Unicycle(0.1),
        "eventually[3,4](abs(x - 3) < 0.3 and abs(y) < 0.3)",
        [0, 0, 0],
        40,
        u_bounds=([0, -1], [2, 1]),
        du_bounds=([-0.3, -0.2], [0.3, 0.2]),
        input_limits={"v": "v_limit"},
        limit_weight=weight,
        signals={"v_limit": limit},
    )


def test_input_limits_hold_the_input_to_a_known_signal_per_step():
    """The limit is a parameter: 1.2 m/s for the first 1.5 s, then 0.6 m/s for 0.5 s. The
    plan keeps both (to the penalty's slack) and still reaches; without the penalty's weight
    it drives through the slow stretch faster; a new limit needs no new NLP."""
    limit = np.full(41, 2.0)
    limit[:15], limit[15:20] = 1.2, 0.6
    prob = _limited_reach(limit)
    sol = prob.solve()
    assert sol.robustness > 0
    assert np.max(sol.u[:, 0] - limit[:40]) <= 0.01
    free = _limited_reach(limit, weight=0.0).solve()
    assert np.max(free.u[:, 0] - limit[:40]) > 0.1
    tighter = limit.copy()
    tighter[20:25] = 0.3
    again = prob.solve(signals={"v_limit": tighter}, warm_start=sol)
    assert np.max(again.u[:, 0] - tighter[:40]) <= 0.01


@pytest.mark.parametrize(
    ("limits", "message"),
    [
        ({"speed": "v_limit"}, "'speed' is not an input"),
        ({"v": "x"}, r"input_limits\['v'\] must name a known signal"),
        ({"v": "d"}, r"input_limits\['v'\] must name a known signal"),  # an output
        (["v"], "input_limits must map input names to signal names"),
    ],
)
def test_bad_input_limits_name_the_problem(limits, message):
    with pytest.raises(ProblemError, match=message):
        Problem(
            Unicycle(0.1),
            "always[0,1](x < 5)",
            [0, 0, 0],
            20,
            input_limits=limits,
            outputs={"d": lambda x, u: x[0] + x[1]},
        )


def test_a_missing_limit_signal_says_that_input_limits_read_it():
    with pytest.raises(ProblemError, match="input_limits reads unknown signal"):
        Problem(Unicycle(0.1), "always[0,1](x < 5)", [0, 0, 0], 20, input_limits={"v": "v_lim"})
