"""A solved (or best-effort) plan, judged by the exact semantics, and how plans are ranked."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mpc_stl.problem.costs import TERMS
from mpc_stl.problem.definition import Definition
from mpc_stl.problem.transcription import Built
from mpc_stl.stl.semantics import robustness as exact_robustness


@dataclass(frozen=True)
class Solution:
    """A solved (or best-effort) plan. ``robustness`` is recomputed with the exact semantics;
    ``costs`` holds each objective term's value (:data:`mpc_stl.problem.costs.TERMS`)."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    robustness: float
    encoded_robustness: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    solver: str
    encoding: str
    objective: float
    tracking_cost: float
    z: np.ndarray = field(repr=False)
    lam_x: np.ndarray = field(repr=False)
    lam_g: np.ndarray = field(repr=False)
    costs: Mapping[str, float] = field(default_factory=dict, repr=False)
    timed_out: bool = False  # the solve's time limit stopped it
    # solved on the cold starts' own options (Problem's cold_solver_options, e.g. a looser
    # tolerance): a warm start from it polishes (Backend.solve)
    loose: bool = False
    # the solver's own last iterate (z, lam_x, lam_g) when the returned point is a rollout of
    # it: a warm start goes on from where the solver stopped, not from the rollout
    iterate: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def satisfied(self) -> bool:
        """The plan provably satisfies the spec (exact robustness > 0)."""
        return self.robustness > 0


def judge(
    problem: Definition,
    built: Built,
    p: np.ndarray,
    signals: Mapping[str, np.ndarray],
    z: np.ndarray,
    lam_x: np.ndarray,
    lam_g: np.ndarray,
    info: dict,
) -> Solution:
    """The solution at decision vector ``z``: exact robustness of its trajectory under
    ``signals`` (penalised outside the state bounds, as ``Problem.robustness_of``), the encoded
    robustness, the objective and its terms."""
    xs, us = built.layout.trajectory(z)
    values = dict(signals) | problem.trajectory_signals(xs, us)
    terms = dict(zip(TERMS, built.cost_terms(z, p).tolist(), strict=True))
    rho, _ = problem.penalised(exact_robustness(problem.formula, values, dt=problem.dt), xs)
    return Solution(
        x=xs,
        u=us,
        t=np.arange(problem.N + 1) * problem.dt,
        robustness=float(rho),
        encoded_robustness=built.encoded_robustness(z, p),
        objective=sum(terms.values(), 0.0),  # the objective is the terms' sum
        tracking_cost=terms["tracking"],
        z=z,
        lam_x=lam_x,
        lam_g=lam_g,
        costs=terms,
        **info,
    )


def rank(solution: Solution, margin: float) -> tuple[float, float]:
    """Sort key of solutions, best largest: exact robustness up to the margin, then the
    lower objective (robustness beyond the margin is not worth tracking cost)."""
    return (min(solution.robustness, margin), -solution.objective)


def reached(solution: Solution | None, margin: float) -> bool:
    """The solution's exact robustness reaches the margin (no search can rank higher on
    robustness)."""
    return solution is not None and solution.robustness >= margin - 1e-6 * max(1.0, margin)


def better(best: Solution | None, other: Solution, margin: float) -> Solution:
    """The better of two solutions by :func:`rank` (``other`` when there is no ``best``)."""
    return other if best is None or rank(other, margin) > rank(best, margin) else best
