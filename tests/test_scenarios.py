"""Scenario files: built-ins load, signals/definitions, motion models, demonstrations, variants."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

import scenarios
from mpc_stl.errors import ScenarioError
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
    assert set(true_signals(sc)) == set(names) - {"x", "y", "theta", "v", "omega"}


def test_load_by_path_equals_by_name():
    by_name = scenarios.load("valet-a")
    by_path = scenarios.load(by_name.path)
    assert by_path.spec_text == by_name.spec_text and by_path.definitions == by_name.definitions


def test_region_definitions_are_inflated_and_deflated():
    sc = scenarios.load("valet-b")
    r = sc.ego.radius
    assert r == pytest.approx(np.hypot(4.2, 1.8) / 2)
    f_in, f_inside = sc.formula("in_junction"), sc.formula("inside_waiting")
    # junction box x in [18, 26]: centre 0.1 m outside the grown box is out, 0.1 m inside is in
    for x, expect in [(18 - r - 0.1, False), (18 - r + 0.1, True), (22.0, True)]:
        sig = {"x": np.array([x]), "y": np.array([5.0])}
        assert (f_in.robustness(sig, 0.1) > 0) == expect
    # waiting box x in [10, 18], y in [2.6, 8.5]: the disc must fit inside
    for x, expect in [(10 + r + 0.05, True), (10 + r - 0.05, False)]:
        sig = {"x": np.array([x]), "y": np.array([5.5])}
        assert (f_inside.robustness(sig, 0.1) > 0) == expect


def test_named_formulas_and_unknown_name():
    sc = scenarios.load("valet-b")
    assert "until" in sc.spec_text and "red_rule" in sc.definitions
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
    np.testing.assert_allclose(v[:, 0], [0, 0, 2, 0, 2, 0, 0], atol=1e-12)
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
    lim = sc.ego.limits
    for d in demos:
        assert d.shape == (sc.n_samples, 5) and np.all(np.isfinite(d))
        assert lim.v[0] - 1e-9 <= d[:, 3].min() and d[:, 3].max() <= lim.v[1] + 1e-9
        assert np.abs(d[:, 4]).max() <= lim.omega[1] + 1e-9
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
        sig = {**signals, **ego_signals(d)}
        assert parse("always(rules)", sc.definitions).robustness(sig, sc.dt) > 0
        assert avoid_static.robustness(sig, sc.dt) > 0
        assert rule.signals <= set(sig)


def test_valet_a_demonstrations_violate_the_spec_by_the_moving_obstacle():
    from mpc_stl.stl import parse
    from mpc_stl.verify import check_trajectory

    sc = scenarios.load("valet-a")
    signals = true_signals(sc)
    crossing = parse("always(not in_crossing)", sc.definitions)
    for d in sc.demonstrations():
        sig = {**signals, **ego_signals(d)}
        assert sc.formula().robustness(sig, sc.dt) < 0
        assert crossing.robustness(sig, sc.dt) < 0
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
