"""The NLP of a problem: decision vector, parameters, constraints and objective, built once.

Decision variables are the states ``X`` (N+1 samples), the inputs ``U`` (N samples), the STL
encoding's auxiliary variables, one slack per sample of each input limit (its excess over the
limit, priced linearly: an exact penalty) and one robustness-margin variable ``s``;
:class:`Layout` says where each block lives. Everything that changes between planning cycles is a parameter (known
signals such as obstacle predictions, the reference, the previous input) or a bound (the
initial state and any executed prefix are fixed through ``lbx == ubx``), so the graph is never
rebuilt. :mod:`mpc_stl.problem.builds` keeps what is built.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from mpc_stl.calls import Call
from mpc_stl.errors import ProblemError
from mpc_stl.problem.costs import Symbols, terms
from mpc_stl.problem.definition import Definition
from mpc_stl.problem.limits import ArcLengthLimit
from mpc_stl.stl.encoding import Encoding, encode
from mpc_stl.stl.rewrite import split_abs

ENCODINGS = ("smooth", "bilinear")


@dataclass(frozen=True)
class Layout:
    """Where each block lives in the decision and parameter vectors of one built NLP."""

    nx: int
    nu: int
    N: int
    n_aux: int
    n_slacks: int
    p_signals: dict[str, slice]
    p_uprev: slice
    p_means: slice
    p_prec: slice

    @property
    def n_z(self) -> int:
        return self.nx * (self.N + 1) + self.nu * self.N + self.n_aux + self.n_slacks + 1

    @property
    def states(self) -> slice:
        return slice(0, self.nx * (self.N + 1))

    @property
    def inputs(self) -> slice:
        start = self.nx * (self.N + 1)
        return slice(start, start + self.nu * self.N)

    @property
    def aux(self) -> slice:
        return slice(self.inputs.stop, self.inputs.stop + self.n_aux)

    @property
    def slacks(self) -> slice:
        """The input limits' slacks (their excess over each limit, >= 0)."""
        return slice(self.aux.stop, self.aux.stop + self.n_slacks)

    def trajectory(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States ``(N+1, nx)`` and inputs ``(N, nu)`` of a decision vector."""
        return (
            z[self.states].reshape(self.N + 1, self.nx),
            z[self.inputs].reshape(self.N, self.nu),
        )

    def pinned(self, fixed_steps: int) -> tuple[slice, slice]:
        """The decision entries of a pinned history: states 0..m and inputs 0..m-1."""
        start = self.inputs.start
        return slice(0, self.nx * (fixed_steps + 1)), slice(start, start + self.nu * fixed_steps)


@dataclass(frozen=True)
class Built:
    """One transcribed NLP with its bounds and the functions that judge a point of it."""

    nlp: dict | None  # the SX graph; None when loaded with a compiled library (stored.py)
    layout: Layout
    lbz: np.ndarray
    ubz: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    du_rows: slice | None  # the input-rate rows of g, if the problem bounds rates
    aux_guess: ca.Function
    encoded: ca.Function
    costs: ca.Function  # (z, p) -> one value per term of :data:`mpc_stl.problem.costs.TERMS`
    objective: ca.Function
    description: str
    k: float

    @cached_property
    def _calls(self) -> dict[str, Call]:
        """The judges called on numpy arrays without conversions (:mod:`mpc_stl.calls`)."""
        return {name: Call(getattr(self, name)) for name in ("aux_guess", "encoded", "costs")}

    def encoded_robustness(self, z: np.ndarray, p: np.ndarray) -> float:
        """The encoded (smooth) robustness of the point ``z`` under parameters ``p``."""
        return float(self._calls["encoded"](z, p)[0][0])

    def cost_terms(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Each cost term's value at ``z`` (:data:`mpc_stl.problem.costs.TERMS`); the objective
        is their sum."""
        return self._calls["costs"](z, p)[0]

    def natural_aux(self, xu: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The auxiliaries' natural (feasible) values for the states and inputs ``xu``."""
        return self._calls["aux_guess"](xu, p)[0]

    def sizes(self) -> dict[str, int]:
        """Decision variables by block, constraint rows, and the rows of IPOPT's KKT system
        (variables + constraints): what the encoding's size costs the solver."""
        lay = self.layout
        n_g = self.lbg.shape[0]
        return {
            "variables": lay.n_z,
            "states": lay.states.stop,
            "inputs": lay.inputs.stop - lay.inputs.start,
            "auxiliaries": lay.n_aux,
            "constraints": n_g,
            "kkt_rows": lay.n_z + n_g,
        }


def check_encoding(encoding: str) -> None:
    """A :class:`ProblemError` unless ``encoding`` is one of :data:`ENCODINGS`."""
    if encoding not in ENCODINGS:
        raise ProblemError(f"unknown encoding {encoding!r}; choose one of {ENCODINGS}")


@dataclass(frozen=True)
class Expressions:
    """The symbols and expressions of one NLP, before they become functions."""

    z: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    lbz: np.ndarray
    ubz: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    layout: Layout
    du_rows: slice | None
    xu: ca.SX
    aux_guess: ca.SX
    encoded: ca.SX
    costs: dict[str, ca.SX]
    encoding: Encoding


def expressions(problem: Definition, encoding: str, k: float, outline: bool = False) -> Expressions:
    """The NLP of ``problem`` for ``encoding`` at smooth temperature ``k`` as SX expressions;
    ``outline``: the smooth ands / ors of predicates that the encoding builds for many samples
    at once stay symbols, for :mod:`mpc_stl.problem.stages` to compute sample by sample."""
    check_encoding(encoding)
    dyn, n = problem.dynamics, problem.N
    nx, nu = dyn.nx, dyn.nu
    X = ca.SX.sym("X", nx, n + 1)
    U = ca.SX.sym("U", nu, n)
    p_parts, p_slices, offset = [], {}, 0
    sig_syms = {}
    for name in problem.signal_names:
        size = problem.signal_sizes[name]
        sym = ca.SX.sym(name, size)
        sig_syms[name] = sym
        p_parts.append(sym)
        p_slices[name] = slice(offset, offset + size)
        offset += size
    u_prev = ca.SX.sym("u_prev", nu)
    p_parts.append(u_prev)
    p_uprev = slice(offset, offset + nu)
    offset += nu
    d = problem.n_features
    means = ca.SX.sym("mu", d, n + 1)
    prec = ca.SX.sym("P", d * d, n + 1)
    p_parts += [ca.vec(means), ca.vec(prec)]
    p_means = slice(offset, offset + d * (n + 1))
    offset += d * (n + 1)
    p_prec = slice(offset, offset + d * d * (n + 1))

    signals = dict(sig_syms) | problem.trajectory_signals(X, U)
    enc = encode(
        split_abs(problem.formula),
        signals,
        problem.dt,
        min_encoding="epigraph",
        max_encoding=encoding,
        k=k,
        known=problem.signal_names,
        outline=outline,
    )
    s = ca.SX.sym("s")
    limit_rows = input_limit_rows(problem, X, U, sig_syms)  # input - limit, per sample
    slacks = ca.SX.sym("e", limit_rows.shape[0])
    sym = Symbols(X, U, u_prev, means, prec, s, sig_syms, slacks)
    z = ca.vertcat(ca.vec(X), ca.vec(U), enc.w, slacks, s)

    # constraints: dynamics, input rates, STL encoding, s <= rho
    g = [ca.vec(X[:, 1:] - dyn.step.map(n)(X[:, :-1], U))]
    lbg = [np.zeros(nx * n)]
    ubg = [np.zeros(nx * n)]
    du_rows = None
    if problem.du_bounds is not None:
        du_rows = slice(nx * n, nx * n + nu * n)
        g.append(ca.vec(sym.input_changes()))
        lbg.append(np.tile(problem.du_bounds[0], n))
        ubg.append(np.tile(problem.du_bounds[1], n))
    g.append(enc.g)
    lbg.append(np.asarray(enc.lbg, dtype=float).ravel())
    ubg.append(np.asarray(enc.ubg, dtype=float).ravel())
    g.append(enc.robustness - s)
    lbg.append(np.zeros(1))
    ubg.append(np.full(1, np.inf))
    g.append(limit_rows - slacks)  # each input at most its limit plus its slack
    lbg.append(np.full(slacks.shape[0], -np.inf))
    ubg.append(np.zeros(slacks.shape[0]))

    values = terms(problem, sym)
    lbz = np.concatenate(
        [
            np.tile(problem.x_bounds[0], n + 1),
            np.tile(problem.u_bounds[0], n),
            np.asarray(enc.lbw, dtype=float).ravel(),
            np.zeros(slacks.shape[0]),
            [-np.inf],
        ]
    )
    ubz = np.concatenate(
        [
            np.tile(problem.x_bounds[1], n + 1),
            np.tile(problem.u_bounds[1], n),
            np.asarray(enc.ubw, dtype=float).ravel(),
            np.full(slacks.shape[0], np.inf),
            [problem.margin],
        ]
    )
    return Expressions(
        z=z,
        p=ca.vertcat(*p_parts),
        f=sum(values.values(), ca.SX(0)),
        g=ca.vertcat(*g),
        lbz=lbz,
        ubz=ubz,
        lbg=np.concatenate(lbg),
        ubg=np.concatenate(ubg),
        layout=Layout(
            nx, nu, n, enc.w.shape[0], slacks.shape[0], p_slices, p_uprev, p_means, p_prec
        ),
        du_rows=du_rows,
        xu=ca.vertcat(ca.vec(X), ca.vec(U)),
        aux_guess=ca.vertcat(enc.w_guess, ca.fmax(limit_rows, 0)),
        encoded=enc.robustness,
        costs=values,
        encoding=enc,
    )


def transcribe(problem: Definition, encoding: str, k: float) -> Built:
    """The NLP of ``problem`` for ``encoding`` at smooth temperature ``k``."""
    ex = expressions(problem, encoding, k)
    z, p = ex.z, ex.p
    return Built(
        nlp={"x": z, "p": p, "f": ex.f, "g": ex.g},
        layout=ex.layout,
        lbz=ex.lbz,
        ubz=ex.ubz,
        lbg=ex.lbg,
        ubg=ex.ubg,
        du_rows=ex.du_rows,
        aux_guess=ca.Function("aux_guess", [ex.xu, p], [ex.aux_guess]),
        encoded=ca.Function("encoded", [z, p], [ex.encoded]),
        costs=ca.Function("costs", [z, p], [ca.vertcat(*ex.costs.values())]),
        objective=ca.Function("objective", [z, p], [ex.f]),
        description=ex.encoding.describe(),
        k=k,
    )


def input_limit_rows(problem: Definition, X: ca.SX, U: ca.SX, signals: dict) -> ca.SX:
    """Each limited input's excess over its limit at steps ``0..N-1``, one block per limit:
    the limit a known signal's sample, or a spline of the position's arc length."""
    states, rows = problem.dynamics.state_names, []
    for i, limit in problem.input_limits.items():
        if isinstance(limit, ArcLengthLimit):
            position = [states.index(name) for name in limit.position]
            bound = limit.expression(X[position, : problem.N], signals)
        else:
            bound = signals[limit][: problem.N]
        rows.append(U[i, :].T - bound)
    return ca.vertcat(ca.SX(0, 1), *rows)


def parameters(
    problem: Definition, built: Built, signals: Mapping[str, np.ndarray], reference, u_prev
) -> np.ndarray:
    """The parameter vector of one solve."""
    lay = built.layout
    p = np.zeros(lay.p_prec.stop)
    for name, sl in lay.p_signals.items():
        p[sl] = signals[name]
    p[lay.p_uprev] = u_prev
    if problem.n_features:
        means, prec = reference
        p[lay.p_means] = means.ravel()  # row j = sample j -> column-major (d, n+1) vec
        p[lay.p_prec] = np.transpose(prec, (0, 2, 1)).ravel()  # column-major blocks
    return p


def point(problem: Definition, built: Built, p: np.ndarray, xs, us) -> np.ndarray:
    """The decision vector of a trajectory: auxiliaries and slacks at their natural (feasible)
    values, the margin variable at ``min(encoded robustness, margin)``."""
    xu = np.concatenate([np.ravel(xs), np.ravel(us)])
    z = np.concatenate([xu, built.natural_aux(xu, p), [0.0]])
    z[-1] = min(built.encoded_robustness(z, p), problem.margin)
    return z


def dynamics_residual(problem: Definition, built: Built, z: np.ndarray) -> float:
    """The largest violation of ``x_{k+1} = f(x_k, u_k)`` in ``z``."""
    xs, us = built.layout.trajectory(z)
    if not problem.N:
        return 0.0
    return float(np.max(np.abs(problem.dynamics.successors(xs[:-1], us) - xs[1:])))
