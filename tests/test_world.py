"""World simulation: limited inputs, RK4 stepping, perception within range, CV predictions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import scenarios
from mpc_stl.dynamics import Unicycle
from mpc_stl.errors import SignalError
from mpc_stl.stl import parse
from mpc_stl.stl import robustness as stl_robustness
from mpc_stl.world import World, ego_signals, true_signals
from scenarios.model import FAR_AWAY


@pytest.fixture(scope="module")
def valet_a():
    return scenarios.load("valet-a")


def test_step_clips_rates_and_bounds_and_integrates_rk4(valet_a):
    world = World(valet_a)
    state = world.step([10.0, 5.0])
    # from rest: v limited by accel 2 m/s^2 * 0.1 s, omega by 2 rad/s^2 * 0.1 s
    np.testing.assert_allclose(world.inputs[-1], [0.2, 0.2])
    expected = Unicycle(valet_a.dt).next_state(valet_a.ego.start, np.array([0.2, 0.2]))
    np.testing.assert_allclose(state, expected)
    for _ in range(60):
        world.step([10.0, 5.0])
    assert world.inputs[:, 0].max() == pytest.approx(4.0) and world.inputs[
        :, 1
    ].max() == pytest.approx(1.0)
    assert np.abs(np.diff(world.inputs[:, 0])).max() <= 0.2 + 1e-12
    assert world.k == 61 and world.t == pytest.approx(6.1)
    assert world.trajectory().shape == (62, 5)
    with pytest.raises(SignalError, match="finite input"):
        world.step([np.nan, 0.0])


def test_perception_range_history_and_prediction(valet_a):
    world = World(valet_a, seed=0)
    p0 = world.perceive()
    ids = list(p0.ids)
    oncoming = ids.index("oncoming")
    # the oncoming car (50, 7.75) is out of the 30 m range from the start (2, 4.25)
    assert not p0.seen[oncoming]
    sig = p0.signals(valet_a.n_samples)
    assert sig["oncoming_xlb"].min() > FAR_AWAY - 100
    # the van (10, 1.25) is within range from the start: exported at its true place
    truth = true_signals(valet_a)
    np.testing.assert_allclose(sig["van_xlb"], truth["van_xlb"])
    for _ in range(45):  # drive towards the oncoming car at 2 m/s
        world.step([2.0, 0.0])
    p = world.perceive()
    assert p.visible[oncoming] and p.seen[oncoming]
    sig = p.signals(valet_a.n_samples)
    k = p.k
    # past samples: far before the first sighting, true where observed
    first = int(np.argmax(~np.isnan(p.history[oncoming, :, 0])))
    assert 0 < first <= k
    assert sig["oncoming_xlb"][first - 1] > FAR_AWAY - 100
    np.testing.assert_allclose(
        sig["oncoming_xlb"][first : k + 1], truth["oncoming_xlb"][first : k + 1]
    )
    # future: constant velocity from the current pose (moving -x at 3 m/s)
    pose = world.obstacle_poses()["oncoming"]
    ahead = np.arange(1, valet_a.n_samples - k) * valet_a.dt
    np.testing.assert_allclose(
        sig["oncoming_xlb"][k + 1 :],
        pose[0] - 3.0 * ahead - (2.1 + valet_a.ego.disc_radius),
        atol=1e-9,
    )
    assert set(sig) == set(truth)


def test_prediction_is_wrong_for_stop_and_go():
    sc = scenarios.load("crosswalk")
    world = World(sc)
    for _ in range(40):  # ped2 is walking at 1.2 m/s and will stop at 4.5 s
        world.step([2.5, 0.0])
    p = world.perceive()
    j = p.ids.index("ped2")
    assert p.seen[j]
    predicted = p.signals(sc.n_samples)["ped2_ylb"][60]
    true = true_signals(sc)["ped2_ylb"][60]
    assert predicted < true - 1.0  # predicted to keep walking (-y) through the stop


def _known(sc, obstacle_id, known):
    """A copy of ``sc`` with obstacle ``obstacle_id``'s ``known`` flag set."""
    obstacles = tuple(replace(o, known=known) if o.id == obstacle_id else o for o in sc.obstacles)
    return replace(sc, obstacles=obstacles)


def test_noise_is_seeded():
    sc = replace(_known(scenarios.load("valet-a"), "van", False), position_noise=0.2)
    a, b, c = World(sc, seed=3), World(sc, seed=3), World(sc, seed=4)
    sa, sb, sc_ = (w.perceive().signals(10)["van_xlb"] for w in (a, b, c))
    np.testing.assert_array_equal(sa, sb)
    assert not np.allclose(sa, sc_)
    # the van on the map is exported at its true place, noise or not
    known = World(replace(scenarios.load("valet-a"), position_noise=0.2), seed=3)
    truth = true_signals(sc, 10)["van_xlb"]
    np.testing.assert_array_equal(known.perceive().signals(10)["van_xlb"], truth)


def test_known_static_obstacles_are_map_knowledge(valet_a):
    """Static obstacles default to ``known``: exported at their true pose from k = 0, even far
    beyond the sensor range, so a spec reading their bounds gets the true value."""
    known = {o.id: o.known for o in valet_a.obstacles}
    assert known == {o.id: o.is_static for o in valet_a.obstacles} and known["car_front"]
    p0 = World(valet_a, seed=0).perceive()
    j = p0.ids.index("car_front")
    start = valet_a.ego.start
    far = np.hypot(*(valet_a.obstacle("car_front").poses(0.0)[0, :2] - start[:2]))
    assert far > valet_a.sensor_range and not p0.seen[j] and p0.known[j]
    sig, truth = p0.signals(valet_a.n_samples), true_signals(valet_a)
    for name in valet_a.obstacle("car_front").signal_names():
        np.testing.assert_array_equal(sig[name], truth[name])
    gap = parse("car_front_xlb - x_disc2 > 0")
    ego = ego_signals(np.tile([*start, 0.0, 0.0], (valet_a.n_samples, 1)), valet_a.ego)
    expected = truth["car_front_xlb"][0] - (start[0] + valet_a.ego.vehicle.disc_offsets[2])
    assert stl_robustness(gap, {**sig, **ego}, valet_a.dt) == pytest.approx(expected)
    assert expected < 100  # not the 1e3 m placeholder of an unseen obstacle
    # the same obstacle off the map is far away until perceived
    hidden = World(_known(valet_a, "car_front", False)).perceive().signals(valet_a.n_samples)
    assert hidden["car_front_xlb"].min() > FAR_AWAY - 10
    # a moving obstacle declared known (a broadcast schedule) follows its true motion
    told = World(_known(valet_a, "crossing", True)).perceive().signals(valet_a.n_samples)
    np.testing.assert_allclose(told["crossing_ylb"], truth["crossing_ylb"])


def test_lights_and_true_signals(valet_a):
    sc = scenarios.load("valet-b")
    world = World(sc)
    assert world.lights_red() == {"light": True}
    for _ in range(41):
        world.step([0.0, 0.0])
    assert world.lights_red() == {"light": False}
    sig = world.true_signals()
    assert sig["light_red"][:41].min() == 1.0 and sig["light_red"][42:].max() == 0.0
    assert len(sig["cross_car_xlb"]) == sc.n_samples


def test_world_runs_past_the_task_duration(valet_a):
    world = World(valet_a)
    for _ in range(valet_a.n_samples + 20):
        world.step([1.0, 0.0])
    assert world.perceive().signals(world.k + 1)["van_xub"].shape == (world.k + 1,)


def test_ego_signals_shape_check():
    with pytest.raises(SignalError, match=r"must be \(n, 5\)"):
        ego_signals(np.zeros((3, 4)), scenarios.load("valet-a").ego)
