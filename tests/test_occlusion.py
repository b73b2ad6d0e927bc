"""The occlusion-aware fail-safe speed (mpc_stl/occlusion.py) and how the nlp planner keeps it.

The fail-safe speed is checked against an independent reading of what the sensor cannot see:
points on a fine grid, each hidden when its line of sight from the ego's centre crosses an
occluder (shapely), and the vehicle's own brake rolled out step by step."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely

import scenarios
from mpc_stl.occlusion import SPEED_STEP, fail_safe_speed, hidden_agent, occluders
from mpc_stl.pipeline import run_scenario
from mpc_stl.planners.base import PlanRequest
from mpc_stl.planners.nlp import FAIL_SAFE_TOL, NLPPlanner, NLPSettings
from mpc_stl.problem import ArcLengthLimit
from mpc_stl.receding import RunSettings
from mpc_stl.references import fit_demonstrations
from mpc_stl.world import World

GRID = 0.05  # m between the independent check's candidate points


@pytest.fixture(scope="module")
def occluded():
    return scenarios.load("occluded")


@pytest.fixture(scope="module")
def hidden_points(occluded):
    """A function eye -> the candidate points near the van that the sensor cannot see."""
    van = shapely.union_all(occluders(occluded))
    xmin, ymin, xmax, ymax = van.buffer(8.0).bounds
    gx, gy = np.meshgrid(np.arange(xmin, xmax, GRID), np.arange(ymin, ymax, GRID))
    points = np.column_stack([gx.ravel(), gy.ravel()])
    inside_map = shapely.contains_xy(occluded.bounds, points[:, 0], points[:, 1])
    points = points[inside_map & ~shapely.contains_xy(van, points[:, 0], points[:, 1])]

    def hidden(eye: np.ndarray) -> np.ndarray:
        near = np.hypot(*(points - eye).T) <= occluded.sensor_range
        rays = shapely.linestrings([[eye, q] for q in points[near]])
        return points[near][shapely.intersects(rays, van)]

    return hidden


def _clearances(scenario, pose, v, hidden):
    """Per sample of one step at ``v`` then the brake (rolled out here): the front face's
    distance to the hidden points and the hidden agent's reach then."""
    ego, vehicle = scenario.ego, scenario.ego.vehicle
    agent = hidden_agent(scenario)
    u = vehicle.command(v, 0.0)
    states = [vehicle.dynamics.next_state(np.concatenate([pose, u])[: vehicle.nx], u)]
    for command in vehicle.brake(u, 100):
        if abs(command[0]) < 1e-9:
            break
        states.append(vehicle.dynamics.next_state(states[-1], command))
    states = np.array(states)
    ahead = np.column_stack([np.cos(states[:, 2]), np.sin(states[:, 2])])
    centre = states[:, :2] + 0.5 * ego.length * ahead
    side = 0.5 * ego.width * ahead[:, ::-1] * [-1.0, 1.0]
    faces = shapely.linestrings(np.stack([centre - side, centre + side], axis=1))
    distance = shapely.distance(faces[:, None], shapely.points(hidden)[None, :]).min(axis=1)
    reach = agent.radius + agent.speed * scenario.dt * np.arange(1, len(states) + 1)
    return distance, reach


@pytest.mark.parametrize(
    "pose",
    [(5.0, 4.25, 0.0), (17.0, 4.25, 0.0), (18.5, 4.4, 0.0), (19.6, 4.25, 0.0),
     (20.4, 4.1, -0.05), (21.3, 4.25, 0.0), (19.0, 4.6, 0.08)],
)  # fmt: skip
def test_the_fail_safe_speed_is_one_step_below_the_largest_an_independent_check_accepts(
    occluded, hidden_points, pose
):
    """At the fail-safe speed, a little above it (the planner's tolerance, between two tried
    speeds) and one speed step above it, every face of the stop stays farther from every
    hidden point than the hidden agent can walk; two steps above, some face comes within its
    reach (allowing for the grids: GRID between candidate points, 0.05 m between tabulated
    faces)."""
    speed = fail_safe_speed(occluded)
    pose = np.array(pose)
    v = float(speed(*pose))
    hidden = hidden_points(pose[:2])
    assert hidden.size
    for above in (0.0, FAIL_SAFE_TOL, 0.5 * SPEED_STEP, SPEED_STEP):
        if 0 < v + above <= speed.v_max and (v < speed.v_max or above == 0):
            distance, reach = _clearances(occluded, pose, v + above, hidden)
            assert np.all(distance > reach), above
    if v + 2 * SPEED_STEP <= speed.v_max:
        distance, reach = _clearances(occluded, pose, v + 2 * SPEED_STEP, hidden)
        assert np.any(distance <= reach + GRID + 0.05)


def test_the_fail_safe_speed_slows_the_ego_only_near_the_van(occluded):
    speed = fail_safe_speed(occluded)
    x = np.arange(2.0, 40.0, 0.5)
    v = speed(x, np.full_like(x, 4.25), np.zeros_like(x))
    slow = x[v < speed.v_max]
    assert slow.min() > 15.0 and slow.max() < 22.5  # the van spans x = 16.75 - 22.25
    assert 0.5 < v.min() < 1.5
    # turned towards the van's corner, the face comes closer to what hides behind it
    assert speed(20.0, 4.25, -0.1) < speed(20.0, 4.25, 0.0)


def test_nothing_limits_the_speed_where_nothing_can_hide(occluded):
    assert fail_safe_speed(scenarios.load("valet-a")) is None  # no occlusion
    assert fail_safe_speed(replace(occluded, occlusion=False)) is None
    still = replace(occluded, obstacles=tuple(o for o in occluded.obstacles if o.is_static))
    assert fail_safe_speed(still) is None  # no agent to hide


def test_the_limit_read_along_a_fast_path_holds_where_the_slowed_path_is(occluded):
    """The planner's limit is a spline of arc length (ArcLengthLimit), read along the plan it
    starts from: a plan at 3 m/s past the van. The same path driven at the limit is elsewhere
    at every sample, yet at its own poses the exact fail-safe speed is at least the spline
    (it belongs to places, not to samples), and nowhere is the spline above the fast path's
    own fail-safe speed."""
    speed = fail_safe_speed(occluded)
    dt, n = occluded.dt, 120
    fast = np.column_stack([4.0 + 3.0 * dt * np.arange(n), np.full(n, 4.25), np.zeros(n)])
    limit = ArcLengthLimit("v_fs", 0.25, 40.0)
    coefficients = limit.coefficients(fast[:, :2], fast[:, 2], speed)
    along = fast[:, 0] - fast[0, 0]
    assert np.all(limit.values(coefficients, along) <= speed(*fast.T) + 1e-9)
    slowed = [0.0]
    for _ in range(n - 1):
        v = min(3.0, float(limit.values(coefficients, slowed[-1])))
        slowed.append(slowed[-1] + v * dt)
    slowed = np.array(slowed)
    assert slowed[-1] < along[-1] - 2.0  # it is slowed
    own = speed(fast[0, 0] + slowed, np.full(n, 4.25), np.zeros(n))
    assert np.all(limit.values(coefficients, slowed) <= own + 1e-9)


@pytest.fixture(scope="module")
def first_plans(occluded):
    """Variant 28's first plan with and without the fail-safe speed."""
    scenario = occluded.variant(28)
    model = fit_demonstrations(scenario.demonstrations(seed=28), 8, seed=28)
    world = World(scenario, seed=28)
    request = PlanRequest(
        0, world.states, world.inputs, world.perceive().signals(scenario.n_samples)
    )
    out = {}
    for on in (True, False):
        planner = NLPPlanner(scenario, model, NLPSettings(fail_safe_speed=on))
        out[on] = planner.plan(request)
    return scenario, fail_safe_speed(scenario), out


def test_the_first_plan_keeps_the_fail_safe_speed_and_passes_the_van_slower(first_plans):
    scenario, speed, plans = first_plans
    on, off = plans[True], plans[False]
    assert on.robustness > 0 and off.robustness > 0
    excess = lambda plan: np.max(plan.u[:, 0] - speed(*plan.x[:-1].T))  # noqa: E731
    assert excess(on) <= FAIL_SAFE_TOL and on.info["fail_safe_excess"] <= FAIL_SAFE_TOL
    assert excess(off) > 1.0
    passed = lambda plan: np.argmax(plan.x[:, 0] + 0.5 * scenario.ego.length > 22.25)  # noqa: E731
    assert passed(on) > passed(off) + 5  # at least 0.5 s later past the van's front


@pytest.mark.slow
def test_variant_28_runs_clean_only_with_the_fail_safe_speed(occluded):
    """The study's one strict failure before the fail-safe speed: the pedestrian comes into
    sight 1.4 m ahead of a car at 3 m/s, which cannot stop outside the disc cover's margin."""
    results = {
        on: run_scenario(
            occluded.variant(28),
            settings=RunSettings(timed=False, seed=28),
            overrides={"fail_safe_speed": str(on).lower()},
        )
        for on in (True, False)
    }
    on, off = results[True], results[False]
    assert on.geometry.ok and on.geometry.reached_goal and on.spec_satisfied
    assert not off.spec_satisfied
