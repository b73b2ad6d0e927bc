"""Scenario files: built-ins load, signals/definitions, motion models, demonstrations, variants."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely

import scenarios
from mpc_stl.errors import ScenarioError
from mpc_stl.stl import robustness as stl_robustness
from mpc_stl.world import ego_signals, true_signals
from scenarios.motion import ConstantVelocity, Waypoints

BUILTIN = scenarios.names()


def test_builtins_are_listed():
    assert {"valet-a", "valet-b"} <= set(BUILTIN) and len(BUILTIN) >= 3


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_loads_with_contract_fields(name):
    sc = scenarios.load(name)
    assert sc.name == name and sc.path.is_file()
    assert sc.n_samples == round(sc.duration / sc.dt) + 1 == 201
    assert sc.cycles == 4 and sc.sensor_range > 0
    assert all(isinstance(p, shapely.Polygon) for p in sc.regions.values())
    assert sc.ego.goal_region in sc.regions
    names = sc.signal_names()
    assert names[:5] == ["x", "y", "theta", "v", "omega"]
    for obs in sc.obstacles:
        assert f"{obs.id}_xlb" in names and f"in_{obs.id}" in sc.definitions
    formula = sc.formula()
    assert formula.signals <= set(names) and formula.horizon == pytest.approx(20.0)
    ego = sc.ego.signal_names()
    assert names[: len(ego)] == list(ego) and ego[5:] == tuple(
        f"{c}_disc{j}" for j in range(sc.ego.discs) for c in "xy"
    )
    assert set(true_signals(sc)) == set(names) - set(ego)


def test_load_by_path_equals_by_name():
    by_name = scenarios.load("valet-a")
    by_path = scenarios.load(by_name.path)
    assert by_path.spec_text == by_name.spec_text and by_path.definitions == by_name.definitions


def test_disc_cover_contains_the_footprint_and_is_tight():
    """Every point of the rectangle lies in some disc; the corners lie on the disc boundary."""
    ego = scenarios.load("valet-a").ego.vehicle
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 5):
        e = replace(ego, discs=n)
        d, r = e.disc_offsets, e.disc_radius
        np.testing.assert_allclose(d, -2.1 + 4.2 / (2 * n) + np.arange(n) * 4.2 / n, atol=1e-12)
        assert r == pytest.approx(np.hypot(4.2 / (2 * n), 0.9))
        poses = rng.uniform([-50, -50, -np.pi], [50, 50, np.pi], (500, 3))
        local = rng.uniform(-0.5, 0.5, (500, 2)) * [4.2, 1.8]
        corners = np.array([[2.1, 0.9], [-2.1, -0.9]])[rng.integers(0, 2, 500)]
        for body, tight in ((local, False), (corners, True)):
            c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
            world = poses[:, :2] + np.column_stack(
                [c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1]]
            )
            gaps = np.linalg.norm(e.disc_centres(poses) - world[:, None], axis=-1).min(axis=1)
            assert gaps.max() <= r + 1e-9
            if tight:
                np.testing.assert_allclose(gaps, r)
    one = replace(ego, discs=1)
    assert one.disc_radius == pytest.approx(ego.radius)
    np.testing.assert_allclose(one.disc_centres(np.array([[1.0, 2.0, 0.7]])), [[[1.0, 2.0]]])


def test_ego_signals_include_the_disc_centres():
    ego = scenarios.load("valet-a").ego
    traj = np.array([[1.0, 2.0, 0.0, 1.0, 0.0], [1.0, 2.0, np.pi / 2, 0.0, 0.5]])
    sig = ego_signals(traj, ego)
    assert tuple(sig) == ego.signal_names()
    np.testing.assert_allclose(sig["x_disc0"], [1.0 - 1.4, 1.0], atol=1e-12)
    np.testing.assert_allclose(sig["y_disc2"], [2.0, 2.0 + 1.4], atol=1e-12)
    np.testing.assert_allclose(sig["x_disc1"], sig["x"])
    np.testing.assert_allclose(sig["omega"], [0.0, 0.5])


def test_region_definitions_read_every_disc():
    sc = scenarios.load("valet-b")
    ego, r = sc.ego, sc.ego.disc_radius
    assert r == pytest.approx(np.hypot(0.7, 0.9)) and sc.ego.discs == 3
    f_in, f_inside = sc.formula("in_junction"), sc.formula("inside_waiting")

    def rob(formula, x, y, heading):
        return stl_robustness(formula, ego_signals(np.array([[x, y, heading, 0.0, 0.0]]), ego), 0.1)

    # junction box x in [18, 26]: heading +x, the front disc (x + 1.4) 0.1 m outside the grown
    # box is out, 0.1 m inside is in; heading +y, the middle disc (x) decides
    jy = sc.regions["junction"].bounds[1] + 5.0
    for x, heading, expect in [
        (18 - r - 1.4 - 0.1, 0.0, -0.1),
        (18 - r - 1.4 + 0.1, 0.0, 0.1),
        (18 - r - 0.1, np.pi / 2, -0.1),
        (18 - r + 0.1, np.pi / 2, 0.1),
    ]:
        assert rob(f_in, x, jy, heading) == pytest.approx(expect, abs=1e-5)
    # waiting box: every disc must fit inside (rear disc x - 1.4 >= xmin + r, front disc
    # x + 1.4 <= xmax - r)
    xmin, ymin, xmax, ymax = sc.regions["waiting"].bounds
    yc = (ymin + ymax) / 2
    for x, expect in [
        (xmin + r + 1.4 + 0.05, True),
        (xmin + r + 1.4 - 0.05, False),
        (xmax - r - 1.4 - 0.05, True),
        (xmax - r - 1.4 + 0.05, False),
    ]:
        assert (rob(f_inside, x, yc, 0.0) > 0) == expect


def test_obstacle_definition_is_an_or_over_discs():
    """``in_ID`` is positive as soon as any one disc centre is in the grown box."""
    sc = scenarios.load("valet-a")
    van = sc.obstacle("van")
    f = sc.formula("in_van")
    sig = {k: v[:1] for k, v in true_signals(sc).items()}
    xlb = sig["van_xlb"][0]
    assert xlb == pytest.approx(van.motion.pose(0.0)[0, 0] - van.length / 2 - sc.ego.disc_radius)
    y = van.motion.pose(0.0)[0, 1]
    for x, expect in [(xlb - 1.4 - 0.2, False), (xlb - 1.4 + 0.2, True)]:  # front disc decides
        ego = ego_signals(np.array([[x, y, 0.0, 0.0, 0.0]]), sc.ego)
        assert (stl_robustness(f, {**sig, **ego}, sc.dt) > 0) == expect


def test_named_formulas_and_unknown_name():
    sc = scenarios.load("valet-b")
    assert sc.spec_text == "strict" and "until" in sc.definitions["strict"]
    assert "red_rule" in sc.definitions and sc.formula() == sc.formula("strict")
    assert sc.formula("strict").signals >= {"light_red", "x", "y"}
    with pytest.raises(ScenarioError, match="no formula named 'nope'"):
        sc.formula("nope")


def test_light_signal_is_dilated_by_one_sample():
    light = scenarios.load("valet-b").lights[0]
    t = np.round(np.arange(0, 6, 0.1), 10)
    red = light.signal(t, 0.1)
    assert red[t <= 4.0].min() == 1.0 and red[t >= 4.1].max() == 0.0
    assert light.is_red(3.99)[0] and not light.is_red(4.0)[0]


def test_waypoints_stop_and_go_is_vectorised_and_consistent():
    m = Waypoints(
        np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]]),
        np.array([2.0, 1.0]),
        1.0,
        np.array([[3.0, 4.0]]),
    )
    t = np.array([0.0, 1.0, 2.0, 3.5, 4.5, 7.0, 100.0])
    pose = m.pose(t)
    assert pose.shape == (7, 3)
    np.testing.assert_allclose(pose[:, 0], [0, 0, 2, 4, 5, 10, 10])
    np.testing.assert_allclose(pose[-1, :2], [10, 5])
    v = m.velocity(t)
    # right-continuous like the pauses: at start_time the obstacle already moves, so a sensor
    # reading at that instant predicts the motion that follows
    np.testing.assert_allclose(v[:, 0], [0, 2, 2, 0, 2, 0, 0], atol=1e-12)
    assert v[5, 1] == pytest.approx(1.0)  # on the second segment, heading +y
    # finite differences of the pose agree with the velocity away from the switch times
    tt = np.linspace(1.05, 12, 400)
    fd = (m.pose(tt + 1e-6)[:, :2] - m.pose(tt - 1e-6)[:, :2]) / 2e-6
    near_switch = np.min(np.abs(tt[:, None] - [3.0, 4.0, 7.0, 12.0]), axis=1) < 0.01
    np.testing.assert_allclose(fd[~near_switch], m.velocity(tt)[~near_switch], atol=1e-5)


def test_constant_velocity_shift_and_scale():
    m = ConstantVelocity(1.0, 2.0, np.pi / 2, 3.0)
    np.testing.assert_allclose(m.pose([2.0])[0], [1.0, 8.0, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(m.shifted(1, 0).scaled(2).pose([1.0])[0, :2], [2.0, 8.0], atol=1e-12)


@pytest.mark.parametrize("name", BUILTIN)
def test_demonstrations_shape_limits_and_seeding(name):
    sc = scenarios.load(name)
    demos = sc.demonstrations()
    assert len(demos) == len(sc.demonstrator.starts) == 4
    lim = sc.ego.vehicle.limits
    for d in demos:
        assert d.shape == (sc.n_samples, 5) and np.all(np.isfinite(d))
        assert np.all(lim.low - 1e-9 <= d[:, 3:]) and np.all(d[:, 3:] <= lim.high + 1e-9)
        assert np.abs(np.diff(d[:-1, 3])).max() <= 3.0 * sc.dt + 1e-9
        assert np.hypot(*(d[-1, :2] - sc.ego.goal[:2])) < 0.6  # reaches the goal
    again = sc.demonstrations()
    other = sc.demonstrations(seed=123)
    np.testing.assert_array_equal(demos[0], again[0])
    assert not np.allclose(demos[0], other[0])


@pytest.mark.parametrize("name", BUILTIN)
def test_demonstrations_respect_static_rules(name):
    """Static obstacles and the opposite lane are respected (only moving ones are ignored)."""
    sc = scenarios.load(name)
    signals = true_signals(sc)
    static = [o.id for o in sc.obstacles if o.is_static]
    rule = sc.formula("rules")
    from mpc_stl.stl import parse

    avoid_static = parse(" and ".join(f"always(not in_{i})" for i in static), sc.definitions)
    for d in sc.demonstrations():
        sig = {**signals, **ego_signals(d, sc.ego)}
        assert stl_robustness(parse("always(rules)", sc.definitions), sig, sc.dt) > 0
        assert stl_robustness(avoid_static, sig, sc.dt) > 0
        assert rule.signals <= set(sig)


def test_valet_a_demonstrations_violate_the_spec_by_the_moving_obstacle():
    from mpc_stl.stl import parse
    from mpc_stl.verify import check_trajectory

    sc = scenarios.load("valet-a")
    signals = true_signals(sc)
    crossing = parse("always(not in_crossing)", sc.definitions)
    for d in sc.demonstrations():
        sig = {**signals, **ego_signals(d, sc.ego)}
        assert stl_robustness(sc.formula(), sig, sc.dt) < 0
        assert stl_robustness(crossing, sig, sc.dt) < 0
        report = check_trajectory(sc, sc.times, d)
        assert report.collision and report.collision_obstacle == "crossing"
        assert report.reached_goal


def test_variant_is_seeded_and_moves_obstacles():
    sc = scenarios.load("valet-a")
    a, b, c = sc.variant(1), sc.variant(1), sc.variant(2)
    t = sc.times
    np.testing.assert_array_equal(a.obstacle("crossing").poses(t), b.obstacle("crossing").poses(t))
    assert not np.allclose(a.obstacle("crossing").poses(t), c.obstacle("crossing").poses(t))
    np.testing.assert_array_equal(a.obstacle("van").poses(t), sc.obstacle("van").poses(t))
    assert abs(a.ego.start[0] - sc.ego.start[0]) <= 0.5
    assert a.formula().signals == sc.formula().signals
