"""Past violations the ego did not cause (``RunSettings.excuse_standing``): a pedestrian who
brushes past the standing car inside the disc cover's margin (no contact) makes every later
plan's whole-task robustness negative; by default the loop excuses the samples where the ego
stood still, so the car drives on once the pedestrian has passed. Samples where the ego moved
are judged as they are."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_stl.errors import ProblemError
from mpc_stl.receding import (
    RunSettings,
    excuse_standing,
    run,
    standing_samples,
    whole_task_robustness,
)
from mpc_stl.results import summary
from mpc_stl.study import _outcome
from mpc_stl.table import result_block
from mpc_stl.world import true_signals
from scenarios.model import FAR_AWAY
from tests.roads import road
from tests.test_fallback import Scripted

# a 0.4 m pedestrian walking along y = 1.25 towards the car and past it: its box is 0.15 m
# from the car's side (no contact) but inside the disc cover's margin
PED = 'motion = "waypoints"\npoints = [[9.0, 1.25], [-15.0, 1.25]]\nspeeds = [3.0]'


@pytest.fixture
def brush(tmp_path):
    return road(
        tmp_path,
        name="brush",
        duration=10.0,
        cycles=2,
        sensor="range = 30.0",
        end=50.0,
        half_width=8.0,
        slot=10.0,
        goal=30.0,
        obstacles=f'[[obstacles]]\nid = "ped"\nlength = 0.4\nwidth = 0.4\n{PED}',
        spec="always[0,10](not in_ped) and eventually[0,10](x > 8)",
        via=[[20.0, 0.0], [30.0, 0.0]],
        arrival=9.5,
    )


def test_standing_samples_are_those_reached_without_moving():
    states = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0.1], [1, 0, 0.1]])
    assert standing_samples(states).tolist() == [False, True, False, True, False, True]
    assert standing_samples(states[:1]).tolist() == [False]  # sample 0 never


def test_excuse_moves_only_the_boxes_that_cover_the_standing_ego():
    """Sample 1: the ego stands and ``ped``'s box covers a disc centre: moved away. Sample 2:
    covered but the ego moved; sample 3: standing but clear. ``car``'s box never covers it (a
    parked neighbour a parking spec measures its gap to): unchanged everywhere."""
    centres = np.zeros((4, 1, 2))  # one disc at the origin
    ped = {"xlb": [-1, -1, -1, 5], "xub": [1, 1, 1, 6], "ylb": [-1, -1, -1, 5], "yub": [1, 1, 1, 6]}
    signals = {f"ped_{s}": np.array([*v, 9.0], float) for s, v in ped.items()}
    signals |= {f"car_{s}": np.full(5, 3.0 + (s[1] == "u")) for s in ("xlb", "xub", "ylb", "yub")}
    signals["light_red"] = np.ones(5)
    standing = np.array([False, True, False, True])
    out = excuse_standing(signals, ["ped", "car"], standing, centres)
    for s in ("xlb", "xub", "ylb", "yub"):
        expected = np.array([*ped[s], 9.0], float)
        expected[1] = FAR_AWAY
        assert out[f"ped_{s}"].tolist() == expected.tolist()
        assert signals[f"ped_{s}"][1] != FAR_AWAY  # the input is not modified
        assert np.array_equal(out[f"car_{s}"], signals[f"car_{s}"])
    assert out["light_red"] is signals["light_red"]
    assert excuse_standing(signals, ["ped"], np.zeros(4, bool), centres) is signals


def test_strict_history_stands_still_for_good_after_the_pedestrian_brushed_past(brush):
    result = run(brush, Scripted(brush), RunSettings(excuse_standing=False))
    assert not result.geometry.collision and not result.geometry.reached_goal
    assert np.ptp(result.trajectory[:, 0]) < 1e-9  # never moved
    after = [c for c in result.cycles if c.t_start > 5.0]  # the pedestrian is behind the car
    assert after and all(c.fallback == "brake" for c in after)
    assert result.spec_robustness_excused is None
    outcome = _outcome(result)  # a study's row: with the rule off, both values are the strict one
    assert outcome["spec_robustness_excused"] == outcome["spec_robustness"]
    assert outcome["success_excused"] == outcome["success"] is False


def test_excused_the_car_drives_on_and_the_strict_value_is_still_reported(brush):
    result = run(brush, Scripted(brush))
    geometry = result.geometry
    assert geometry.reached_goal and not geometry.collision and geometry.min_clearance_m > 0.1
    # the strict whole-task value keeps the pedestrian's pass inside the margin
    truth = true_signals(brush)
    strict = whole_task_robustness(brush.formula(), result.trajectory, truth, brush.dt, brush.ego)
    assert result.spec_robustness == pytest.approx(strict) and strict < 0
    standing = standing_samples(result.trajectory[:, :3])
    centres = brush.ego.vehicle.disc_centres(result.trajectory[:, :3])
    excused = excuse_standing(truth, ["ped"], standing, centres)
    value = whole_task_robustness(brush.formula(), result.trajectory, excused, brush.dt, brush.ego)
    assert result.spec_robustness_excused == pytest.approx(value) and value > 0
    # every sample inside the margin is one where the car stood still
    ped = np.stack([truth[f"ped_{s}"] for s in ("xlb", "xub", "ylb", "yub")], axis=-1)
    inside = np.any(
        (centres[..., 0] > ped[:, None, 0])
        & (centres[..., 0] < ped[:, None, 1])
        & (centres[..., 1] > ped[:, None, 2])
        & (centres[..., 1] < ped[:, None, 3]),
        axis=1,
    )
    assert inside.any() and np.all(standing[inside])
    assert summary(result)["result"]["spec_robustness_excused"] == pytest.approx(value)
    assert "standing excused" in result_block(result)
    outcome = _outcome(result)  # a study's row keeps both: strict success fails, excused passes
    assert outcome["success"] is False and outcome["success_excused"] is True
    assert outcome["spec_robustness_excused"] == pytest.approx(value)


def test_a_moving_ego_is_not_excused(brush):
    """Open loop the car drives at the pedestrian: the pass is its own, nothing is excused."""
    result = run(brush, Scripted(brush), RunSettings(mode="single"))
    assert result.spec_robustness < 0
    assert result.spec_robustness_excused == result.spec_robustness


def test_the_setting_is_checked():
    with pytest.raises(ProblemError, match="excuse_standing"):
        RunSettings(excuse_standing=1)
