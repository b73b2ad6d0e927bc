"""The runtime monitor's geometry against brute force: the clearance of the executing plan to
the predicted boxes (shapely, point by point) and the window the emergency stop is checked
over (docs/safety.md). Written for the gaps a mutation run of ``mpc_stl/receding.py`` found
(docs/testing.md); the policy is driven directly, with synthetic plans and predictions."""

from __future__ import annotations

import re

import numpy as np
import pytest
import shapely

from mpc_stl.errors import ProblemError
from mpc_stl.receding import RETRY, RunSettings, Verification, _Policy, run
from mpc_stl.world import World
from tests.test_fallback import Scripted, _road
from tests.test_monitor import BOX, _scenario


@pytest.fixture(scope="module")
def road(tmp_path_factory):
    return _road(tmp_path_factory, 0.0)


def _policy(scenario, k: int, settings: RunSettings | None = None) -> _Policy:
    """A policy whose world stands at sample ``k`` (the ego at rest)."""
    world = World(scenario)
    for _ in range(k):
        world.step(scenario.ego.vehicle.rest())
    return _Policy(scenario.formula(), world, settings or RunSettings())


def _signed(point: np.ndarray, box: np.ndarray) -> float:
    """Signed distance from a point to a box ``(xmin, xmax, ymin, ymax)``: negative inside."""
    shape = shapely.box(box[0], box[2], box[1], box[3])
    p = shapely.Point(point)
    return -shapely.distance(p, shape.exterior) if shapely.contains(shape, p) else p.distance(shape)


@pytest.mark.parametrize("seed", range(3))
def test_clearance_is_the_smallest_signed_distance_over_the_monitor_horizon(road, seed) -> None:
    rng = np.random.default_rng(seed)
    k = 7
    policy = _policy(road, k, RunSettings(excuse_standing=False))  # now is in the window
    n, h = policy.n, policy.horizon_steps
    centres = rng.uniform(-6, 6, size=(n, 3, 2))
    low = rng.uniform(-5, 4, size=(4, n, 2))
    size = rng.uniform(0.5, 3, size=(4, n, 2))
    bounds = np.stack(
        [low[..., 0], low[..., 0] + size[..., 0], low[..., 1], low[..., 1] + size[..., 1]], -1
    )
    # deep inside a box just before the window and just after it: not in the monitor's view
    for sample in (k - 1, k + h + 1):
        centres[sample, 0] = bounds[2, sample, [0, 2]] + size[2, sample] / 2
    policy._centres = centres
    value, j, at = policy._clearance(bounds)
    brute = {
        (s, o): min(_signed(c, bounds[o, s]) for c in centres[s])
        for s in range(k, k + h + 1)
        for o in range(4)
    }
    (_, o_min), best = min(brute.items(), key=lambda item: item[1])
    assert value == pytest.approx(best, abs=1e-9)
    # the sample is the first below the threshold (0 m): braking has to avoid that one
    assert (j, at) == (o_min, min(s for (s, _), v in brute.items() if v < 0))
    assert any(v < 0 for v in brute.values()) and any(v > 0 for v in brute.values())
    # no obstacle perceived: nothing to be close to
    assert policy._clearance(bounds[:0]) == (np.inf, -1, k)
    # with standing samples excused and the ego standing now, the window starts one later
    centres[k, 0] = bounds[1, k, [0, 2]] + size[1, k] / 2  # deep inside a box now
    assert policy._clearance(bounds)[1:] == (1, k)
    excused = _policy(road, k)
    excused._centres = centres
    brute_next = {key: v for key, v in brute.items() if key[0] > k}
    (_, o_next), best_next = min(brute_next.items(), key=lambda item: item[1])
    first_next = min(s for (s, _), v in brute_next.items() if v < 0)
    assert excused._clearance(bounds) == (pytest.approx(best_next, abs=1e-9), o_next, first_next)


class _Prediction:
    """A perception whose only obstacle covers the ego at one sample and is far away else."""

    def __init__(self, hit: int) -> None:
        self.hit = hit

    def footprints(self, samples: np.ndarray) -> np.ndarray:
        near, far = shapely.box(-1, -1, 1, 1), shapely.box(90, 90, 91, 91)
        return np.array([[near if s == self.hit else far for s in samples]], dtype=object)


def test_the_stop_is_checked_until_the_car_stands_and_a_monitor_horizon_beyond(road) -> None:
    k = 5
    policy = _policy(road, k)
    nx, h = policy.vehicle.nx, policy.horizon_steps
    trajectory = np.zeros((policy.n, nx + policy.vehicle.nu))
    still = k + 10  # the speed falls from 2 m/s to 0 at this sample
    trajectory[k:still, nx] = np.linspace(2.0, 0.2, still - k)
    policy._trajectory = trajectory
    for hit, safe in ((k, False), (still, False), (still + h, False), (still + h + 1, True)):
        assert policy.stop_is_safe(_Prediction(hit)) is safe, hit
    assert still + h + 1 < policy.n - 1  # the window ends before the task does
    # a brake that never stands still is checked to the end of the task
    trajectory[k:, nx] = 0.5
    assert policy.stop_is_safe(_Prediction(policy.n - 1)) is False


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"budget_scale": 0}, "budget_scale must be positive, got 0"),
        ({"cycles": 20_001}, "cycles must be <= 20000, got 20001"),
        ({"period": "1"}, "period must be a number s, got '1'"),
        ({"seed": -1}, "seed must be >= 0, got -1"),
        ({"monitor_horizon": float("inf")}, "monitor_horizon must be a finite number s, got inf"),
        ({"retry_period": None}, "retry_period must be a number s, got a NoneType"),
        ({"clearance_threshold": "a"}, "clearance_threshold must be a number m, got 'a'"),
    ],
)
def test_bad_settings_name_the_setting_and_its_unit(settings: dict, message: str) -> None:
    with pytest.raises(ProblemError, match="^" + re.escape(message) + "$"):
        RunSettings(**settings)


def test_a_one_step_monitor_horizon_watches_the_next_sample_only(road) -> None:
    k = 3
    world = World(road)
    for _ in range(k):
        world.step(road.ego.vehicle.rest())
    policy = _Policy(road.formula(), world, RunSettings(monitor_horizon=road.dt))
    centres = np.full((policy.n, 1, 2), 50.0)
    centres[k + 1, 0] = (0.0, 8.0)  # 8 m from the box: the nearest point in the window
    centres[k + 2, 0] = (0.0, 0.0)  # inside it, one sample too late to be watched
    policy._centres = centres
    bounds = np.tile([-1.0, 1.0, -1.0, 1.0], (1, policy.n, 1))
    assert policy._clearance(bounds) == (pytest.approx(7.0), 0, k + 1)


def test_retries_while_braking_get_the_cycle_and_the_result_records_its_world(tmp_path) -> None:
    scenario = _scenario(tmp_path, BOX, size=2.0, sensor_range=9.1)
    result = run(scenario, Scripted(scenario))
    retries = [e for e in result.events if e.trigger == RETRY]
    assert len(retries) > 5
    # one cycle of the whole 10 s task: each retry's duration and budget is that cycle
    assert all(e.cycle_duration_s == pytest.approx(10.0) for e in retries)
    assert all(e.budget_s == pytest.approx(10.0) for e in retries)
    world = World(scenario)
    assert result.world == world.describe()
    assert result.world_files == world.finish()


def test_the_time_left_for_an_urgent_replan_is_the_time_to_the_conflict_minus_the_stop(
    tmp_path,
) -> None:
    scenario = _scenario(tmp_path, BOX, size=2.0, sensor_range=60.0)  # the box seen at once
    world = World(scenario)
    k = 10
    for _ in range(k):  # accelerating at 2 m/s^2 towards 4 m/s: 2 m/s after 1 s
        world.step(np.array([4.0, 0.0]))
    assert world.inputs[-1][0] == pytest.approx(2.0)
    # braking at 3 m/s^2 (0.3 m/s per step): 6 steps still move (1.7 ... 0.2 m/s), the 7th
    # input is 0; the car stands after 6 samples, or 7 counting the sample of the zero input
    moving = int(np.ceil(2.0 / 0.3)) - 1
    policy = _Policy(scenario.formula(), world, RunSettings())
    n, h = policy.n, policy.horizon_steps
    far = np.tile([0.0, -50.0], (n, 1, 1))
    # a clearance event: a disc centre inside the box 25 samples ahead
    policy._centres = far.copy()
    policy._centres[k + 25, 0] = (20.0, 0.0)
    cause, left = policy.watch()
    assert cause.startswith("clearance") and cause.endswith(f"at {(k + 25) * 0.1:.1f} s")
    assert left in (25 - moving, 25 - moving - 1)
    # a robustness event: the plan drives through the box, newly perceived
    x = np.linspace(0.0, 40.0, n)
    trajectory = np.column_stack([x, 0 * x, 0 * x, np.full(n, 5.0), 0 * x])
    check = Verification(1.0, 0.0, 0.0, 0.05, trajectory)
    perception = world.perceive()
    policy._execute(
        trajectory[:, :3],
        trajectory[:, 3:],
        check,
        np.zeros_like(perception.bounds(n)),
        perception.signals(n),
        braking=False,
    )
    policy._centres = far  # no clearance event first
    cause, left = policy.watch()
    assert cause.startswith("robustness") and cause.endswith("on new perception")
    assert left in (h - moving, h - moving - 1)
