"""Planners behind one interface (``plan(PlanRequest) -> Plan``): ``nlp`` (this project's)
and ``paper`` (the method of Dhonthi et al., kept as the baseline)."""

from __future__ import annotations

from hsmm import HSMM
from mpc_stl.errors import ProblemError
from mpc_stl.planners.base import Plan, Planner, PlanRequest
from mpc_stl.planners.nlp import NLPPlanner, NLPSettings

PLANNERS = ("nlp", "paper")

__all__ = [
    "PLANNERS",
    "NLPPlanner",
    "NLPSettings",
    "Plan",
    "PlanRequest",
    "Planner",
    "make_planner",
]


def make_planner(
    name: str, scenario, model: HSMM, *, solver: str = "ipopt", seed: int = 0
) -> Planner:
    """The planner called ``name`` for ``scenario`` with its default settings."""
    if name == "nlp":
        return NLPPlanner(scenario, model, NLPSettings(solver=solver, seed=seed))
    if name == "paper":
        from mpc_stl.planners.paper import PaperPlanner, PaperSettings

        return PaperPlanner(scenario, model, PaperSettings(seed=seed))
    raise ProblemError(f"unknown planner {name!r}; choose one of {PLANNERS}")
