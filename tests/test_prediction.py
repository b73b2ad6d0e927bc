"""Obstacle prediction models (constant velocity, known route, reachable sets), their file keys,
and occlusion of the sensor by obstacles."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mpc_stl.errors import ScenarioError
from mpc_stl.world import World
from scenarios.model import Prediction, bounds_from_poses, rectangles
from tests.roads import road

# stop-and-go on an L-shaped route: 1.5 m/s, stands 2-3 s, turns the corner at (15, 6)
WALKER = """[[obstacles]]
id = "ped"
length = 0.6
width = 0.6
motion = "waypoints"
points = [[15.0, 9.0], [15.0, 6.0], [25.0, 6.0]]
speeds = [1.5]
pauses = [[2.0, 3.0]]
{keys}
"""


def _load(tmp_path, obstacles: str, prediction: str = "", sensor: str = ""):
    return road(
        tmp_path,
        name="scene",
        duration=8.0,
        cycles=1,
        sensor=f"range = 40.0\n{sensor}",
        extra=prediction,
        end=40.0,
        half_width=10.0,
        slot=30.0,
        goal=35.0,
        lane=False,
        obstacles=obstacles,
        spec="eventually[0,8](x > 5)",
        via=[[35.0, 0.0]],
        arrival=7.5,
    )


def test_reachable_growth_holds_every_accel_bounded_motion():
    """Random 2-D motions with |a| <= 2 and |v| <= 3 stay within the growth radius of the
    constant-velocity prediction over the horizon."""
    rng = np.random.default_rng(0)
    prediction = Prediction("reachable", max_speed=3.0, max_accel=2.0)
    dt, steps, horizon = 0.01, 200, 2.0
    tau = np.arange(1, steps + 1) * dt
    for _ in range(200):
        v0 = rng.uniform(-2.0, 2.0, 2)
        v, p, positions = v0.copy(), np.zeros(2), []
        for _ in range(steps):
            a = rng.uniform(-1.0, 1.0, 2)
            a *= 2.0 * rng.uniform() / max(np.hypot(*a), 1e-12)
            v_new = v + a * dt
            if np.hypot(*v_new) > 3.0:
                v_new *= 3.0 / np.hypot(*v_new)
            p = p + 0.5 * (v + v_new) * dt
            v = v_new
            positions.append(p.copy())
        gap = np.hypot(*(np.array(positions) - tau[:, None] * v0).T)
        growth = prediction.growth(tau, np.hypot(*v0), horizon)
        assert np.all(gap <= growth + 1e-9)
    assert np.all(Prediction().growth(tau, 1.0, horizon) == 0.0)
    held = prediction.growth(np.array([2.0, 5.0]), 0.0, horizon)
    assert held[0] == held[1] == pytest.approx(4.0)  # min(2 * 2^2 / 2, 3 * 2)


def test_reachable_growth_holds_with_a_velocity_one_sample_old():
    """A causal sensor (IR-SIM's) reports the velocity of the step just executed: random
    motions with |a| <= 2 observed with the velocity of one sample (0.1 s) before escape the
    growth for an exact velocity, and stay within the growth for a velocity ``lag`` = 0.1 s
    old."""
    rng = np.random.default_rng(1)
    prediction = Prediction("reachable", max_speed=3.0, max_accel=2.0)
    dt, lag, horizon = 0.01, 0.1, 2.0
    back, steps = round(lag / dt), 200
    tau = np.arange(1, steps + 1) * dt
    escaped = 0
    for _ in range(200):
        v = rng.uniform(-1.5, 1.5, 2)
        push = rng.uniform(-1.0, 1.0, 2)
        push *= 2.0 / max(np.hypot(*push), 1e-12)  # the strongest acceleration, one direction
        velocities, positions, p = [v.copy()], [], np.zeros(2)
        for i in range(back + steps):
            a = push if i < back + 20 else rng.uniform(-1.0, 1.0, 2) * 2.0 / np.sqrt(2.0)
            v_new = v + a * dt
            if np.hypot(*v_new) > 3.0:
                v_new *= 3.0 / np.hypot(*v_new)
            if i >= back:
                p = p + 0.5 * (v + v_new) * dt
                positions.append(p.copy())
            v = v_new
            velocities.append(v.copy())
        v0 = velocities[0]  # observed at sample `back`, the velocity `lag` seconds before
        gap = np.hypot(*(np.array(positions) - tau[:, None] * v0).T)
        escaped += bool(np.any(gap > prediction.growth(tau, np.hypot(*v0), horizon) + 1e-9))
        assert np.all(gap <= prediction.growth(tau, np.hypot(*v0), horizon, lag) + 1e-9)
    assert escaped == 200  # all: the strongest push during the lag leaves the old set


def test_reachable_sets_contain_the_true_stop_and_go_footprint(tmp_path):
    """Waypoint motion starts and stops at once (unbounded acceleration), so only the speed
    bound holds: declared as a large max_accel, the predicted boxes contain the true one at
    every sample within the horizon of every step's perception; constant velocity does not."""
    keys = "prediction = 'reachable'\nmax_speed = 1.5\nmax_accel = 1000.0"
    sc = _load(tmp_path, WALKER.format(keys=keys), "[prediction]\nhorizon = 1.0")
    cv = _load(tmp_path, WALKER.format(keys=""))
    h = round(1.0 / sc.dt)
    for scenario, contained in ((sc, True), (cv, False)):
        world, ped = World(scenario), scenario.obstacles[0]
        truth = bounds_from_poses(
            ped.poses(scenario.times), ped.length, ped.width, scenario.ego.disc_radius
        )
        inside = []
        for k in range(scenario.n_samples - h - 1):
            bounds = world.perceive().bounds(scenario.n_samples)[0, k : k + h + 1]
            true = truth[k : k + h + 1]
            inside.append(
                np.all(bounds[:, [0, 2]] <= true[:, [0, 2]] + 1e-9)
                and np.all(bounds[:, [1, 3]] >= true[:, [1, 3]] - 1e-9)
            )
            world.step([0.0, 0.0])
        assert all(inside) is contained


def test_footprints_are_the_shapes_behind_the_bounds(tmp_path):
    keys = "prediction = 'reachable'\nmax_speed = 1.5\nmax_accel = 2.0"
    sc = _load(tmp_path, WALKER.format(keys=keys))
    perception = World(sc).perceive()
    samples = np.arange(0, sc.n_samples, 7)
    shapes = perception.footprints(samples)[0]
    r = sc.ego.disc_radius
    for shape, box in zip(shapes, perception.bounds(sc.n_samples)[0, samples], strict=True):
        xlb, ylb, xub, yub = shapely.bounds(shapely.buffer(shape, r))
        assert xlb >= box[0] - 1e-6 and xub <= box[1] + 1e-6
        assert ylb >= box[2] - 1e-6 and yub <= box[3] + 1e-6
    assert shapes[0].equals_exact(rectangles(perception.last_pose[:1], 0.6, 0.6)[0], 1e-9)


def test_route_prediction_turns_the_corner(tmp_path):
    """Observed walking south at 1.5 m/s, 1.05 m before the corner: 2 s later the route
    prediction is 1.95 m east of (15, 6), heading east; constant velocity walks on south."""
    route = _load(tmp_path, WALKER.format(keys="prediction = 'route'"))
    straight = _load(tmp_path, WALKER.format(keys=""))
    for scenario, expected in ((route, (16.95, 6.0, 0.0)), (straight, (15.0, 4.05, -np.pi / 2))):
        world = World(scenario)
        while world.k < 13:  # at t = 1.3 s: y = 9 - 1.95 = 7.05
            world.step([0.0, 0.0])
        pose = world.perceive().poses(scenario.n_samples)[0, 13 + 20]  # 2 s later: 3 m on
        np.testing.assert_allclose(pose, expected, atol=1e-6)


def test_occlusion_hides_a_pedestrian_behind_a_van(tmp_path):
    van = """[[obstacles]]
id = "van"
length = 5.0
width = 2.0
motion = "static"
pose = { x = 15.0, y = 3.0, heading_deg = 0.0 }

[[obstacles]]
id = "ped"
length = 0.6
width = 0.6
motion = "static"
known = false
pose = { x = 20.0, y = 4.0, heading_deg = 0.0 }
"""
    hidden = _load(tmp_path, van, sensor="occlusion = true")
    assert not World(hidden).perceive().visible[1]
    assert World(_load(tmp_path, van)).perceive().visible[1]  # occlusion is opt-in
    world = World(hidden)
    for _ in range(30):  # at x = 8 m the van still covers every line of sight
        world.step([4.0, 0.0])
    assert not world.perceive().visible[1] and world.perceive().visible[0]
    for _ in range(20):  # at x = 16 m the corner (20.3, 3.7) shows past the van
        world.step([4.0, 0.0])
    assert world.perceive().visible[1]


@pytest.mark.parametrize(
    "keys, prediction, message",
    [
        ("prediction = 'kalman'", "", "unknown prediction 'kalman'"),
        (
            "prediction = 'reachable'\nmax_speed = 1.0",
            "",
            "needs the obstacle's declared max_accel",
        ),
        ("max_speed = -1.0", "", "max_speed: must be positive"),
        ("", "[prediction]\nmodel = 'psychic'", "unknown prediction 'psychic'"),
        ("", "[prediction]\nhorizon = 0.0", "must be positive"),
        ("", "[prediction]\nhorizont = 1.0", "unknown key"),
    ],
)
def test_prediction_keys_are_checked(tmp_path, keys, prediction, message):
    with pytest.raises(ScenarioError, match=message):
        _load(tmp_path, WALKER.format(keys=keys), prediction)


def test_the_scenario_default_applies_to_every_obstacle(tmp_path):
    sc = _load(
        tmp_path,
        WALKER.format(keys="max_speed = 2.0\nmax_accel = 3.0"),
        "[prediction]\nmodel = 'reachable'\nhorizon = 2.5",
    )
    assert sc.obstacles[0].prediction == Prediction("reachable", 2.0, 3.0)
    assert sc.prediction_horizon == 2.5
    with pytest.raises(ScenarioError, match="occlusion: expected true or false"):
        _load(tmp_path, WALKER.format(keys=""), sensor="occlusion = 1")
