"""The closed loop in IR-SIM (``mpc-stl run --world irsim``): IR-SIM integrates the ego with the
planner's commands and the obstacles, and the sensor reads IR-SIM's object states.

The world file is the export of the scenario (``mpc_stl.irsim.export``). Every control step
``dt`` is ``substeps`` IR-SIM steps with the ego's command held (IR-SIM integrates with forward
Euler; docs/irsim.md has the measured gap to the vehicle model's RK4 step). Each moving obstacle
is an ``omni_angular`` object commanded, every IR-SIM step, with the velocity that takes it to
the scenario's motion at the end of that step, so IR-SIM's obstacles follow the stop-and-go,
start times and per-segment speeds that IR-SIM's ``dash`` cannot express; the gap between
IR-SIM's obstacle poses and the scenario's motion is measured every sample and reported
(``describe()``), as are the samples at which IR-SIM's own collision check flags the ego.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpc_stl.atomic import write_text
from mpc_stl.errors import SignalError
from mpc_stl.irsim import EGO, SUBSTEPS, require
from mpc_stl.irsim.export import world_file
from mpc_stl.world import World
from scenarios.model import Scenario

if TYPE_CHECKING:
    from irsim.env import EnvBase


def _wrap(angle: np.ndarray | float) -> np.ndarray:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


class EnvView(World):
    """The world interface over an IR-SIM environment someone else steps: the ego's state and
    the obstacles' poses and velocities are read from IR-SIM's objects (the ego is the robot
    named ``ego``, else IR-SIM's first robot; obstacles by their scenario ids). ``step(u)``
    records one sample after ``dt`` of IR-SIM time has passed (the caller stepped the env)."""

    def __init__(self, scenario: Scenario, env: EnvBase, *, seed: int | None = None) -> None:
        self._env = env
        self._ego_object = env.get_object_by_name(EGO) or env.robot
        self._objects = []
        for obs in scenario.obstacles:
            obj = env.get_object_by_name(obs.id)
            if obj is None:
                raise SignalError(f"the IR-SIM world has no obstacle named {obs.id!r}")
            self._objects.append(obj)
        self._moving = [j for j, o in enumerate(scenario.obstacles) if not o.is_static]
        self._tracks: list[np.ndarray] = []
        self._read()
        super().__init__(scenario, seed=seed)
        self._state = self._ego_object.state[:3, 0].astype(float)
        self._states = [self._state.copy()]

    def _read(self) -> None:
        """Record IR-SIM's obstacle poses and world-frame velocities now."""
        poses = np.array([obj.state[:3, 0] for obj in self._objects]).reshape(-1, 3)
        velocity = np.zeros((len(self._objects), 2))
        for j in self._moving:
            obj = self._objects[j]
            velocity[j] = obj.kf.velocity_to_xy(obj.state, obj.velocity)[:, 0]
        self._now = (poses, velocity)
        self._tracks.append(poses.copy())

    def _truth(self) -> tuple[np.ndarray, np.ndarray]:
        return self._now

    def _advance(self, u: np.ndarray) -> np.ndarray:
        self._read()
        return self._ego_object.state[:3, 0].copy()

    def obstacle_tracks(self, n_samples: int) -> dict[str, np.ndarray]:
        """IR-SIM's obstacle poses ``(n_samples, 3)`` by id, as simulated."""
        n = int(n_samples)
        if n > len(self._tracks):
            raise SignalError(f"IR-SIM simulated {len(self._tracks)} samples, not {n}")
        tracks = np.array(self._tracks[:n]).reshape(n, -1, 3)
        return {o.id: tracks[:, j] for j, o in enumerate(self.scenario.obstacles)}


class IrsimWorld(EnvView):
    """The closed loop's world stepped by IR-SIM (module docstring).

    ``render``: draw IR-SIM's own view of the run (one frame per ``dt``, off screen) and hand
    its animation and last frame to the run's files; ``False`` (the default) runs headless
    without a figure.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        seed: int | None = None,
        substeps: int = SUBSTEPS,
        render: bool = False,
    ) -> None:
        irsim = require("irsim", "--world irsim")
        yaml = require("yaml", "--world irsim")
        self._folder = tempfile.TemporaryDirectory(prefix="mpc-stl-irsim-")
        folder = Path(self._folder.name)
        path = folder / f"{scenario.name}.yaml"
        write_text(path, yaml.safe_dump(world_file(scenario, "", substeps), sort_keys=False))
        self._render = bool(render)
        env = irsim.make(
            str(path),
            display=False,
            disable_all_plot=not self._render,
            save_ani=self._render,
            log_level="ERROR",
        )
        if self._render:
            paths = env.path_param
            paths.ani_buffer_path = str(folder / "frames")
            paths.ani_path = paths.fig_path = str(folder)
        self._version = irsim.__version__
        self._substeps = int(substeps)
        self._gap = 0.0
        self._collisions: list[int] = []
        super().__init__(scenario, env, seed=seed)
        if self._render:
            self._env.render()

    def _advance(self, u: np.ndarray) -> np.ndarray:
        k, n = self._k, self._substeps
        self._reserve(k + 1)
        start, end = self._true[:, k], self._true[:, k + 1]  # the scenario's motion
        h = self._env.step_time
        command = np.asarray(u, dtype=float).reshape(-1, 1)
        collided = False
        for j in range(1, n + 1):
            actions = {EGO: command}
            for i in self._moving:
                obj = self._objects[i]
                now = obj.state[:3, 0]
                goal = start[i] + j / n * np.append(
                    end[i, :2] - start[i, :2], _wrap(end[i, 2] - start[i, 2])
                )
                vx, vy = (goal[:2] - now[:2]) / h
                c, s = np.cos(now[2]), np.sin(now[2])
                turn = float(_wrap(goal[2] - now[2])) / h
                actions[obj.name] = np.array([[c * vx + s * vy], [-s * vx + c * vy], [turn]])
            self._env.step(actions)
            collided |= bool(self._ego_object.collision_flag)
        state = super()._advance(u)
        if collided:
            self._collisions.append(k + 1)
        if len(self._objects):
            gap = np.hypot(*(self._now[0][:, :2] - end[:, :2]).T).max()
            self._gap = max(self._gap, float(gap))
        if self._render:
            self._env.render()
        return state

    def describe(self) -> dict:
        dt = self.scenario.dt
        return {
            "name": "irsim",
            "irsim_version": self._version,
            "substeps": self._substeps,
            "step_time_s": self._env.step_time,
            "obstacle_gap_m": self._gap,
            "irsim_collision_times_s": [k * dt for k in self._collisions],
        }

    def finish(self) -> dict[str, bytes]:
        """End IR-SIM; with ``render``, its animation and last frame (``irsim.gif``,
        ``irsim.png``) as written by IR-SIM."""
        files: dict[str, bytes] = {}
        folder = Path(self._folder.name)
        if self._render:
            self._env.save_figure("irsim.png")
        with warnings.catch_warnings():  # IR-SIM's GIF writer calls a deprecated imageio API
            warnings.simplefilter("ignore", DeprecationWarning)
            self._env.end(0, ani_name="irsim")
        for name in ("irsim.png", "irsim.gif"):
            if self._render and (folder / name).is_file():
                files[name] = (folder / name).read_bytes()
        self._folder.cleanup()
        return files
