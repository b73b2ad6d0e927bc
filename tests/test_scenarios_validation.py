"""Malformed scenario files: one ScenarioError each, naming the file and the key or line."""

from __future__ import annotations

import re

import pytest

import scenarios
from mpc_stl.cli import main
from mpc_stl.errors import ScenarioError

BASE_A = scenarios.load("valet-a").path.read_text()
BASE_B = scenarios.load("valet-b").path.read_text()

# (case id, base text, old text, new text, expected message fragment)
CASES = [
    (
        "toml-syntax",
        BASE_A,
        "cycles = 4",
        "cycles = = 4",
        "TOML syntax error: Invalid value (at line 9",
    ),
    ("missing-key", BASE_A, "dt = 0.1         # s\n", "", "timing.dt: missing required key"),
    (
        "unknown-key",
        BASE_A,
        "range = 30.0",
        "range = 30.0\nrnage = 3.0",
        "sensor.rnage: unknown key (did you mean 'range'?)",
    ),
    (
        "wrong-type",
        BASE_A,
        "cycles = 4",
        'cycles = "four"',
        "timing.cycles: expected an integer, got str 'four'",
    ),
    (
        "units-string",
        BASE_A,
        "duration = 20.0",
        'duration = "20 s"',
        "timing.duration: expected a number in s, got the string '20 s'",
    ),
    (
        "negative-size",
        BASE_A,
        "length = 5.5",
        "length = -5.5",
        "obstacles[0].length: must be positive, got -5.5 m",
    ),
    (
        "dt-not-dividing",
        BASE_A,
        "dt = 0.1 ",
        "dt = 0.3 ",
        "timing.dt: dt = 0.3 s does not divide duration = 20 s into whole steps",
    ),
    (
        "cycles-not-dividing",
        BASE_A,
        "cycles = 4",
        "cycles = 3",
        "timing.cycles: 3 cycles do not split 200 steps evenly",
    ),
    (
        "start-in-obstacle",
        BASE_A,
        "start = { x = 2.0, y = 4.25,",
        "start = { x = 10.0, y = 2.0,",
        "ego.start: the ego footprint at the start overlaps obstacle 'van' at t = 0",
    ),
    (
        "goal-outside-map",
        BASE_A,
        "goal = { x = 36.1,",
        "goal = { x = 70.0,",
        "ego.goal: (70, 1.25) lies outside map.bounds",
    ),
    (
        "duplicate-id",
        BASE_A,
        'id = "car_front"',
        'id = "car_rear"',
        "obstacles: id 'car_rear' is used twice (also in obstacles)",
    ),
    (
        "unknown-signal",
        BASE_A,
        'formula = "always[0,20](avoid_obstacles)',
        'formula = "always(x < ghost_xlb) and always[0,20](avoid_obstacles)',
        "spec.formula: reads unknown signal(s) ghost_xlb; known signals: x, y, theta, v, omega, "
        "x_disc0, y_disc0, x_disc1, y_disc1, x_disc2, y_disc2, van_xlb",
    ),
    (
        "spec-syntax",
        BASE_A,
        'eventually[16,20](always(phi_safe))"',
        'eventually[16,20](always(phi_safe)"',
        "spec.formula: line 1, column",
    ),
    (
        "region-kind",
        BASE_A,
        'kind = "forbidden"',
        'kind = "forbiden"',
        "regions.opposite_lane.kind: unknown region kind 'forbiden'; known: lane, forbidden",
    ),
    (
        "motion-kind",
        BASE_A,
        'motion = "constant_velocity"',
        'motion = "teleport"',
        "obstacles[2].motion: unknown motion 'teleport'; known: static, constant_velocity, waypoints",
    ),
    ("bad-id", BASE_A, 'id = "van"', 'id = "van-1"', "obstacles[0].id: 'van-1' is not a valid id"),
    (
        "redefine-auto",
        BASE_A,
        'rules = "not in_opposite_lane"',
        'rules = "not in_opposite_lane"\nin_van = "x > 0"',
        "spec.definitions.in_van: this name is defined automatically",
    ),
    (
        "light-region",
        BASE_B,
        'region = "junction"',
        'region = "junctoin"',
        "lights[0].region: unknown region 'junctoin'; known: parking_lane",
    ),
    (
        "heading-unit-key",
        BASE_A,
        "heading_tolerance_deg = 15.0",
        "heading_tolerance = 0.26",
        "ego.heading_tolerance: unknown key (did you mean 'heading_tolerance_deg'?)",
    ),
    (
        "speed-range",
        BASE_A,
        "v = [0.0, 4.0]",
        "v = [1.0, 4.0]",
        "ego.v: the range must contain 0 (the ego starts at rest)",
    ),
    (
        "known-type",
        BASE_A,
        'motion = "static"',
        'motion = "static"\nknown = "yes"',
        "obstacles[0].known: expected true or false (is the obstacle on the map?), got str 'yes'",
    ),
    (
        "discs-type",
        BASE_A,
        "heading_tolerance_deg = 15.0",
        "heading_tolerance_deg = 15.0\ndiscs = 2.5",
        "ego.discs: expected an integer, got float 2.5",
    ),
    (
        "discs-zero",
        BASE_A,
        "heading_tolerance_deg = 15.0",
        "heading_tolerance_deg = 15.0\ndiscs = 0",
        "ego.discs: must be >= 1, got 0",
    ),
    (
        "spec-reads-missing-disc",
        BASE_A,
        "heading_tolerance_deg = 15.0",
        "heading_tolerance_deg = 15.0\ndiscs = 2",
        "reads unknown signal(s) x_disc2",
    ),
    (
        "randomize-unknown",
        BASE_A,
        "[randomize.obstacles.oncoming]",
        "[randomize.obstacles.oncomming]",
        "randomize.obstacles.oncomming: unknown obstacle id 'oncomming'",
    ),
]


def _write(tmp_path, text, old, new):
    assert old in text, old
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("case", "base", "old", "new", "message"), CASES, ids=[c[0] for c in CASES]
)
def test_malformed_file_gives_one_precise_error(tmp_path, case, base, old, new, message):
    path = _write(tmp_path, base, old, new)
    with pytest.raises(ScenarioError) as info:
        scenarios.load(path)
    text = str(info.value)
    assert text.startswith(f"{path}: "), text
    assert message in text, text


def test_missing_file_lists_builtins():
    with pytest.raises(
        ScenarioError, match=re.escape("no such scenario file or built-in name (built-in: ")
    ):
        scenarios.load("no-such-scenario")


def test_cli_bad_file_exits_2_with_one_line(tmp_path, capsys):
    path = _write(tmp_path, BASE_A, "length = 5.5", "length = -5.5")
    assert main(["scenarios", "show", str(path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "must be positive" in err
    assert not list(tmp_path.glob("*.png"))


def test_cli_lists_builtins(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == scenarios.names()


@pytest.mark.parametrize("name", scenarios.names())
def test_cli_show_writes_the_figure(tmp_path, capsys, name):
    assert main(["scenarios", "show", name, "--out", str(tmp_path / "figs")]) == 0
    figure = tmp_path / "figs" / f"scenario_{name}.png"
    assert figure.stat().st_size > 10_000
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert name in out and "spec robustness with true signals" in out
