"""The planner in a user's own IR-SIM loop (docs/irsim.md):

    env = irsim.make("valet-a.yaml")                  # a world from 'mpc-stl scenarios export'
    scenario = load_world("valet-a.yaml")              # or any IR-SIM world + spec file
    controller = Controller(scenario, env)
    for _ in range(controller.env_steps):
        env.step(controller.action())

``action()`` is the ego's command for the next ``env.step``: the controller observes IR-SIM's
objects once per ``dt`` (``env.step_time`` must divide ``dt``), plans at the scenario's cycle
boundaries with what it perceived, checks each plan as the receding loop does (the rollout of
its inputs and the exact whole-task robustness above ``RunSettings.accept_threshold``,
``mpc_stl.receding.verify``) and drives a verified plan; otherwise it brakes as fast as the
limits allow. (``mpc-stl run --world irsim`` runs the full loop, which may also keep a
still-valid previous plan.) ``log`` records each planning step.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.irsim.world import EnvView
from mpc_stl.pipeline import learn_planner
from mpc_stl.planners.base import Planner, PlanRequest
from mpc_stl.receding import RunSettings, _boundaries, verify
from scenarios.model import Scenario

if TYPE_CHECKING:
    from irsim.env import EnvBase


class Controller:
    """Plans for the ego of ``env`` (an IR-SIM environment of ``scenario``); see the module.

    ``planner``: a registered name (learned here from the scenario's demonstrations, with
    ``solver`` and ``overrides`` as ``--set``) or a planner already built for the scenario.
    """

    def __init__(
        self,
        scenario: Scenario,
        env: EnvBase,
        *,
        planner: str | Planner = "nlp",
        solver: str = "ipopt",
        settings: RunSettings | None = None,
        overrides: Mapping[str, str] | None = None,
    ) -> None:
        self.scenario = scenario
        self.settings = settings or RunSettings()
        if self.settings.mode != "cycles":
            raise ProblemError("the IR-SIM controller plans in cycles mode")
        ratio = scenario.dt / env.step_time
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ProblemError(
                f"IR-SIM's step_time {env.step_time:g} s must divide the scenario's dt = "
                f"{scenario.dt:g} s"
            )
        self.substeps = round(ratio)
        if isinstance(planner, str):
            self.planner, _ = learn_planner(
                scenario,
                planner=planner,
                solver=solver,
                settings=self.settings,
                overrides=overrides,
            )
        else:  # a planner already built for this scenario
            self.planner = planner
        self._view = EnvView(scenario, env, seed=self.settings.seed)
        self._n_steps = scenario.n_samples - 1
        cycles = self.settings.cycles or scenario.cycles
        self._edges = set(_boundaries(self._n_steps, "cycles", cycles, 1)[:-1])
        self._formula = scenario.formula()
        self._vehicle = scenario.ego.vehicle
        self._count = 0
        self._u = self._vehicle.rest()
        self._inputs = np.zeros((0, self._vehicle.nu))
        self.log: list[dict] = []

    @property
    def env_steps(self) -> int:
        """IR-SIM steps of the whole task."""
        return self._n_steps * self.substeps

    @property
    def world(self) -> EnvView:
        """What the controller observed: ``states``, ``inputs``, ``trajectory()``, ``perceive()``."""
        return self._view

    def action(self) -> np.ndarray:
        """The ego's IR-SIM action ``(2, 1)`` for the next ``env.step`` (call once before each)."""
        view = self._view
        if self._count % self.substeps == 0:
            if self._count:
                view.step(self._u)  # dt of IR-SIM time has passed: record the sample
            k = view.k
            if k >= self._n_steps:
                self._u = self._vehicle.limit(self._vehicle.brake_target(self._u), self._u)
            else:
                if k in self._edges:
                    self._plan(k)
                self._u = self._vehicle.limit(self._inputs[k], self._u)
        self._count += 1
        return self._u.reshape(-1, 1).copy()

    def _plan(self, k: int) -> None:
        view, n = self._view, self.scenario.n_samples
        later = sorted(e for e in self._edges if e > k)
        budget = ((later[0] if later else self._n_steps) - k) * self.scenario.dt
        signals = view.perceive().signals(n)
        request = PlanRequest(
            k, view.states, view.inputs, signals, budget_s=budget if self.settings.timed else None
        )
        plan = self.planner.plan(request)
        check = verify(self._formula, view, plan.x, plan.u, signals, self.settings)
        if check.verified:
            self._inputs = np.asarray(plan.u, dtype=float)
        else:
            braking = self._vehicle.brake(request.u_prev, self._n_steps - k)
            self._inputs = np.vstack([view.inputs, braking])
        self.log.append(
            {
                "t": k * self.scenario.dt,
                "solver_status": plan.status,
                "verified": check.verified,
                "robustness": check.robustness,
                "action": "plan" if check.verified else f"brake ({check.reason()})",
            }
        )
