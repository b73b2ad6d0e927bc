"""The goal fields of the geometric report as ``summary.json`` and the run table show them
(docs/scenarios.md): written for the gaps a mutation run of ``mpc_stl/verify.py`` found
(docs/testing.md)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import scenarios
from mpc_stl.verify import check_trajectory


def test_the_goal_fields_say_which_condition_failed() -> None:
    sc = scenarios.load("valet-a")
    sc = replace(sc, ego=replace(sc.ego, heading_tolerance=np.radians(5)))
    parked = np.tile(np.concatenate([sc.ego.goal, [0.0, 0.0]]), (sc.n_samples, 1))
    report = check_trajectory(sc, sc.times, parked)
    data = report.to_dict()
    assert report.goal_verdict(sc.ego.heading_tolerance, "slot") == "yes"
    assert data["goal_covered"] is True and data["goal_heading_error_deg"] == 0.0
    parked[-1, 2] += np.radians(8)  # still inside the slot, heading 8 deg off
    data = check_trajectory(sc, sc.times, parked).to_dict()
    assert data["goal_covered"] is True and not data["reached_goal"]
    assert data["goal_heading_error_deg"] == pytest.approx(8.0)
    parked[-1, :3] = sc.ego.start
    parked[-1, 2] = sc.ego.goal[2] + np.radians(8)  # outside the slot and turned
    report = check_trajectory(sc, sc.times, parked)
    assert report.to_dict()["goal_covered"] is False
    verdict = report.goal_verdict(np.radians(5), "slot")
    assert verdict == "no (footprint not inside 'slot'; heading off by 8.0 deg > 5.0 deg tolerance)"
