"""The whole data flow in one call: scenario -> demonstrations -> HSMM -> planner -> run."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from mpc_stl.errors import ProblemError
from mpc_stl.planners import configuration, planner_entry
from mpc_stl.problem.backends import INTERRUPTIBLE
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
    overrides: Mapping[str, str] | None = None,
) -> RunResult:
    """Learn from the scenario's demonstrations and simulate it with ``planner``, its settings
    changed by ``overrides`` (``--set key=value`` texts, checked before any work).

    ``settings.seed`` seeds the demonstrations, the HSMM, the planner's search and the world's
    sensor noise, so a run is reproducible. The result records the planner's configuration.
    """
    settings = settings or RunSettings()
    knobs = check_run(planner, solver, settings, overrides)
    entry = planner_entry(planner)
    demos = scenario.demonstrations(seed=settings.seed)
    model = fit_demonstrations(demos, n_states, seed=settings.seed)
    chosen = entry.factory(scenario, model, knobs)
    config = configuration(entry, knobs)
    return run(scenario, chosen, settings, progress=progress, config=config)


def check_run(
    planner: str, solver: str, settings: RunSettings, overrides: Mapping[str, str] | None = None
):
    """The planner's settings for this run, or one clear error before any work: unknown
    planner or setting, or a solver that cannot honour the timed run's planning budget."""
    entry = planner_entry(planner)
    knobs = entry.make_settings(overrides, solver=solver, seed=settings.seed)
    chosen = getattr(knobs, "solver", None)
    if settings.timed and entry.uses_solver and chosen not in INTERRUPTIBLE:
        raise ProblemError(
            f"solver {chosen!r} cannot be stopped at the planning budget (it has no iteration "
            f"callback); use --solver {' or '.join(sorted(INTERRUPTIBLE))}, or run --untimed"
        )
    return knobs
