"""The runtime monitor: event-triggered replanning and the verified emergency stop, with
scripted planners on a small road (a box that appears 6 m ahead, a pedestrian who turns back
into the road), and the prediction models it relies on."""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest

import scenarios
from mpc_stl.errors import ProblemError
from mpc_stl.receding import RunSettings, _Policy, run, verify, whole_task_robustness
from mpc_stl.results import summary
from mpc_stl.table import cycle_table
from mpc_stl.world import World
from tests.roads import road
from tests.test_fallback import Scripted

BOX = 'motion = "static"\nknown = false\npose = { x = 20.0, y = 0.0, heading_deg = 0.0 }'
# walks away from the road, turns at y = 4 and crosses it back (CV predicts it leaving)
REVERSING = (
    'motion = "waypoints"\npoints = [[20.0, 1.5], [20.0, 4.0], [20.0, -6.0]]\nspeeds = [1.3]'
)


def _scenario(tmp_path, motion: str, *, size: float, sensor_range: float):
    return road(
        tmp_path,
        name="surprise",
        description="A straight road, one planning cycle, and something the first plan cannot know",
        duration=10.0,
        cycles=1,
        sensor=f"range = {sensor_range}",
        end=50.0,
        half_width=8.0,
        slot=35.0,
        goal=40.0,
        obstacles=f'[[obstacles]]\nid = "thing"\nlength = {size}\nwidth = {size}\n{motion}',
        spec="always[0,10](not in_thing) and eventually[0,10](x > 5)",
        via=[[20.0, 0.0], [40.0, 0.0]],
        arrival=9.5,
    )


@pytest.fixture
def box_6m_ahead(tmp_path):
    """A 2 m box first seen when the ego's front bumper is 6 m from it (range centre to
    centre: 2.1 + 6 + 1 m)."""
    return _scenario(tmp_path, BOX, size=2.0, sensor_range=9.1)


@pytest.fixture
def reversing(tmp_path):
    return _scenario(tmp_path, REVERSING, size=0.6, sensor_range=30.0)


def test_a_box_appearing_6m_ahead_without_the_monitor_is_hit(box_6m_ahead):
    result = run(box_6m_ahead, Scripted(box_6m_ahead), RunSettings(monitor=False))
    assert result.geometry.collision and result.events == []


def test_a_box_appearing_6m_ahead_triggers_a_verified_emergency_stop(box_6m_ahead):
    result = run(box_6m_ahead, Scripted(box_6m_ahead))
    assert not result.geometry.collision
    first = result.events[0]
    seen_at = first.t_start
    world = World(box_6m_ahead)
    for k in range(round(seen_at / box_6m_ahead.dt)):
        world.step(result.trajectory[k, 3:])
    gap = 20.0 - 1.0 - (world.ego_state[0] + 2.1)
    assert 5.6 < gap <= 6.0  # the event comes in the step the box is first seen
    assert first.trigger.startswith("clearance") and first.action == "emergency stop"
    assert first.stop_verified is True
    assert first.rejected.reason.startswith("robustness")
    recorded = summary(result)["events"][0]  # and in summary.json
    assert recorded["cause"] == first.trigger and recorded["stop_verified"] is True
    k = round(seen_at / box_6m_ahead.dt)
    assert np.any(result.trajectory[k:, 3] == 0.0)
    # while it stands, the loop retries every 0.5 s; the straight plan is rejected until it
    # can no longer reach the box before the task ends
    retries = result.events[1:]
    assert all(e.trigger == "retry after braking" for e in retries)
    assert len(retries) > 5 and all(e.action == "emergency stop" for e in retries[:5])
    np.testing.assert_allclose(np.diff([e.t_start for e in retries]), 0.5, atol=1e-9)


def test_a_pedestrian_turning_back_into_the_road(reversing):
    """Constant velocity predicts the pedestrian leaving; the turn is an event, the ego stops,
    and drives on once a retry's plan verifies."""
    assert run(reversing, Scripted(reversing), RunSettings(monitor=False)).geometry.collision
    result = run(reversing, Scripted(reversing))
    assert not result.geometry.collision and result.spec_robustness > 0
    actions = [e.action for e in result.events]
    assert actions[0] == "emergency stop" and result.events[0].stop_verified
    assert actions[-1] == "replanned"  # the retry once the pedestrian has crossed
    turn = 2.5 / 1.3  # s: the pedestrian turns at y = 4
    assert turn < result.events[0].t_start < turn + 0.5


def test_events_are_rows_of_the_table_and_of_summary_json(reversing):
    result = run(reversing, Scripted(reversing))
    content = json.loads(json.dumps(summary(result), allow_nan=False))
    events = content["events"]
    assert len(events) == len(result.events) > 0
    assert set(events[0]) == {
        "t",
        "cause",
        "action",
        "planning_time_s",
        "time_left_s",
        "stop_verified",
    }
    assert (
        events[0]["cause"] == result.events[0].trigger and events[0]["action"] == "emergency stop"
    )
    rows = content["cycles"]
    assert [r["trigger"] for r in rows if r["trigger"]] == [e["cause"] for e in events]
    assert rows[0]["trigger"] is None  # the scheduled first plan
    table = cycle_table(result.cycles)
    assert table.count("event: ") == len(events) and "(stop verified)" in table
    # rows tile the task: each ends where the next begins
    starts = [c.t_start for c in result.cycles]
    assert [c.t_end for c in result.cycles] == [*starts[1:], 10.0]


def test_a_late_event_plan_is_not_executed(box_6m_ahead):
    """Timed: an event plan that takes longer than the time left is replaced by the stop."""

    class Slow(Scripted):
        def plan(self, request):
            if len(self.requests) == 1:  # the first event's plan
                time.sleep(request.budget_s + 0.05)
            return super().plan(request)

    result = run(box_6m_ahead, Slow(box_6m_ahead), RunSettings(timed=True))
    first = result.events[0]
    assert first.rejected.reason.startswith("late:") and first.action == "emergency stop"
    assert not result.geometry.collision


def test_monitor_settings_are_checked():
    for key, value in [
        ("monitor", 1),
        ("monitor_horizon", 0.0),
        ("retry_period", -1.0),
        ("clearance_threshold", float("nan")),
    ]:
        with pytest.raises(ProblemError, match=key):
            RunSettings(**{key: value})


def test_the_monitor_robustness_on_changed_predictions_is_the_full_evaluation():
    """The monitor keeps the executing plan's robustness per sub-formula and re-evaluates only
    what reads a changed obstacle: on random changes of the perceived velocities (every step
    where the predicted future changed), its value is the full evaluation's, to the bit."""
    sc = scenarios.load("crosswalk")
    settings = RunSettings(clearance_threshold=-1e9, accept_threshold=-1e9)  # nothing triggers
    world = World(sc, seed=0)
    policy = _Policy(sc.formula(), world, settings)
    demo = sc.demonstrations()[0]
    x, u = demo[:, :3], demo[:-1, 3:]
    perception = world.perceive()
    signals = perception.signals(sc.n_samples)
    check = verify(policy.formula, world, x, u, signals, settings)
    policy._execute(x, u, check, perception.bounds(sc.n_samples), signals, braking=False)
    rng = np.random.default_rng(7)
    sensed = world.perceive
    seen: list = []

    def perceive():  # the sensor's velocity estimates, randomly off
        p = sensed()
        jolt = rng.normal(0.0, 1.0, p.last_velocity.shape) * (rng.random((len(p.ids), 1)) < 0.3)
        seen.append(replace(p, last_velocity=p.last_velocity + jolt))
        return seen[-1]

    world.perceive = perceive
    checked = 0
    for k in range(120):
        world.step(u[k])
        before = policy._bounds
        assert policy.watch() is None
        if policy._bounds is not before:  # the future changed: the robustness was re-checked
            full = whole_task_robustness(
                policy.formula, policy._trajectory, seen[-1].signals(sc.n_samples), sc.dt, sc.ego
            )
            assert policy._robustness.update({}) == full
            checked += 1
    assert checked > 30


class LaggingWorld(World):
    """The built-in world with IR-SIM's sensor (docs/irsim.md): it reports the velocity of the
    step just executed, so a change of motion is perceived one sample late."""

    def _truth(self):
        pose, _ = super()._truth()
        return pose, self._true_velocity[:, max(self.k - 1, 0)]


def test_a_velocity_seen_one_sample_late_is_caught_one_step_later(reversing):
    """The pedestrian's turn reaches the lagging sensor one sample late: without the monitor
    the ego drives into it; with it, the event comes one step after the prompt sensor's, the
    stop is verified and the run is clean."""
    lagging = {"world_factory": LaggingWorld}
    off = run(reversing, Scripted(reversing), RunSettings(monitor=False), **lagging)
    assert off.geometry.collision and off.events == []
    prompt = run(reversing, Scripted(reversing)).events[0]
    result = run(reversing, Scripted(reversing), **lagging)
    assert not result.geometry.collision and result.spec_robustness > 0
    first = result.events[0]
    assert first.t_start == pytest.approx(prompt.t_start + reversing.dt)
    assert first.action == "emergency stop" and first.stop_verified
    assert summary(result)["events"][0]["cause"] == first.trigger


def test_the_robustness_check_sees_the_turn_in_the_first_step_after_it(reversing):
    """The turned pedestrian's new path crosses the plan beyond what the clearance check sees
    at once: the exact robustness on the changed prediction is the event, in the first step
    after the turn (without it, the clearance triggers 0.3 s later)."""
    first = run(reversing, Scripted(reversing)).events[0]
    assert first.trigger.startswith("robustness") and first.action == "emergency stop"
    turn = 2.5 / 1.3  # s
    assert first.t_start == pytest.approx(np.ceil(turn / reversing.dt) * reversing.dt)


def test_the_time_left_for_a_clearance_event_runs_to_the_first_conflict(tmp_path):
    # driving straight into a box: the replan may take until braking would start too late
    # for the first sample below the threshold, not for the deepest one
    from mpc_stl.receding import _rollout

    sc = _scenario(tmp_path, BOX, size=6.0, sensor_range=60.0)
    world = World(sc)
    for _ in range(25):
        world.step(np.array([4.0, 0.0]))
    n, k, settings = sc.n_samples, world.k, RunSettings()
    policy = _Policy(sc.formula(), world, settings)
    u = np.vstack([world.inputs, np.tile([4.0, 0.0], (n - 1 - k, 1))])
    x = np.vstack([world.states[:-1], _rollout(world, u[k:])[0]])
    perception = world.perceive()
    signals = policy.signals(perception)
    check = verify(policy.formula, world, x, u, signals, settings)
    policy._execute(x, u, check, perception.bounds(n), signals, braking=False)
    cause, left = policy.watch()
    box, centres = perception.bounds(n)[0], policy._centres
    inside = (
        (box[:, None, 0] <= centres[..., 0])
        & (centres[..., 0] <= box[:, None, 1])
        & (box[:, None, 2] <= centres[..., 1])
        & (centres[..., 1] <= box[:, None, 3])
    ).any(axis=1)
    first = k + int(np.argmax(inside[k:]))
    assert left == max(1, first - k - policy._stop_steps())
    assert f"at {first * sc.dt:.1f} s" in cause


def test_a_new_plan_needs_the_clearance_the_monitor_asks_for(tmp_path_factory):
    # a box beside the road, 2.36 m from the disc centres, and a clearance threshold of 3 m:
    # the plan that passes it is refused like a kept previous plan would be (it was executed,
    # and the monitor fired on it every step after)
    from tests.test_fallback import _road

    clear = _road(tmp_path_factory, 4.5)
    result = run(clear, Scripted(clear), RunSettings(clearance_threshold=3.0))
    assert sum(c.fallback is None for c in result.events) <= 1
    refused = [c for c in result.cycles if c.rejected is not None]
    assert refused and all(" m below 3 m" in c.rejected.reason for c in refused)
    assert all(c.fallback in ("brake", "kept previous plan") for c in refused)
