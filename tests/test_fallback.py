"""The receding loop's fallback policy with scripted planners on a small road: a plan runs only
when the loop verifies it itself, else the still-valid previous plan, else the brake.

These tests are about the scheduled planning steps, so most run with the runtime monitor off
(``SCHEDULED``); tests/test_monitor.py covers the monitor's events on the same road."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from mpc_stl.errors import ProblemError
from mpc_stl.planners.base import Plan, PlanRequest
from mpc_stl.receding import RunSettings, run, verify
from mpc_stl.results import summary
from mpc_stl.world import World
from tests.roads import road

BOX = """[[obstacles]]
id = "box"
length = 2.0
width = 2.0
motion = "static"
known = false
pose = {{ x = 20.0, y = {box_y}, heading_deg = 0.0 }}"""


SCHEDULED = RunSettings(monitor=False)


def _road(
    tmp_path_factory,
    box_y: float,
    noise: float = 0.0,
    spec: str = "always[0,8](not in_box) and eventually[0,8](x > 5)",
):
    return road(
        tmp_path_factory.mktemp("road"),
        name="road",
        description="A straight road with a box that the sensor sees only from 12 m",
        duration=8.0,
        cycles=2,
        sensor=f"range = 12.0\nposition_noise = {noise}",
        end=40.0,
        half_width=6.0,
        slot=30.0,
        goal=35.0,
        obstacles=BOX.format(box_y=box_y),
        spec=spec,
        via=[[20.0, 0.0], [35.0, 0.0]],
        arrival=7.5,
    )


@pytest.fixture(scope="module")
def blocked(tmp_path_factory):
    """The box stands on the road, unseen from the start (20 m away, range 12 m)."""
    return _road(tmp_path_factory, 0.0)


@pytest.fixture(scope="module")
def clear(tmp_path_factory):
    """The box stands beside the road."""
    return _road(tmp_path_factory, 4.5)


@dataclass
class Scripted:
    """Drives a constant command from the current pose; claims robustness +1 whatever the truth,
    so only the loop's own verification can reject its plans. ``offset_m`` shifts the planned
    positions away from what the inputs drive (a dynamically infeasible plan)."""

    scenario: object
    command: tuple[float, float] = (4.0, 0.0)
    offset_m: float = 0.0
    name: str = "scripted"
    budgets: list = field(default_factory=list)
    requests: list = field(default_factory=list)
    initial_robustness: float = 0.25  # distinct values, to see them in the rows
    evaluations: int = 3

    def plan(self, request: PlanRequest) -> Plan:
        self.budgets.append(request.budget_s)
        self.requests.append(request)
        sc = self.scenario
        n_future = sc.n_samples - 1 - request.step
        u, inputs, states = request.u_prev, [], [request.x_now]
        vehicle = sc.ego.vehicle
        for _ in range(n_future):
            u = vehicle.limit(np.array(self.command), u)
            inputs.append(u)
            states.append(vehicle.dynamics.next_state(states[-1], u))
        x = np.vstack([request.x_history[:-1], states])
        x[request.step + 1 :, 0] += self.offset_m
        return Plan(
            x=x,
            u=np.vstack([request.u_history, inputs]),
            initial_robustness=self.initial_robustness,
            robustness=1.0,
            planning_time=0.0,
            status="scripted",
            success=True,
            evaluations=self.evaluations,
        )


def test_a_verified_plan_runs_and_the_row_records_it(clear):
    result = run(clear, Scripted(clear))
    assert [c.fallback for c in result.cycles] == [None, None]
    assert all(c.rejected is None and c.optimized_robustness > 0 for c in result.cycles)
    assert result.spec_robustness > 0 and not result.geometry.collision


def test_a_plan_claiming_satisfaction_that_violates_the_spec_is_not_executed(blocked):
    """Cycle 2 sees the box: the same driving plan now hits it (its claim of +1 is ignored);
    the previous plan hits it too, so the vehicle brakes, and stops before the box."""
    result = run(blocked, Scripted(blocked), SCHEDULED)
    first, second = result.cycles
    assert first.fallback is None and first.optimized_robustness > 0
    assert second.fallback == "brake"
    assert second.rejected.reason.startswith("robustness") and second.rejected.solver_success
    assert second.rejected.verification.robustness <= 0
    assert second.rejected.verification.feasible
    # the row's robustness and trajectory are the executed brake's, not the rejected plan's
    assert second.optimized_robustness != second.rejected.verification.robustness
    assert not np.allclose(second.planned, second.rejected.planned)
    k = round(second.t_start / blocked.dt)
    np.testing.assert_allclose(second.planned, result.trajectory[:, :3], atol=1e-9)
    v = result.trajectory[k:, 3]
    assert v[0] > 3.5 and np.all((np.diff(v) < 0.0) | (v[1:] == 0.0)) and v[-1] == 0.0
    assert not result.geometry.collision


def test_a_failed_solve_keeps_the_previous_plan_while_it_stays_valid(clear):
    result = run(clear, Scripted(clear), RunSettings(inject_failures=frozenset({1})))
    second = result.cycles[1]
    assert second.fallback == "kept previous plan" and second.rejected.reason == "no finite plan"
    assert not second.solver_success and second.optimized_robustness > 0
    assert result.spec_robustness > 0


def test_a_previous_plan_invalidated_by_new_perception_is_not_kept(blocked):
    settings = RunSettings(inject_failures=frozenset({1}), monitor=False)
    result = run(blocked, Scripted(blocked), settings)
    second = result.cycles[1]
    assert second.fallback == "brake" and not result.geometry.collision
    assert result.trajectory[-1, 3] == 0.0


def test_a_dynamically_infeasible_plan_is_rejected(clear):
    result = run(clear, Scripted(clear, offset_m=0.5))
    first = result.cycles[0]
    assert first.fallback == "brake"
    assert first.rejected.reason.startswith("not dynamically feasible")
    assert first.rejected.verification.deviation_m == pytest.approx(0.5)
    assert np.all(result.trajectory[:, 3] == 0.0)  # braking from rest: it never moves
    within = run(clear, Scripted(clear, offset_m=0.01))
    assert within.cycles[0].fallback is None


def test_the_acceptance_threshold_is_the_bar(clear):
    result = run(clear, Scripted(clear), RunSettings(cycles=1))
    margin = result.cycles[0].optimized_robustness
    strict = run(clear, Scripted(clear), RunSettings(cycles=1, accept_threshold=margin))
    assert strict.cycles[0].fallback == "brake"
    assert strict.cycles[0].rejected.reason == f"robustness {margin:+.3f} <= {margin:g}"
    with pytest.raises(ProblemError, match="accept_threshold"):
        RunSettings(accept_threshold=float("nan"))
    with pytest.raises(ProblemError, match="feasibility_tol_m"):
        RunSettings(feasibility_tol_m=0.0)


def test_cycle_duration_and_budget_are_the_actual_segment_lengths(clear):
    """80 steps in 3 cycles are 27 + 26 + 27 steps, not 3 x 26.67."""
    planner = Scripted(clear)
    result = run(clear, planner, RunSettings(cycles=3))
    durations = [c.cycle_duration_s for c in result.cycles]
    np.testing.assert_allclose(durations, [2.7, 2.6, 2.7])
    np.testing.assert_allclose([c.t_end - c.t_start for c in result.cycles], durations)
    np.testing.assert_allclose(planner.budgets, durations)


def test_summary_rows_record_the_executed_and_the_rejected_plan(blocked):
    result = run(blocked, Scripted(blocked), SCHEDULED)
    rows = json.loads(json.dumps(summary(result), allow_nan=False))["cycles"]
    assert rows[0]["fallback"] is None and rows[0]["rejected"] is None
    assert rows[0]["solver_success"] is True
    executed, rejected = rows[1]["optimized_robustness"], rows[1]["rejected"]
    assert rows[1]["fallback"] == "brake"
    assert executed == pytest.approx(result.cycles[1].optimized_robustness)
    assert rejected["robustness"] == pytest.approx(
        result.cycles[1].rejected.verification.robustness
    )
    assert rejected["verified"] is False and rejected["feasible"] is True
    assert rejected["reason"].startswith("robustness") and rejected["solver_status"] == "scripted"


@pytest.mark.parametrize("v0", [4.0, 1.3])
def test_brake_stops_as_fast_as_the_limits_allow(blocked, v0):
    vehicle = blocked.ego.vehicle
    u = vehicle.brake(np.array([v0, 0.6]), 30)
    decel = -vehicle.limits.rate_low[0] * blocked.dt
    expected_v = np.maximum(v0 - decel * np.arange(1, 31), 0.0)
    np.testing.assert_allclose(u[:, 0], expected_v, atol=1e-12)
    assert u[-1, 1] == 0.0 and np.all(np.diff(np.abs(u[:, 1])) <= 0)


def test_rows_and_result_carry_the_run(clear):
    calls = []

    def progress(segments):
        calls.append(list(segments))
        return segments

    started = time.perf_counter()
    planner = Scripted(clear)
    result = run(clear, planner, RunSettings(cycles=2), progress=progress)
    wall = time.perf_counter() - started
    assert calls == [list(range(80))]  # one item per simulation step
    rows = [c.row() for c in result.cycles]
    first = result.cycles[0]
    assert rows[0] == {
        "cycle": 1,
        "t_start": 0.0,
        "t_end": 4.0,
        "initial_robustness": 0.25,
        "optimized_robustness": first.optimized_robustness,
        "optimization_time_s": first.optimization_time_s,
        "cycle_duration_s": 4.0,
        "budget_s": 4.0,
        "solver_status": "scripted",
        "solver_success": True,
        "fallback": None,
        "timed_out": False,
        "rejected": None,
        "trigger": None,
        "stop_verified": None,
    }
    assert [c.cycle for c in result.cycles] == [1, 2] and first.evaluations == 3
    seen = planner.requests[1].signals["box_xlb"]  # the perception reaches the planner
    assert seen.shape == (clear.n_samples,) and seen[-1] < 100.0  # seen: no longer far away
    assert 0.0 <= first.optimization_time_s <= wall and first.planned.shape == (clear.n_samples, 3)
    assert result.planner == "scripted" and result.settings == RunSettings(cycles=2)
    np.testing.assert_allclose(result.times, np.arange(clear.n_samples) * clear.dt)
    np.testing.assert_allclose(result.obstacles["box"], clear.obstacles[0].poses(result.times))
    # without unoptimised_trajectory() the "before" trajectory is the first plan
    np.testing.assert_allclose(result.reference_trajectory, first.planned)


def test_the_reference_trajectory_comes_from_the_planner_when_it_has_one(clear):
    before = np.zeros((clear.n_samples, 3))

    @dataclass
    class WithReference(Scripted):
        def unoptimised_trajectory(self) -> np.ndarray:
            return before

    result = run(clear, WithReference(clear), RunSettings(cycles=2))
    assert result.reference_trajectory is before


def test_injected_failure_row(clear):
    result = run(clear, Scripted(clear), RunSettings(cycles=2, inject_failures=frozenset({1})))
    row = result.cycles[1].row()
    assert row["solver_status"] == "injected failure" and row["solver_success"] is False
    assert row["initial_robustness"] == 0.25 and result.cycles[1].evaluations == 3
    assert row["rejected"] == {
        "reason": "no finite plan",
        "solver_status": "injected failure",
        "solver_success": False,
        "robustness": -np.inf,
        "deviation_m": np.inf,
        "feasible": False,
        "verified": False,
    }
    assert result.cycles[1].rejected.verification.threshold == 0.0
    assert row["optimized_robustness"] == result.cycles[1].optimized_robustness > 0


def test_periodic_mode_and_untimed_runs(clear):
    planner = Scripted(clear)
    result = run(clear, planner, RunSettings(mode="periodic", period=1.0, timed=False))
    assert [(c.t_start, c.t_end) for c in result.cycles] == [(t, t + 1.0) for t in range(8)]
    assert planner.budgets == [None] * 8
    assert all(c.fallback is None for c in result.cycles)
    with pytest.raises(ProblemError, match="not a multiple of dt"):
        run(clear, planner, RunSettings(mode="periodic", period=0.25))
    assert len(run(clear, planner, RunSettings(cycles=80)).cycles) == 80  # one step each
    every_step = run(clear, planner, RunSettings(mode="periodic", period=0.1))
    assert len(every_step.cycles) == 80
    with pytest.raises(ProblemError, match="81 cycles do not fit in 80 steps"):
        run(clear, planner, RunSettings(cycles=81))


def test_verify_rolls_out_from_the_last_executed_input(clear):
    """Mid-acceleration the rate limit starts from the last input: an exact rollout of the
    planned inputs deviates by nothing."""
    world = World(clear)
    for _ in range(5):
        world.step([4.0, 0.0])  # speeds 0.2 ... 1.0 m/s
    planner = Scripted(clear)
    request = PlanRequest(world.k, world.states, world.inputs, world.perceive().signals(81))
    plan = planner.plan(request)
    settings = RunSettings()
    check = verify(clear.formula(), world, plan.x, plan.u, request.signals, settings)
    assert check.deviation_m < 1e-12 and check.verified
    assert check.threshold == settings.accept_threshold
    assert check.tolerance_m == settings.feasibility_tol_m
    broken = plan.x.copy()
    broken[-1, 1] = np.nan  # finite inputs, a state that is not
    assert verify(clear.formula(), world, broken, plan.u, request.signals, settings).reason() == (
        "no finite plan"
    )


def test_the_seed_fixes_the_sensor_noise(tmp_path_factory):
    noisy = _road(tmp_path_factory, 0.0, noise=0.3)
    runs = [
        run(noisy, Scripted(noisy), RunSettings(seed=seed, monitor=False)) for seed in (5, 5, 6)
    ]
    values = [r.cycles[1].rejected.verification.robustness for r in runs]
    assert values[0] == values[1] != values[2]


def test_single_mode_plans_once_with_the_true_motion_and_runs_open_loop(blocked):
    """The paper's single-cycle planning: one plan at t = 0 that sees the box the sensor cannot
    see yet (full observation), no wall-clock budget, executed whatever its verification says:
    the scripted plan drives into the box, and the row records its negative robustness."""
    planner = Scripted(blocked)
    result = run(blocked, planner, RunSettings(mode="single"))
    assert [r.step for r in planner.requests] == [0] and planner.budgets == [None]
    truth = World(blocked).true_signals(blocked.n_samples)
    perceived = World(blocked).perceive().signals(blocked.n_samples)
    seen = planner.requests[0].signals
    np.testing.assert_array_equal(seen["box_xlb"], truth["box_xlb"])
    assert not np.array_equal(perceived["box_xlb"], truth["box_xlb"])  # unseen at t = 0
    (row,) = result.cycles
    assert (row.t_start, row.t_end) == (0.0, pytest.approx((blocked.n_samples - 1) * blocked.dt))
    assert row.fallback is None and row.rejected is None and row.budget_s is None
    assert row.optimized_robustness == pytest.approx(result.spec_robustness)
    assert result.spec_robustness < 0 and result.geometry.collision
    np.testing.assert_allclose(result.trajectory[:, :3], row.planned, atol=1e-9)  # open loop
    # the same plan in cycles mode is not executed into the box: the loop brakes
    assert not run(blocked, Scripted(blocked), RunSettings(mode="cycles")).geometry.collision


def test_paper_budget_gives_the_plans_the_papers_timing(clear):
    planner = Scripted(clear)
    run(clear, planner, RunSettings(cycles=4, budget="paper"))
    assert planner.budgets == [None, 7.65, 8.172, 9.412]
    planner = Scripted(clear)
    result = run(clear, planner, RunSettings(cycles=4, budget="paper", budget_scale=4))
    assert planner.budgets == [None, *(pytest.approx(4 * b) for b in (7.65, 8.172, 9.412))]
    assert [c.budget_s for c in result.cycles] == planner.budgets
    planner = Scripted(clear)
    run(clear, planner, RunSettings(cycles=4, budget="paper", timed=False))
    assert planner.budgets == [None] * 4
    with pytest.raises(ProblemError, match="4 cycles"):
        run(clear, Scripted(clear), RunSettings(budget="paper"))  # the road has 2 cycles


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"budget": "paper", "mode": "periodic"}, "use mode 'cycles' with 4 cycles"),
        ({"budget": "paper", "cycles": 3}, "use mode 'cycles' with 4 cycles"),
        ({"budget": "soon"}, "unknown budget"),
        ({"budget_scale": 0.0}, "budget_scale"),
        ({"mode": "twice"}, "single"),
    ],
)
def test_bad_budget_settings(settings, message):
    with pytest.raises(ProblemError, match=message):
        RunSettings(**settings)


def test_verification_judges_the_inputs_the_vehicle_applies(tmp_path_factory):
    # a spec on the speed (v <= 4 m/s on this ego): a planner that asks for 6 m/s, its states
    # the honest rollout of what the vehicle applies, is judged on the 4 m/s it drives (and
    # rejected), not on the 6 m/s it asked for
    spec = "always[0,8](not in_box) and eventually[0,8](v > 4.5)"
    sc = _road(tmp_path_factory, 4.5, spec=spec)

    class TooFast:
        name = "too-fast"

        def plan(self, request):
            vehicle, n_future = sc.ego.vehicle, sc.n_samples - 1 - request.step
            commands, u, xs = np.tile([6.0, 0.0], (n_future, 1)), request.u_prev, [request.x_now]
            for command in commands:
                u = vehicle.limit(command, u)
                xs.append(vehicle.dynamics.next_state(xs[-1], u))
            x = np.vstack([request.x_history[:-1], xs])
            return Plan(x, np.vstack([request.u_history, commands]), 0.0, 1.0, 0.0, "ok", True)

    result = run(sc, TooFast(), RunSettings(monitor=False))
    assert result.spec_robustness < 0  # what was driven never exceeds 4 m/s
    assert all(c.fallback is not None for c in result.cycles)
    assert all(c.rejected.verification.robustness < 0 for c in result.cycles)
