"""Geometric verification (shapely) and its agreement with the STL robustness (space)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import scenarios
from mpc_stl.errors import SignalError
from mpc_stl.stl import parse
from mpc_stl.stl import robustness as stl_robustness
from mpc_stl.verify import check_trajectory
from mpc_stl.world import ego_signals, true_signals


def _parked_trajectory(sc, n):
    """The ego standing at its goal pose for n samples."""
    return np.tile(np.concatenate([sc.ego.goal, [0.0, 0.0]]), (n, 1))


def test_standing_at_the_goal_is_clean():
    sc = scenarios.load("valet-a")
    rep = check_trajectory(sc, sc.times, _parked_trajectory(sc, sc.n_samples))
    assert rep.reached_goal and not rep.collision and rep.ok
    assert rep.min_clearance_m > 1.0 and rep.forbidden_entries == {"opposite_lane": []}
    assert rep.times.size == 4 * (sc.n_samples - 1) + 1


@pytest.mark.parametrize(
    ("shift", "heading_deg", "reached"),
    [
        ((0.0, 0.0), 3.0, True),  # inside, heading within the 15 deg tolerance
        ((0.0, 0.0), 180.0, False),  # inside, facing the wrong way
        ((1.8, 0.0), 0.0, True),  # front bumper at 40.0, the slot ends at 40.1
        ((2.0, 0.0), 0.0, False),  # 0.1 m out of the slot: overlapping is not parked
        ((0.0, 1.5), 0.0, False),  # half in the aisle
    ],
)
def test_reaching_the_goal_means_the_footprint_inside_the_slot(shift, heading_deg, reached):
    sc = scenarios.load("valet-a")
    traj = _parked_trajectory(sc, sc.n_samples)
    traj[:, :2] += shift
    traj[:, 2] = np.radians(heading_deg)
    assert check_trajectory(sc, sc.times, traj).reached_goal is reached


def test_the_final_sample_decides_the_goal():
    sc = scenarios.load("valet-a")
    traj = _parked_trajectory(sc, sc.n_samples)
    traj[:-1, 0] -= 10.0  # in the aisle until the last sample
    arrived = check_trajectory(sc, sc.times, traj)
    assert arrived.reached_goal and arrived.times[-1] == sc.times[-1]
    traj = _parked_trajectory(sc, sc.n_samples)
    traj[-1, 2] = np.radians(90.0)  # parked, then turned in place at the last sample
    assert not check_trajectory(sc, sc.times, traj).reached_goal
    traj[-1, 2] = np.pi  # still inside the slot, but facing the wrong way at the end
    assert not check_trajectory(sc, sc.times, traj).reached_goal


def test_heading_error_is_measured_against_the_goal_heading():
    """Goal heading 0.1 rad with a 0.15 rad tolerance; the speed column plays no part."""
    sc = scenarios.load("valet-a")
    goal = np.array([36.1, 1.25, 0.1])
    sc = replace(sc, ego=replace(sc.ego, goal=goal, heading_tolerance=0.15))
    traj = _parked_trajectory(sc, sc.n_samples)
    traj[:, 3] = 1.0
    assert check_trajectory(sc, sc.times, traj).reached_goal
    traj[:, 2] = 0.1 + 2 * np.pi  # a full turn is no error
    assert check_trajectory(sc, sc.times, traj).reached_goal
    traj[:, 2] = -0.05  # an error of exactly the tolerance is accepted
    boundary = abs(np.angle(np.exp(1j * (-0.05 - 0.1))))
    sc = replace(sc, ego=replace(sc.ego, heading_tolerance=boundary))
    assert check_trajectory(sc, sc.times, traj).reached_goal
    traj[:, 2] -= 1e-6
    assert not check_trajectory(sc, sc.times, traj).reached_goal


def test_report_without_collision_and_without_obstacles():
    sc = scenarios.load("valet-a")
    rep = check_trajectory(sc, sc.times[:2], _parked_trajectory(sc, 2))  # two samples suffice
    assert rep.collision_time is None and rep.collision_obstacle is None
    data = rep.to_dict()
    assert data["ok"] and data["reached_goal"] and not data["collision"]
    assert data["collision_time"] is None and data["collision_obstacle"] is None
    assert data["min_clearance_m"] == rep.min_clearance_m
    assert data["min_clearance_per_obstacle_m"] == {
        k: float(v.min()) for k, v in rep.clearance.items()
    }
    assert set(data["min_clearance_per_obstacle_m"]) == {o.id for o in sc.obstacles}
    assert data["forbidden_entries"] == {"opposite_lane": []} and data["red_entries"] == {}
    empty = check_trajectory(
        replace(sc, obstacles=()), sc.times, _parked_trajectory(sc, sc.n_samples)
    )
    assert empty.min_clearance_m == np.inf and not empty.collision and empty.ok


def test_only_poses_are_checked():
    """Columns after x, y, theta (speed, turn rate) are not the geometry's business."""
    sc = scenarios.load("valet-a")
    traj = _parked_trajectory(sc, sc.n_samples)
    traj[:, 3:] = np.nan
    assert check_trajectory(sc, sc.times, traj).ok


def test_collision_time_obstacle_and_clearance():
    sc = scenarios.load("valet-a")
    # stand in the crossing car's path at x = 20: it comes up from y = -14 at 2.5 m/s
    traj = np.tile([20.0, 4.25, 0.0, 0.0, 0.0], (sc.n_samples, 1))
    rep = check_trajectory(sc, sc.times, traj)
    assert rep.collision and rep.collision_obstacle == "crossing"
    # first contact: car front (y + 2.1) reaches the ego side (4.25 - 0.9) -> y = 1.25
    assert rep.collision_time == pytest.approx((1.25 + 14.0) / 2.5, abs=0.03)
    assert rep.min_clearance_m == 0.0 and rep.collides_with("crossing")
    assert not rep.collides_with("van") and not rep.reached_goal and not rep.ok
    # clearance before contact is the gap between the footprints
    i = np.searchsorted(rep.times, 1.0)
    assert rep.clearance["crossing"][i] == pytest.approx((4.25 - 0.9) - (-11.5 + 2.1), abs=1e-9)


def test_region_entries_and_red_light_intervals():
    sc = scenarios.load("valet-b")
    n = sc.n_samples
    traj = np.tile([22.0, 4.25, 0.0, 0.0, 0.0], (n, 1))  # inside the junction the whole time
    traj[:, 1] = np.where(sc.times >= 10.0, 7.75, 4.25)  # jumps into the opposite lane at 10 s
    rep = check_trajectory(sc, sc.times, traj, substeps=1)
    assert rep.red_entries["light"] == [(0.0, pytest.approx(3.9))]
    assert rep.forbidden_entries["opposite_lane"][0][0] == pytest.approx(10.0)


def test_bad_input():
    sc = scenarios.load("valet-a")
    with pytest.raises(SignalError, match="needs times"):
        check_trajectory(sc, sc.times, np.zeros((3, 3)))
    with pytest.raises(SignalError, match="increasing"):
        check_trajectory(sc, np.zeros(4), np.zeros((4, 3)))
    with pytest.raises(SignalError, match="needs times"):
        check_trajectory(sc, sc.times[:, None], _parked_trajectory(sc, sc.n_samples))
    with pytest.raises(SignalError, match="increasing"):
        check_trajectory(sc, sc.times[:1], _parked_trajectory(sc, 1))
    with pytest.raises(SignalError, match="substeps must be >= 1"):
        check_trajectory(sc, sc.times, _parked_trajectory(sc, sc.n_samples), substeps=0)


def _warped(demo, rng, dt):
    """A demonstration replayed with a random delay, time scale and offset (still drivable)."""
    n = demo.shape[0]
    t = np.arange(n) * dt
    scale, delay = rng.uniform(0.75, 1.35), rng.uniform(-2.0, 4.0)
    tau = np.clip((t - delay) * scale, 0.0, t[-1])
    out = np.column_stack([np.interp(tau, t, demo[:, i]) for i in range(5)])
    out[:, 2] = np.interp(tau, t, np.unwrap(demo[:, 2]))
    out[:, 0] += rng.uniform(-1.0, 1.0)
    out[:, 1] += rng.uniform(-0.8, 0.8)
    return out


def _checks(sc):
    """(name, formula, geometric violation) pairs, one per sub-property and the whole spec."""
    d = sc.definitions
    out = [
        (f"avoid {o.id}", parse(f"always(not in_{o.id})", d), lambda r, i=o.id: r.collides_with(i))
        for o in sc.obstacles
    ]
    out += [
        (
            f"out of {n}",
            parse(f"always(not in_{n})", d),
            lambda r, n=n: bool(r.forbidden_entries[n]),
        )
        for n, k in sc.region_kinds.items()
        if k == "forbidden"
    ]
    out += [
        (
            f"red {lt.id}",
            parse(f"always(({lt.id}_red > 0.5) implies (not in_{lt.region}))", d),
            lambda r, i=lt.id: bool(r.red_entries[i]),
        )
        for lt in sc.lights
    ]
    out.append(("spec", sc.formula(), lambda r: r.collision or any(r.forbidden_entries.values())))
    return out


@pytest.mark.parametrize("name", scenarios.names())
def test_positive_robustness_implies_geometric_safety(name):
    """>= 200 perturbed demonstrations (some on randomized variants): robustness > 0 of each
    sub-property implies the geometric check finds no violation of it. Reverse gaps (geometry
    fine but robustness <= 0, the price of the conservative inflation) are printed."""
    base = scenarios.load(name)
    rng = np.random.default_rng(7)
    demos = [d for seed in range(5) for d in base.demonstrations(seed=seed)]
    tallies: dict[str, list[int]] = {}
    checks = _checks(base)  # variants share the definitions text
    for trial in range(200):
        sc = base if trial % 2 == 0 else base.variant(trial)
        signals = true_signals(sc)
        traj = _warped(demos[trial % len(demos)], rng, sc.dt)
        sig = {**signals, **ego_signals(traj, sc.ego)}
        report = check_trajectory(sc, sc.times, traj)
        for label, formula, violated in checks:
            rob = stl_robustness(formula, sig, sc.dt)
            bad = violated(report)
            assert not (rob > 0 and bad), (
                f"{name} trial {trial}: {label} robustness {rob} > 0 but geometry violated"
            )
            tally = tallies.setdefault(
                label, [0, 0, 0]
            )  # positive, negative-but-safe, negative-and-violated
            tally[0 if rob > 0 else (1 if not bad else 2)] += 1
    print(f"\n{name}: per property [robust>0, robust<=0 but geometrically safe (gap), violated]")
    for label, tally in tallies.items():
        print(f"  {label:<22} {tally}")
    positives = {label: t[0] for label, t in tallies.items()}
    assert sum(positives.values()) > 200 * len(tallies) // 2  # the implication is exercised a lot
    moving = [o.id for o in base.obstacles if not o.is_static]
    assert all(tallies[f"avoid {m}"][0] >= 20 for m in moving)
    assert any(tallies[f"avoid {m}"][2] >= 10 for m in moving)  # collisions happen too
