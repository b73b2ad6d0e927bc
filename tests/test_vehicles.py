"""Vehicle models: dynamics against numeric integration, feature inverse, one disc cover,
braking, and the scenario keys that select a model."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import scenarios
from mpc_stl.errors import ScenarioError
from mpc_stl.pipeline import run_scenario
from mpc_stl.receding import RunSettings
from mpc_stl.vehicles import BicycleModel, InputLimits, UnicycleModel

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
LIMITS = InputLimits(
    np.array([0.0, -0.6]), np.array([4.0, 0.6]), np.array([-3.0, -1.0]), np.array([2.0, 1.0])
)


def _models():
    return [
        UnicycleModel(0.1, 4.2, 1.8, LIMITS),
        BicycleModel(0.1, 4.2, 1.8, LIMITS, wheelbase=2.7),
    ]


def _rhs(model, u):
    if model.name == "bicycle":
        return lambda t, s: [
            u[0] * np.cos(s[2]),
            u[0] * np.sin(s[2]),
            u[0] * np.tan(u[1]) / model.wheelbase,
        ]
    return lambda t, s: [u[0] * np.cos(s[2]), u[0] * np.sin(s[2]), u[1]]


@pytest.mark.parametrize("model", _models(), ids=lambda m: m.name)
def test_step_matches_numeric_integration(model):
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi])
        u = rng.uniform(LIMITS.low, LIMITS.high)
        ref = solve_ivp(_rhs(model, u), (0, model.dt), x, rtol=1e-11, atol=1e-12).y[:, -1]
        np.testing.assert_allclose(model.dynamics.next_state(x, u), ref, atol=1e-6)


def test_bicycle_turns_on_its_radius():
    """A full circle at full lock: radius wheelbase / tan(steer)."""
    model = _models()[1]
    radius = 2.7 / np.tan(0.6)
    n = round(2 * np.pi * radius / (1.0 * model.dt))
    xs = model.dynamics.simulate([0, 0, 0], np.tile([1.0, 0.6], (n, 1)))
    centre = np.array([0.0, radius])
    np.testing.assert_allclose(np.hypot(*(xs[:, :2] - centre).T), radius, atol=1e-5)


@pytest.mark.parametrize("model", _models(), ids=lambda m: m.name)
def test_feature_map_inverse(model):
    poses = np.random.default_rng(2).uniform([-9, -9, -np.pi + 1e-6], [9, 9, np.pi], (50, 3))
    np.testing.assert_allclose(model.pose(model.features(poses)), poses, atol=1e-12)
    x = ca.SX.sym("x", 3)
    fn = ca.Function("f", [x], [model.features_casadi(x)])
    for pose in poses[:5]:
        np.testing.assert_allclose(np.asarray(fn(pose)).ravel(), model.features(pose), atol=1e-12)


@pytest.mark.parametrize("model", _models(), ids=lambda m: m.name)
def test_disc_cover_numpy_equals_casadi(model):
    states = np.random.default_rng(3).uniform([-9, -9, -4], [9, 9, 4], (30, 3))
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    outputs = model.disc_outputs()
    fn = ca.Function("discs", [x, u], [ca.vertcat(*(f(x, u) for f in outputs.values()))])
    numeric = model.disc_centres(states)
    for state, centres in zip(states, numeric, strict=True):
        np.testing.assert_allclose(
            np.asarray(fn(state, np.zeros(2))).ravel(), centres.ravel(), atol=1e-12
        )
    assert list(outputs) == [name for pair in model.disc_names() for name in pair]


@pytest.mark.parametrize("model", _models(), ids=lambda m: m.name)
def test_braking_stops_within_the_limits(model):
    u_prev = np.array([4.0, 0.5])
    u = model.brake(u_prev, 30)
    previous = np.vstack([u_prev, u[:-1]])
    np.testing.assert_allclose([model.limit(a, b) for a, b in zip(u, previous, strict=True)], u)
    stop = math.ceil(4.0 / (3.0 * model.dt))  # full braking at 3 m/s^2
    assert np.all(u[stop - 1 :, 0] == 0) and np.all(u[: stop - 1, 0] > 0)


def test_inputs_along_a_rollout_reproduce_it():
    """Seeding from a path: the inputs along a model's own rollout are that rollout's inputs."""
    for model in _models():
        u = np.column_stack([np.linspace(0.5, 2.0, 40), 0.4 * np.sin(np.linspace(0, 3, 40))])
        xs = model.dynamics.simulate([1.0, 2.0, 0.3], u)
        np.testing.assert_allclose(model.inputs_along(xs), u, atol=0.02)


def _ego_file(tmp_path, ego_keys: str):
    text = scenarios.load("valet-a").path.read_text()
    start = text.index("v = [0.0, 4.0]")
    end = text.index("omega_rate = [-2.0, 2.0]   # rad/s^2") + len(
        "omega_rate = [-2.0, 2.0]   # rad/s^2"
    )
    path = tmp_path / "bike.toml"
    path.write_text(text[:start] + ego_keys + text[end:])
    return path


BICYCLE_KEYS = """model = "bicycle"
wheelbase = 2.7
v = [0.0, 4.0]
steer = [-0.6, 0.6]
accel = [-3.0, 2.0]
steer_rate = [-1.0, 1.0]"""


def test_scenario_selects_the_bicycle(tmp_path):
    sc = scenarios.load(_ego_file(tmp_path, BICYCLE_KEYS))
    vehicle = sc.ego.vehicle
    assert isinstance(vehicle, BicycleModel) and vehicle.wheelbase == 2.7
    np.testing.assert_array_equal(vehicle.u_bounds[1], [4.0, 0.6])
    assert "steer" in sc.signal_names() and "omega" not in sc.signal_names()
    assert sc.demonstrations()[0].shape == (sc.n_samples, 5)
    assert isinstance(scenarios.load("valet-a").ego.vehicle, UnicycleModel)


@pytest.mark.parametrize(
    ("keys", "message"),
    [
        (
            BICYCLE_KEYS.replace("steer_rate", "omega_rate"),
            "ego.omega_rate: not a key of the bicycle",
        ),
        (BICYCLE_KEYS.replace('"bicycle"', '"unicycle"'), "ego.steer: not a key of the unicycle"),
        (BICYCLE_KEYS.replace('"bicycle"', '"tank"'), "ego.model: unknown vehicle model 'tank'"),
        (BICYCLE_KEYS.replace("[-0.6, 0.6]", "[-1.6, 1.6]"), "ego.steer: must lie within"),
        (BICYCLE_KEYS.replace("2.7", "-1"), "ego.wheelbase: must be positive"),
    ],
)
def test_wrong_keys_for_a_model_name_the_file_key_and_model(tmp_path, keys, message):
    path = _ego_file(tmp_path, keys)
    with pytest.raises(ScenarioError, match=message) as err:
        scenarios.load(path)
    assert str(path) in str(err.value)


def test_bicycle_valet_a_parks_in_a_receding_run():
    """valet-a with the bicycle keys (the example file): planned in cycles (untimed), it parks,
    the shapely check of the executed footprints passes and the whole-task spec holds."""
    sc = scenarios.load(EXAMPLES / "valet-a-bicycle.toml")
    assert sc.ego.vehicle.name == "bicycle"
    result = run_scenario(sc, settings=RunSettings(timed=False))
    geometry = result.geometry
    assert geometry.reached_goal and not geometry.collision and geometry.ok
    assert result.spec_satisfied
    assert result.trajectory.shape == (sc.n_samples, 5)
    assert result.config["planner"] == "nlp" and result.config["solver"] == "ipopt"


def test_max_curvature_is_the_turning_radius_of_the_bicycle():
    unicycle, bicycle = _models()
    assert unicycle.max_curvature == np.inf
    assert bicycle.max_curvature == pytest.approx(np.tan(0.6) / 2.7)  # radius 3.95 m


def test_bicycle_demonstrations_drive_a_path_it_can_follow():
    """The driver pursues the closest path within the bicycle's turning radius that keeps its
    discs out of the static obstacles, not the unicycle's via-points: the path's curvature
    stays within the limit, and the four demonstrations end at the goal within 0.35 rad of the
    kerb's heading (pursuing the via-points themselves, they ended 0.86 - 1.14 rad nose-in)."""
    from scenarios.demonstrator import _CURVATURE_SHARE, _within_curvature

    sc = scenarios.load(EXAMPLES / "valet-a-bicycle.toml")
    vehicle, goal = sc.ego.vehicle, sc.ego.goal
    boxes = np.array([o.bounds(0.0, vehicle.disc_radius)[0] for o in sc.obstacles if o.is_static])
    start = sc.demonstrator.starts[0]
    polyline = np.vstack([start[:2], sc.demonstrator.via, goal[:2]])
    path = _within_curvature(polyline, start[2], goal[2], vehicle, boxes, 80)
    step = np.diff(path, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    curvature = np.diff(heading) / np.hypot(*step.T)[1:]
    assert np.abs(curvature).max() <= _CURVATURE_SHARE * vehicle.max_curvature * (1 + 1e-6)
    centres = vehicle.disc_centres(np.column_stack([path[1:], heading]))
    for xlb, xub, ylb, yub in boxes:
        inside = (centres[..., 0] > xlb) & (centres[..., 0] < xub)
        inside &= (centres[..., 1] > ylb) & (centres[..., 1] < yub)
        assert not inside.any()
    for demo in sc.demonstrations():
        assert np.hypot(*(demo[-1, :2] - goal[:2])) < 0.3
        assert abs(demo[-1, 2] - goal[2]) < 0.35
        assert np.all(np.abs(demo[:, 4]) <= 0.6 + 1e-9)
    # a vehicle that turns on the spot drives the via-points as drawn
    unicycle = scenarios.load("valet-a").ego.vehicle
    assert _within_curvature(polyline, start[2], goal[2], unicycle, boxes, 80) is polyline
    wall = np.array([[20.0, 22.0, -20.0, 30.0]])  # across the street: no path exists
    with pytest.raises(ScenarioError, match="no path along the via-points"):
        _within_curvature(polyline, start[2], goal[2], vehicle, wall, 80)


def test_the_goal_heading_counts_modulo_a_full_turn():
    """A right turn from heading south to heading west: the goal heading given as pi or as
    -pi (the same direction) gives the same path, ending westward at the goal."""
    from scenarios.demonstrator import _within_curvature

    _, bicycle = _models()
    polyline = np.array([[0.0, 0.0], [0.0, -6.0], [-3.0, -10.0], [-12.0, -10.0]])
    no_obstacles = np.zeros((0, 4))
    paths = [
        _within_curvature(polyline, -np.pi / 2, heading, bicycle, no_obstacles, 40)
        for heading in (np.pi, -np.pi)
    ]
    np.testing.assert_allclose(paths[0], paths[1], atol=1e-6)
    end = paths[0][-1] - paths[0][-2]
    assert abs(np.cos(np.arctan2(end[1], end[0])) + 1) < 0.05  # heading west
    assert np.hypot(*(paths[0][-1] - polyline[-1])) < 0.3
