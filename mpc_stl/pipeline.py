"""The whole data flow in one call: scenario -> demonstrations -> HSMM -> planner -> run."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Mapping

from mpc_stl.errors import ProblemError
from mpc_stl.planners import configuration, planner_entry
from mpc_stl.planners.base import Planner
from mpc_stl.problem.backends import check_solver
from mpc_stl.receding import RunResult, RunSettings, run
from mpc_stl.references import fit_demonstrations
from mpc_stl.world import World

DEFAULT_STATES = 8
WORLDS = ("builtin", "irsim")
"""The simulators a run can use (``--world``): this project's ``World`` or IR-SIM's."""


def world_factory(name: str = "builtin", *, render: bool = False) -> Callable[..., World]:
    """The world ``name`` as ``(scenario, seed=...) -> World``; ``irsim`` needs the extra
    (``DependencyError`` says how to install it) and may ``render`` IR-SIM's own view."""
    if name not in WORLDS:
        raise ProblemError(f"unknown world {name!r:.40}; choose one of {', '.join(WORLDS)}")
    if render and name != "irsim":
        raise ProblemError("render draws IR-SIM's own view: it needs world 'irsim'")
    if name == "builtin":
        return World
    from mpc_stl.irsim import require

    require("irsim", "--world irsim")
    from mpc_stl.irsim.world import IrsimWorld

    return functools.partial(IrsimWorld, render=render)


def learn_planner(
    scenario,
    *,
    planner: str = "nlp",
    solver: str = "ipopt",
    settings: RunSettings | None = None,
    n_states: int = DEFAULT_STATES,
    overrides: Mapping[str, str] | None = None,
) -> tuple[Planner, dict]:
    """The planner ``planner`` for ``scenario`` (settings checked by ``check_run``), learned
    from its demonstrations seeded by ``settings.seed``, and its configuration
    (``summary.json``'s ``config``; for a planner that solves an NLP, ``nlp_library``: the
    compiled library it loaded, or None for CasADi's virtual machine)."""
    settings = settings or RunSettings()
    knobs = check_run(planner, solver, settings, overrides)
    entry = planner_entry(planner)
    demos = scenario.demonstrations(seed=settings.seed)
    model = fit_demonstrations(demos, n_states, seed=settings.seed)
    chosen = entry.factory(scenario, model, knobs)
    config = configuration(entry, knobs)
    if entry.uses_solver:  # which back-end evaluates the NLP: a compiled library or the VM
        library = chosen.problem.library(knobs.solver, knobs.encoding)
        config["nlp_library"] = None if library is None else str(library)
    return chosen, config


def run_scenario(
    scenario,
    *,
    planner: str = "nlp",
    solver: str = "ipopt",
    settings: RunSettings | None = None,
    n_states: int = DEFAULT_STATES,
    progress: Callable[[Iterable], Iterable] | None = None,
    overrides: Mapping[str, str] | None = None,
    world: str = "builtin",
    render: bool = False,
) -> RunResult:
    """Learn from the scenario's demonstrations and simulate it with ``planner``, its settings
    changed by ``overrides`` (``--set key=value`` texts, checked before any work).

    ``settings.seed`` seeds the demonstrations, the HSMM, the planner's search and the world's
    sensor noise, so a run is reproducible. The result records the planner's configuration.
    ``world`` picks the simulator (``WORLDS``; ``render``: IR-SIM's own view, see
    ``world_factory``).
    """
    make_world = world_factory(world, render=render)
    settings = settings or RunSettings()
    chosen, config = learn_planner(
        scenario,
        planner=planner,
        solver=solver,
        settings=settings,
        n_states=n_states,
        overrides=overrides,
    )
    return run(
        scenario, chosen, settings, progress=progress, config=config, world_factory=make_world
    )


def check_run(
    planner: str, solver: str, settings: RunSettings, overrides: Mapping[str, str] | None = None
):
    """The planner's settings for this run, or one clear error before any work: unknown
    planner or setting, or a solver that cannot honour the timed run's planning budget."""
    entry = planner_entry(planner)
    knobs = entry.make_settings(overrides, solver=solver, seed=settings.seed)
    if entry.uses_solver:
        check_solver(
            knobs.solver,
            settings.timed,
            limit="the planning budget",
            remedy="run --untimed",
            realtime=True,
        )
    return knobs
