"""Planners behind one interface (``plan(PlanRequest) -> Plan``): ``nlp`` (this project's)
and ``paper`` (the method of Dhonthi et al., kept as the baseline).

``PLANNERS`` is the registry the CLI, the studies and the reports read: adding a planner is
one folder or module plus one entry below (docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Mapping

from hsmm import HSMM
from mpc_stl.errors import ProblemError
from mpc_stl.planners import nlp, paper
from mpc_stl.planners.base import Plan, Planner, PlanRequest
from mpc_stl.planners.nlp import NLPPlanner, NLPSettings
from mpc_stl.planners.registry import PlannerEntry, configuration

PLANNERS: dict[str, PlannerEntry] = {entry.name: entry for entry in (nlp.ENTRY, paper.ENTRY)}
SOLVER_FREE = frozenset(name for name, entry in PLANNERS.items() if not entry.uses_solver)
"""Planners that solve no NLP: they ignore ``--solver`` and their runs record none."""

__all__ = [
    "PLANNERS",
    "SOLVER_FREE",
    "NLPPlanner",
    "NLPSettings",
    "Plan",
    "PlanRequest",
    "Planner",
    "PlannerEntry",
    "configuration",
    "make_planner",
    "planner_entry",
]


def planner_entry(name: str) -> PlannerEntry:
    if name not in PLANNERS:
        raise ProblemError(f"unknown planner {name!r:.40}; choose one of {', '.join(PLANNERS)}")
    return PLANNERS[name]


def make_planner(
    name: str,
    scenario,
    model: HSMM,
    *,
    solver: str = "ipopt",
    seed: int = 0,
    overrides: Mapping[str, str] | None = None,
) -> Planner:
    """The planner called ``name`` for ``scenario``: its default settings with ``overrides``
    (``--set key=value`` texts), ``solver`` (NLP planners only) and ``seed``."""
    entry = planner_entry(name)
    return entry.factory(scenario, model, entry.make_settings(overrides, solver=solver, seed=seed))
