"""The interface every planner implements, so the receding loop and the studies treat all alike.

A planner is asked, at sample ``s`` of the task, for controls over the *whole remaining task*
given the executed history (states 0..s, inputs 0..s-1) and the perceived / predicted signals
over the whole task. It answers with a ``Plan`` over the whole task (history included), so the
whole-task spec is always judged on executed history + plan.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class PlanRequest:
    """What a planner knows at the start of a planning step."""

    step: int  # samples already executed (current time = step * dt)
    x_history: np.ndarray  # (step + 1, nx): executed states, the last one is the current state
    u_history: np.ndarray  # (step, nu): executed inputs
    signals: Mapping[str, np.ndarray]  # known signals over the whole task (n_samples each)
    budget_s: float | None = None  # time the planner may take (None: no limit)

    @property
    def x_now(self) -> np.ndarray:
        return self.x_history[-1]

    @property
    def u_prev(self) -> np.ndarray:
        """The last executed input; at rest (zeros) before the first step."""
        return self.u_history[-1] if self.u_history.shape[0] else np.zeros(self.u_history.shape[1])


@dataclass(frozen=True)
class Plan:
    """A whole-task plan (history + future) and how it was obtained."""

    x: np.ndarray  # (n_samples, nx)
    u: np.ndarray  # (n_samples - 1, nu)
    initial_robustness: float  # exact robustness of the candidate before this step's optimisation
    robustness: float  # exact robustness of the returned plan (under the request's signals)
    planning_time: float  # seconds of wall time spent in plan()
    status: str  # the planner's words, for people; decisions use ``success`` and verification
    success: bool  # the planner's method completed (nlp: the solver converged)
    evaluations: int = 1  # inner solves / reproductions performed
    info: dict = field(default_factory=dict)
    timed_out: bool = False  # the planner stopped at its budget (``PlanRequest.budget_s``)

    @property
    def satisfied(self) -> bool:
        return self.robustness > 0


class Planner(Protocol):
    """``plan(request) -> Plan``; ``name`` identifies it in logs, tables and studies."""

    name: str

    def plan(self, request: PlanRequest) -> Plan: ...
