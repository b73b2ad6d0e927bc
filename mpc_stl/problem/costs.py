"""The objective of the NLP, term by term.

    - w_rob * s  +  w_ref / (N+1) * sum_k (phi(x_k) - mu_k)' P_k (phi(x_k) - mu_k)
                 +  sum_k x_k' Q x_k + u_k' R u_k  +  sum_k du_k' S du_k
                 +  w_lim * sum_k sum_i e_ik

with ``s <= margin``, ``s <= rho_encoded``, ``u_ik - limit_ik <= e_ik`` and ``e_ik >= 0``
(constraints of the transcription; ``limit_ik`` a parameter, or a spline of the arc length of
``x_k`` along a path): robustness is
pushed up until it reaches the margin (an exact penalty of ``rho >= margin``), after which the
HSMM soft reference (means ``mu_k``, precisions ``P_k``) and the effort terms decide.

A term is a function of the problem's definition and the NLP's symbols; :data:`TERMS` lists
them, so adding a cost term is one function and one entry here. Each term's value is reported
with every solution (``Solution.costs``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca

from mpc_stl.problem.definition import Definition


@dataclass(frozen=True)
class Symbols:
    """The NLP's symbols a cost term may read."""

    X: ca.SX  # states (nx, N + 1)
    U: ca.SX  # inputs (nu, N)
    u_prev: ca.SX  # the input before the first step (nu,)
    means: ca.SX  # reference means (D, N + 1)
    prec: ca.SX  # reference precisions, one column-major (D * D) block per sample
    s: ca.SX  # the robustness-margin variable
    signals: dict[str, ca.SX]  # the known signals (N + 1,) by name
    slacks: ca.SX  # the input limits' slacks: each limited input's excess over its limit

    def input_changes(self) -> ca.SX:
        """``u_0 - u_prev, u_1 - u_0, ...`` as columns ``(nu, N)``."""
        return ca.horzcat(self.U[:, 0] - self.u_prev, self.U[:, 1:] - self.U[:, :-1])


def robustness_reward(problem: Definition, sym: Symbols) -> ca.SX:
    """``-w_rob * s``: the saturating robustness reward."""
    return -problem.robustness_weight * sym.s


def tracking(problem: Definition, sym: Symbols) -> ca.SX:
    """The Mahalanobis soft reference, averaged over the N + 1 samples."""
    d, n1 = problem.n_features, problem.N + 1
    if not d:
        return ca.SX(0)
    total = ca.SX(0)
    for j in range(n1):
        err = problem.features(sym.X[:, j]) - sym.means[:, j]
        total += ca.mtimes([err.T, ca.reshape(sym.prec[:, j], d, d), err])
    return total * (problem.reference_weight / n1)


def effort(problem: Definition, sym: Symbols) -> ca.SX:
    """State, input and input-rate quadratic costs."""
    X, U, du = sym.X, sym.U, sym.input_changes()
    return (
        ca.sum2(ca.sum1(X * ca.mtimes(problem.Q, X)))
        + ca.sum2(ca.sum1(U * ca.mtimes(problem.R, U)))
        + ca.sum2(ca.sum1(du * ca.mtimes(problem.S, du)))
    )


def limits(problem: Definition, sym: Symbols) -> ca.SX:
    """The inputs' excess over their ``input_limits``, priced linearly through its slacks (an
    exact penalty: above the limit's multiplier the excess is zero wherever it can be)."""
    return problem.limit_weight * ca.sum1(sym.slacks)


TERMS: dict[str, Callable[[Definition, Symbols], ca.SX]] = {
    "robustness": robustness_reward,
    "tracking": tracking,
    "effort": effort,
    "limits": limits,
}


def terms(problem: Definition, sym: Symbols) -> dict[str, ca.SX]:
    """Every cost term's expression; the objective is their sum."""
    return {name: term(problem, sym) for name, term in TERMS.items()}
