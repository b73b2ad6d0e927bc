"""IR-SIM as a second world: export + load in IR-SIM for every built-in, the world file + spec
read back as the same scenario, agreement of the two worlds on the same inputs, the valet-a
closed loop in IR-SIM, the controller in a user's own IR-SIM loop, and the one-line errors."""

import sys
from pathlib import Path

import numpy as np
import pytest

import scenarios
from mpc_stl.errors import DependencyError, ScenarioError

pytest.importorskip("irsim")
pytest.importorskip("yaml")
pytest.importorskip("tomli_w")

from mpc_stl.cli import main
from mpc_stl.irsim import SUBSTEPS, load_irsim
from mpc_stl.irsim.export import export
from mpc_stl.irsim.scenario import load_world
from mpc_stl.irsim.world import IrsimWorld
from mpc_stl.pipeline import world_factory
from mpc_stl.planners import NLPPlanner, NLPSettings
from mpc_stl.receding import RunSettings, run, whole_task_robustness
from mpc_stl.references import fit_demonstrations
from mpc_stl.verify import check_trajectory
from mpc_stl.world import World

BICYCLE = str(Path(__file__).parents[1] / "docs" / "examples" / "valet-a-bicycle.toml")
SOURCES = [*scenarios.names(), BICYCLE]


def _wrapped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.array(a, dtype=float) - b
    d[..., 2] = (d[..., 2] + np.pi) % (2 * np.pi) - np.pi
    return np.abs(d)


@pytest.fixture(scope="module")
def irsim():
    return load_irsim()


@pytest.mark.parametrize("source", SOURCES)
def test_export_loads_in_irsim_and_reads_back_as_the_scenario(source, tmp_path, irsim):
    world, sidecar = export(source, tmp_path)
    assert world.suffix == ".yaml" and sidecar.suffix == ".toml"
    original = scenarios.load(source)
    env = irsim.make(str(world), display=False, disable_all_plot=True, log_level="ERROR")
    try:
        assert [o.name for o in env.obstacle_list] == [o.id for o in original.obstacles]
        assert env.step_time == pytest.approx(original.dt / SUBSTEPS)
        expected = {"unicycle": "diff", "bicycle": "acker"}[original.ego.vehicle.name]
        assert env.robot.kf.name == expected
        assert np.allclose(env.robot.state[:3, 0], original.ego.start)
        for obs, obj in zip(original.obstacles, env.obstacle_list, strict=True):
            assert np.allclose(_wrapped(obj.state[:3, 0], obs.poses(0.0)[0]), 0)
            assert obj.static == obs.is_static
    finally:
        env.end(0)
    back = load_world(world)  # the sidecar named in the world file
    times = original.times
    assert back.name == original.name and back.dt == original.dt
    assert back.ego.vehicle.describe() == original.ego.vehicle.describe()
    assert np.allclose(back.ego.vehicle.limits.rate_low, original.ego.vehicle.limits.rate_low)
    assert np.allclose(back.ego.start, original.ego.start)
    assert np.allclose(back.ego.goal, original.ego.goal)
    assert back.bounds.equals(original.bounds)
    assert all(back.regions[k].equals(v) for k, v in original.regions.items())
    assert back.spec_text == original.spec_text and back.definitions == original.definitions
    assert [lt.red for lt in back.lights] == [lt.red for lt in original.lights]
    for a, b in zip(original.obstacles, back.obstacles, strict=True):
        assert (a.id, a.length, a.width, a.known) == (b.id, b.length, b.width, b.known)
        assert np.abs(a.poses(times) - b.poses(times)).max() < 1e-9


@pytest.mark.parametrize("source", ["valet-a", "crosswalk", BICYCLE])
def test_same_inputs_same_trajectory_within_1cm_and_same_verdicts(source):
    """The agreement of the two worlds (docs/irsim.md has the numbers): the demonstrator's
    inputs, which turn, stop and collide, driven open loop through both."""
    scenario = scenarios.load(source)
    inputs = scenario.demonstrations(seed=0)[0][:-1, 3:]
    builtin, ir = World(scenario), IrsimWorld(scenario)
    for u in inputs:
        builtin.step(u)
        ir.step(u)
    gap = np.hypot(*(builtin.states[:, :2] - ir.states[:, :2]).T)
    assert gap.max() < 0.01, f"largest position gap {gap.max():.4f} m"
    assert np.abs(builtin.inputs - ir.inputs).max() == 0.0
    n = scenario.n_samples
    tracks_a, tracks_b = builtin.obstacle_tracks(n), ir.obstacle_tracks(n)
    assert max(_wrapped(tracks_a[k], tracks_b[k]).max() for k in tracks_a) < 1e-9
    assert ir.describe()["obstacle_gap_m"] < 1e-9
    formula = scenario.formula()
    verdicts = []
    for world in (builtin, ir):
        trajectory = world.trajectory()
        rho = whole_task_robustness(
            formula, trajectory, world.true_signals(n), scenario.dt, scenario.ego
        )
        report = check_trajectory(scenario, scenario.times, trajectory)
        verdicts.append((rho > 0, report.ok, report.collision, report.reached_goal, rho))
    assert verdicts[0][:4] == verdicts[1][:4]
    # space robustness is in metres and moves with the trajectories' gap (< 1 cm above; the
    # bicycle's demonstration: 2.3e-3 of a 0.62 cm position and 1.8e-3 rad heading gap)
    assert verdicts[0][4] == pytest.approx(verdicts[1][4], abs=1e-2)
    collided = ir.describe()["irsim_collision_times_s"]
    assert bool(collided) == verdicts[0][2]  # IR-SIM's own collision check agrees
    ir.finish()


@pytest.fixture(scope="module")
def valet_a_planner():
    scenario = scenarios.load("valet-a")
    model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
    return scenario, model


def test_valet_a_closed_loop_in_irsim_is_verified(valet_a_planner, tmp_path):
    from mpc_stl.results import write_run

    scenario, model = valet_a_planner
    result = run(
        scenario,
        NLPPlanner(scenario, model),
        RunSettings(timed=False),
        world_factory=world_factory("irsim"),
    )
    assert result.world["name"] == "irsim" and result.world["substeps"] == SUBSTEPS
    assert result.world["obstacle_gap_m"] < 1e-9
    assert result.world["irsim_collision_times_s"] == []
    assert result.geometry.ok and result.spec_satisfied
    assert all(c.fallback is None for c in result.cycles)
    files = {p.name for p in write_run(result, tmp_path / "run")}
    assert {"summary.json", "trajectory.csv", "obstacles.csv", "map.png"} <= files


def _controller_loop(valet_a_planner, tmp_path, irsim, cycles):
    """The user's loop of the controller's docstring over the first ``cycles`` planning steps."""
    from mpc_stl.irsim.controller import Controller

    _, model = valet_a_planner
    world, _ = export("valet-a", tmp_path)
    env = irsim.make(str(world), display=False, disable_all_plot=True, log_level="ERROR")
    imported = load_world(world)
    controller = Controller(
        imported,
        env,
        planner=NLPPlanner(imported, model, NLPSettings(screen_budget=4, solve_budget=1)),
        settings=RunSettings(timed=False),
    )
    steps = controller.env_steps * cycles // imported.cycles
    for _ in range(steps):
        env.step(controller.action())
    controller.action()  # observes the sample the last env.step reached
    assert np.allclose(controller.world.ego_state, env.robot.state[:3, 0])
    # the obstacles moved by IR-SIM's own dash behaviour follow the scenario's motion
    k = controller.world.k
    tracks = controller.world.obstacle_tracks(k + 1)
    for obs in imported.obstacles:
        assert _wrapped(tracks[obs.id], obs.poses(imported.times[: k + 1])).max() < 1e-6
    env.end(0)
    return imported, controller


def test_controller_in_a_users_own_irsim_loop(valet_a_planner, tmp_path, irsim):
    scenario, controller = _controller_loop(valet_a_planner, tmp_path, irsim, cycles=1)
    # the last action() recorded sample k, the start of cycle 2, and planned it
    assert [row["action"] for row in controller.log] == ["plan", "plan"]
    assert all(row["robustness"] > 0 for row in controller.log)
    k = scenario.n_samples // scenario.cycles
    assert controller.world.k == k and controller.world.states.shape == (k + 1, 3)
    assert np.all(controller.world.inputs[:, 0] >= 0)  # within the ego's bounds (v >= 0)


@pytest.mark.slow
def test_controller_drives_the_whole_task_verified(valet_a_planner, tmp_path, irsim):
    scenario, controller = _controller_loop(valet_a_planner, tmp_path, irsim, cycles=4)
    assert [row["action"] for row in controller.log] == ["plan"] * scenario.cycles
    trajectory = controller.world.trajectory()
    assert trajectory.shape == (scenario.n_samples, 5)
    assert check_trajectory(scenario, scenario.times, trajectory).ok


def test_render_records_irsims_own_view():
    scenario = scenarios.load("valet-a")
    world = IrsimWorld(scenario, render=True)
    for _ in range(3):
        world.step(np.array([2.0, 0.1]))
    files = world.finish()
    assert set(files) == {"irsim.png", "irsim.gif"}
    assert files["irsim.png"][:8] == b"\x89PNG\r\n\x1a\n" and files["irsim.gif"][:3] == b"GIF"


# ---------------------------------------------------------------------------- errors

SPEC_ONLY = """
[timing]
duration = 10.0
dt = 0.1
[sensor]
range = 30.0
[regions.slot]
kind = "slot"
box = { xmin = 8.0, xmax = 12.0, ymin = -2.0, ymax = 2.0 }
[ego]
goal_region = "slot"
accel = [-2.0, 2.0]
omega_rate = [-2.0, 2.0]
[spec]
formula = "eventually[0,10](inside_slot)"
[demonstrator]
starts = [{ x = 0.0, y = 0.0, heading_deg = 0.0 }]
via = [[5.0, 0.0]]
arrival_time = 9.0
"""

WORLD = """
world: {width: 20, height: 10, offset: [-5, -5], step_time: 0.1}
robot:
  - name: ego
    kinematics: {name: diff}
    shape: {name: rectangle, length: 4.2, width: 1.8}
    state: [0, 0, 0]
    goal: [10, 0, 0]
    vel_min: [0, -1]
    vel_max: [3, 1]
    sensors: [{name: lidar2d, range_max: 10}]
obstacle:
  - name: cone
    shape: {name: rectangle, length: 0.5, width: 0.5}
    state: [5, 3, 0]
"""


def _files(tmp_path, world=WORLD, spec=SPEC_ONLY):
    (tmp_path / "w.yaml").write_text(world)
    (tmp_path / "s.toml").write_text(spec)
    return tmp_path / "w.yaml", tmp_path / "s.toml"


def test_a_users_world_and_spec_load_as_a_scenario(tmp_path):
    scenario = load_world(*_files(tmp_path))
    assert scenario.name == "w" and scenario.ego.vehicle.name == "unicycle"
    assert scenario.obstacle("cone").is_static
    assert scenario.bounds.bounds == (-5.0, -5.0, 15.0, 5.0)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "{name: rectangle, length: 0.5, width: 0.5}",
            "{name: circle, radius: 0.3}",
            r"obstacle\[0\] 'cone': shape 'circle' is not supported",
        ),
        (
            "{name: rectangle, length: 0.5, width: 0.5}",
            "{name: linestring, vertices: [[0, 0], [1, 1]]}",
            r"obstacle\[0\] 'cone': shape 'linestring'",
        ),
        (
            "state: [5, 3, 0]",
            "state: [5, 3, 0]\n    sensors: [{name: lidar2d}]",
            r"obstacle\[0\] 'cone': sensors: not supported",
        ),
        (
            "state: [5, 3, 0]",
            "state: [5, 3, 0]\n    kinematics: {name: omni}\n    behavior: {name: rvo}",
            r"behavior 'rvo' is not supported",
        ),
        (
            "kinematics: {name: diff}",
            "kinematics: {name: omni}",
            r"robot\[0\] 'ego': kinematics 'omni' is not supported",
        ),
        (
            "step_time: 0.1}",
            "step_time: 0.1, obstacle_map: cave.png}",
            r"world.obstacle_map: grid-map obstacles",
        ),
        (
            "state: [0, 0, 0]",
            "state: [0, 0, zero]",
            r"robot\[0\] 'ego': state: expected a list of 3 finite numbers",
        ),
        ("    vel_max: [3, 1]\n", "    vel_max: [3, 1]\n  - name: second\n", r"exactly one robot"),
        ("offset: [-5, -5]", "offset: [-5]", r"world.offset: expected \[x, y\]"),
    ],
)
def test_unsupported_or_malformed_entries_are_one_line_naming_file_and_entry(
    tmp_path, old, new, message
):
    assert old in WORLD
    world, spec = _files(tmp_path, WORLD.replace(old, new, 1))
    with pytest.raises(ScenarioError, match=message) as err:
        load_world(world, spec)
    assert str(world) in str(err.value) and "\n" not in str(err.value)


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    world, spec = _files(tmp_path, WORLD.replace("state: [0, 0, 0]", "state: [0, 0, 0"))
    with pytest.raises(ScenarioError, match=r"w.yaml: YAML syntax error at line \d+") as err:
        load_world(world, spec)
    assert "\n" not in str(err.value)


def test_spec_file_errors_name_the_key(tmp_path):
    world, spec = _files(tmp_path, spec=SPEC_ONLY.replace("[timing]", "[timing]\nextra = 1"))
    with pytest.raises(ScenarioError, match=r"timing.extra: unknown key"):
        load_world(world, spec)
    world, spec = _files(tmp_path, spec=SPEC_ONLY + "\n[obstacles.ghost]\nknown = true\n")
    with pytest.raises(ScenarioError, match=r"obstacles.ghost: no obstacle of that name"):
        load_world(world, spec)
    world, spec = _files(tmp_path, spec=SPEC_ONLY.replace("[ego]", "[ego]\nv = [0.0, 2.0]"))
    with pytest.raises(ScenarioError, match=r"s.toml: ego.v: the world file sets it"):
        load_world(world, spec)


def test_cli_export_and_missing_extra(tmp_path, monkeypatch, capsys):
    assert (
        main(["scenarios", "export", "valet-b", "--format", "irsim", "--out", str(tmp_path)]) == 0
    )
    assert (tmp_path / "valet-b.yaml").is_file() and (tmp_path / "valet-b.toml").is_file()
    monkeypatch.setitem(sys.modules, "irsim", None)  # as if ir-sim were not installed
    with pytest.raises(DependencyError, match=r"pip install"):
        world_factory("irsim")
    capsys.readouterr()
    assert main(["run", "valet-a", "--world", "irsim", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert 'pip install "mpc-stl[irsim]"' in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--spec", "s.toml"], "--spec goes with an IR-SIM world file"),
        (["--render"], "render draws IR-SIM's own view: it needs world 'irsim'"),
    ],
)
def test_cli_run_option_errors_exit_2(argv, message, tmp_path, capsys):
    assert main(["run", "valet-a", *argv, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_cli_run_of_an_unsupported_world_exits_2_naming_the_entry(tmp_path, capsys):
    bad = WORLD.replace("{name: rectangle, length: 0.5, width: 0.5}", "{name: circle, radius: 1}")
    world, spec = _files(tmp_path, bad)
    assert main(["run", str(world), "--spec", str(spec), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert f"{world}: obstacle[0] 'cone': shape 'circle' is not supported" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "r").exists()
