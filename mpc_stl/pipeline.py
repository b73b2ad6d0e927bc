"""The whole data flow in one call: scenario -> demonstrations -> HSMM -> planner -> run."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from mpc_stl.planners import make_planner
from mpc_stl.receding import RunResult, RunSettings, run
from mpc_stl.references import fit_demonstrations

DEFAULT_STATES = 8


def run_scenario(
    scenario,
    *,
    planner: str = "nlp",
    solver: str = "ipopt",
    settings: RunSettings | None = None,
    n_states: int = DEFAULT_STATES,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> RunResult:
    """Learn from the scenario's demonstrations and simulate it with ``planner``.

    ``settings.seed`` seeds the demonstrations, the HSMM, the planner's search and the world's
    sensor noise, so a run is reproducible.
    """
    settings = settings or RunSettings()
    demos = scenario.demonstrations(seed=settings.seed)
    model = fit_demonstrations(demos, n_states, seed=settings.seed)
    chosen = make_planner(planner, scenario, model, solver=solver, seed=settings.seed)
    return run(scenario, chosen, settings, progress=progress)
