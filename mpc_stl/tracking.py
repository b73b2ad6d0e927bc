"""iLQR tracking of a reference of means and precisions (the paper's baseline reproduction).

Cost ``sum_{k=0..N} (phi(x_k) - mu_k)^T P_k (phi(x_k) - mu_k) + sum_{k<N} u_k^T R u_k`` for any
``Dynamics``, where ``phi`` maps a state to the reference's feature space (default for a
pose: ``(x, y, cos theta, sin theta)``, the space the HSMM is fitted in). Reference row ``k``
belongs to state ``x_k`` (sample ``k`` at time ``k dt``), so ``N = len(means) - 1``.

The method is iLQR (Li & Todorov 2004; Tassa et al. 2012) with the Gauss-Newton cost Hessian
``J^T P J`` (always positive semidefinite), Levenberg-Marquardt regularisation of ``Q_uu`` and a
backtracking line search. Input boxes are handled by clamping (Tassa, Mansard & Todorov 2014,
simplified): an input at its bound whose gradient pushes outwards is held fixed in the backward
pass (zero feed-forward and feedback rows), the others are solved on the free subspace, and the
forward pass clips to the box. For linear dynamics with linear features the cost is quadratic
and one iteration is the exact finite-horizon LQR solution.

Jacobians come from CasADi functions mapped over the horizon and the closed-loop forward pass
is one ``mapaccum`` call; they are compiled once per (dynamics, features, horizon) and cached.
The backward (Riccati) sweep is one CasADi function too (``_sweep``, cached per (nx, nu, N)): a
stage function unrolled in SX (the clamping by a mask, the regularised ``Q_uu``'s Cholesky
factor with a flag for a pivot <= 0) run over the steps by ``mapaccum``. Every call evaluates on
numpy buffers (:class:`mpc_stl.calls.Call`) rather than converting to ``DM`` and back, which cost more
than the evaluations. Measured on valet-a (CPU, ``benchmarks/tracking_bench.py``; the numpy loop
it replaced is kept there as the reference the tests compare against; a shared, loaded machine,
so ranges): one sweep of 200 steps 0.8 - 1.2 ms instead of 10 - 16 ms (12.5 - 18x in the same
run), the unmodified reproduction 25 - 55 ms instead of 80 - 190 ms, a ``paper`` plan of 40
reproductions 7.7 - 9.4 s instead of 19.8 - 22.8 s, with the same evaluations and robustness.
The line search tries its step lengths one at a time: all ten in one mapped call took 2.1 ms
against 1.4 ms for the 5.5 rollouts a line search of that plan makes on average (measured).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_stl.calls import Call
from mpc_stl.dynamics import Dynamics
from mpc_stl.errors import ProblemError
from mpc_stl.vehicles.base import pose_features_casadi

Features = Callable[[ca.SX], ca.SX] | Sequence[str | int] | None

_ALPHAS = 0.5 ** np.arange(10)
_MU_MIN, _MU_MAX = 1e-9, 1e10


class DeadlinePassed(Exception):
    """``track`` reached its ``deadline`` before it finished: there is no result in time."""


@dataclass(frozen=True)
class TrackingResult:
    """States ``x`` (N+1, nx), inputs ``u`` (N, nu), final cost and solver outcome."""

    x: np.ndarray
    u: np.ndarray
    cost: float
    iterations: int
    converged: bool


def _feature_map(dynamics: Dynamics, features: Features, x: ca.SX) -> ca.SX:
    names = dynamics.state_names
    if features is None:
        if {"x", "y", "theta"} <= set(names):
            sel = ca.vertcat(*(x[names.index(n)] for n in ("x", "y", "theta")))
            return pose_features_casadi(sel)
        return x
    if callable(features):
        out = ca.SX(features(x))
        if out.size2() != 1 or out.size1() < 1:
            raise ProblemError(f"features must return a column vector, got {out.shape}")
        return out
    idx = []
    for item in features:
        if isinstance(item, str):
            if item not in names:
                raise ProblemError(f"features: unknown state {item!r}; states are {names}")
            idx.append(names.index(item))
        elif isinstance(item, int | np.integer) and 0 <= item < dynamics.nx:
            idx.append(int(item))
        else:
            raise ProblemError(f"features: {item!r} is not a state name or index < {dynamics.nx}")
    if not idx:
        raise ProblemError("features: empty selection")
    return ca.vertcat(*(x[i] for i in idx))


_Numeric = Callable[..., list[np.ndarray]]  # a Call's shaped outputs


def _numeric(fn: ca.Function) -> _Numeric:
    """``fn`` on numpy arrays (:class:`mpc_stl.calls.Call`, outputs in their shapes); a
    failed evaluation is a :class:`ProblemError`, as the tracker's other errors are."""
    call = Call(fn)

    def evaluate(*args) -> list[np.ndarray]:
        try:
            return call.shaped(*args)
        except RuntimeError as err:
            raise ProblemError(f"{fn.name()} failed to evaluate: {err}") from None

    return evaluate


@dataclass(frozen=True)
class _Compiled:
    n_features: int
    linearize: _Numeric  # (X (nx, N), U (nu, N)) -> (A (nx, nx N), B (nx, nu N))
    features: _Numeric  # X (nx, N+1) -> (phi (D, N+1), J (D, nx (N+1)))
    rollout: _Numeric  # (x0, xbar, ubar, kff, Kfb, alpha, lb, ub) -> (X (nx, N), U (nu, N))


@functools.lru_cache(maxsize=64)
def _compile(dynamics: Dynamics, features: Features, horizon: int) -> _Compiled:
    nx, nu = dynamics.nx, dynamics.nu
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    nxt = dynamics.step(x, u)
    phi = _feature_map(dynamics, features, x)
    jac_x, jac_u, jac_phi = (
        ca.densify(ca.jacobian(e, v)) for e, v in ((nxt, x), (nxt, u), (phi, x))
    )
    lin = ca.Function("lin", [x, u], [jac_x, jac_u])
    feat = ca.Function("feat", [x], [ca.densify(phi), jac_phi])
    xbar, ubar, kff = ca.SX.sym("xbar", nx), ca.SX.sym("ubar", nu), ca.SX.sym("kff", nu)
    kfb = ca.SX.sym("kfb", nu * nx)
    alpha, lb, ub = ca.SX.sym("alpha"), ca.SX.sym("lb", nu), ca.SX.sym("ub", nu)
    u_cl = ubar + alpha * kff + ca.mtimes(ca.reshape(kfb, nu, nx), x - xbar)
    u_cl = ca.fmin(ca.fmax(u_cl, lb), ub)
    closed = ca.Function(
        "closed_loop",
        [x, xbar, ubar, kff, kfb, alpha, lb, ub],
        [ca.densify(dynamics.step(x, u_cl)), u_cl],
    )
    return _Compiled(
        n_features=phi.size1(),
        linearize=_numeric(lin.map(horizon)),
        features=_numeric(feat.map(horizon + 1)),
        rollout=_numeric(closed.mapaccum("rollout", horizon)),
    )


def _check_inputs(dynamics, x0, means, precisions, R, u_bounds, u_init):
    nx, nu = dynamics.nx, dynamics.nu
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.shape != (nx,) or not np.isfinite(x0).all():
        raise ProblemError(f"x0 must be {nx} finite numbers, got {x0.tolist()}")
    means = np.asarray(means, dtype=float)
    if means.ndim != 2 or means.shape[0] < 2:
        raise ProblemError(f"means must have shape (N+1, D) with N >= 1, got {means.shape}")
    n1, d = means.shape
    precisions = np.asarray(precisions, dtype=float)
    if precisions.shape != (n1, d, d):
        raise ProblemError(f"precisions must have shape {(n1, d, d)}, got {precisions.shape}")
    if not (np.isfinite(means).all() and np.isfinite(precisions).all()):
        raise ProblemError("means and precisions must be finite")
    precisions = 0.5 * (precisions + np.swapaxes(precisions, 1, 2))
    r = np.asarray(R, dtype=float)
    r = r * np.eye(nu) if r.ndim == 0 else np.diag(r) if r.ndim == 1 else r
    if r.shape != (nu, nu) or not np.isfinite(r).all():
        raise ProblemError(f"R must be a scalar, {nu} diagonal entries or ({nu}, {nu})")
    r = 0.5 * (r + r.T)
    if np.linalg.eigvalsh(r).min() <= 0:
        raise ProblemError("R must be positive definite")
    if u_bounds is None:
        lb, ub = np.full(nu, -np.inf), np.full(nu, np.inf)
    else:
        lb, ub = _pair(u_bounds, nu, "u_bounds")
    n = n1 - 1
    if u_init is None:
        u0 = np.zeros((n, nu))
    else:
        u0 = np.asarray(u_init, dtype=float)
        if u0.shape != (n, nu) or not np.isfinite(u0).all():
            raise ProblemError(f"u_init must be finite with shape {(n, nu)}, got {u0.shape}")
    return x0, means, precisions, r, lb, ub, np.clip(u0, lb, ub)


def track(
    dynamics: Dynamics,
    x0: np.ndarray,
    means: np.ndarray,
    precisions: np.ndarray,
    *,
    features: Features = None,
    R: float | np.ndarray = 1e-2,
    u_bounds: tuple[np.ndarray | float, np.ndarray | float] | None = None,
    n_iter: int = 100,
    tol: float = 1e-6,
    u_init: np.ndarray | None = None,
    du_bounds: tuple[np.ndarray | float, np.ndarray | float] | None = None,
    u_prev: np.ndarray | None = None,
    rate_weight: float = 1e-3,
    deadline: float = math.inf,
) -> TrackingResult:
    """Track ``means`` (N+1, D) weighted by ``precisions`` (N+1, D, D) from ``x0``.

    ``features``: ``None`` (pose features ``(x, y, cos theta, sin theta)`` when the states
    include ``x, y, theta``, else the
    whole state), a sequence of state names / indices, or a CasADi-traceable callable
    ``SX state -> SX features``; the callable must be the same object across calls to reuse the
    compiled functions. ``R``: input weight (scalar, diagonal or matrix). ``u_bounds``:
    ``(lower, upper)``, scalars or per input. ``u_init``: initial inputs (N, nu); by default
    zeros (iLQR is a local method: from standstill it can stall in a poor local minimum, so
    vehicles start it from ``VehicleModel.inputs_along`` the reference). Converged means the
    relative cost decrease (or
    the predicted one) fell below ``tol``. ``du_bounds``: ``(lower, upper)`` per-step input
    changes (containing 0), enforced exactly from ``u_prev`` (default: zeros, at rest) by the
    augmented formulation of the module docstring; ``rate_weight`` weighs the squared changes.
    ``deadline`` (a ``time.perf_counter()`` value): :class:`DeadlinePassed` is raised when an
    iteration would start after it, so a caller with a wall-clock budget is never late by more
    than one iteration.
    """
    x0, means, prec, r, lb, ub, u = _check_inputs(
        dynamics, x0, means, precisions, R, u_bounds, u_init
    )
    if du_bounds is not None:
        return _track_rates(
            dynamics,
            x0,
            means,
            prec,
            features,
            r,
            (lb, ub),
            du_bounds,
            u_prev,
            rate_weight,
            u,
            n_iter,
            tol,
            deadline,
        )
    if u_prev is not None:
        raise ProblemError("u_prev is the start of the rate limits: give du_bounds with it")
    n, nx, nu = means.shape[0] - 1, dynamics.nx, dynamics.nu
    key = _features_key(features)
    fns = _compile(dynamics, key, n)
    if fns.n_features != means.shape[1]:
        raise ProblemError(
            f"the features have dimension {fns.n_features}, the reference {means.shape[1]}"
        )

    zeros_k, zeros_kfb = np.zeros((nu, n)), np.zeros((nu * nx, n))

    def rollout(xbar, ubar, kff, kfb, alpha):
        xs, us = fns.rollout(x0, xbar.T, ubar.T, kff, kfb, alpha, lb, ub)
        return np.vstack([x0, xs.T]), us.T

    def cost_of(xs, us):
        phi, jac = fns.features(xs.T)
        err = phi.T - means
        value = np.einsum("ti,tij,tj->", err, prec, err) + np.einsum("ti,ij,tj->", us, r, us)
        return float(value), err, jac

    x, u = rollout(np.zeros((n, nx)), u, zeros_k, zeros_kfb, 0.0)
    cost, err, jac = cost_of(x, u)
    mu = 1e-6
    converged = False
    iterations = 0
    for iterations in range(1, n_iter + 1):  # noqa: B007
        if time.perf_counter() > deadline:
            raise DeadlinePassed
        a_all, b_all = fns.linearize(x[:-1].T, u.T)
        j = jac.reshape(-1, n + 1, nx).transpose(1, 0, 2)
        pj = prec @ j
        lx = 2.0 * np.einsum("tdi,td->it", pj, err)
        lxx = 2.0 * np.einsum("tdi,tdj->itj", j, pj).reshape(nx, (n + 1) * nx)
        lu = 2.0 * (u @ r).T
        at_lb, at_ub = (u <= lb + 1e-12).T, (u >= ub - 1e-12).T
        step = _backward(a_all, b_all, lx, lxx, lu, 2.0 * r, at_lb, at_ub, mu)
        if step is None:
            mu *= 10.0
            if mu > _MU_MAX:
                break
            continue
        kff, gains, d1, d2 = step
        if -d1 <= tol * (1.0 + cost):
            converged = True
            break
        for alpha in _ALPHAS:
            x_new, u_new = rollout(x[:-1], u, kff, gains, alpha)
            new_cost, new_err, new_jac = cost_of(x_new, u_new)
            expected = -(alpha * d1 + alpha**2 * d2)
            if cost - new_cost > 1e-4 * expected:
                break
        else:
            mu *= 10.0
            if mu > _MU_MAX:
                break
            continue
        decrease = (cost - new_cost) / max(abs(cost), 1e-12)
        x, u, cost, err, jac = x_new, u_new, new_cost, new_err, new_jac
        mu = max(mu / 10.0, _MU_MIN)
        if decrease < tol:
            converged = True
            break
    return TrackingResult(x=x, u=u, cost=cost, iterations=iterations, converged=converged)


def _features_key(features):
    """``features`` as a hashable key of the compiled-function caches (a list becomes a tuple)."""
    return features if features is None or callable(features) else tuple(features)


def _pair(bounds, nu: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` broadcast to ``nu`` entries, lower <= upper, no NaN."""
    try:
        lo, hi = bounds
    except (TypeError, ValueError) as err:
        raise ProblemError(f"{name} must be a pair (lower, upper)") from err
    lb = np.broadcast_to(np.asarray(lo, dtype=float), (nu,)).copy()
    ub = np.broadcast_to(np.asarray(hi, dtype=float), (nu,)).copy()
    if np.isnan(lb).any() or np.isnan(ub).any() or (lb > ub).any():
        raise ProblemError(f"{name} need lower <= upper, got {lb.tolist()} / {ub.tolist()}")
    return lb, ub


@functools.lru_cache(maxsize=16)
def _augmented(
    dynamics: Dynamics, features, lb: tuple, ub: tuple
) -> tuple[Dynamics, Callable[[ca.SX], ca.SX]]:
    """The rate-augmented model ``(x, u_applied), w -> (f(x, u), u)`` with
    ``u = clip(u_applied + w, lb, ub)``, and its features ``(phi(x), u_applied)``."""
    nx, nu = dynamics.nx, dynamics.nu
    z, w = ca.SX.sym("z", nx + nu), ca.SX.sym("w", nu)
    u = ca.fmin(ca.fmax(z[nx:] + w, ca.DM(lb)), ca.DM(ub))
    step = ca.Function("rate_step", [z, w], [ca.vertcat(dynamics.step(z[:nx], u), u)])
    names = dynamics.state_names + tuple(f"applied_{n}" for n in dynamics.input_names)
    augmented = Dynamics.from_casadi(
        step, names, tuple(f"change_{n}" for n in dynamics.input_names), dynamics.dt
    )

    def augmented_features(state: ca.SX) -> ca.SX:
        return ca.vertcat(_feature_map(dynamics, features, state[:nx]), state[nx:])

    return augmented, augmented_features


def _track_rates(
    dynamics,
    x0,
    means,
    prec,
    features,
    r,
    u_bounds,
    du_bounds,
    u_prev,
    rate_weight,
    u_guess,
    n_iter,
    tol,
    deadline,
) -> TrackingResult:
    """``track`` with exact rate limits (module docstring): iLQR on the augmented model."""
    nx, nu = dynamics.nx, dynamics.nu
    lb, ub = u_bounds
    dlb, dub = _pair(du_bounds, nu, "du_bounds")
    if (dlb > 0).any() or (dub < 0).any():
        raise ProblemError(f"du_bounds must contain 0, got {dlb.tolist()} / {dub.tolist()}")
    prev = np.zeros(nu) if u_prev is None else np.asarray(u_prev, dtype=float).ravel()
    if prev.shape != (nu,) or not np.isfinite(prev).all():
        raise ProblemError(f"u_prev must be {nu} finite numbers, got {prev.tolist()}")
    if (prev < lb - 1e-9).any() or (prev > ub + 1e-9).any():
        raise ProblemError(f"u_prev {prev.tolist()} lies outside the input bounds")
    if not (isinstance(rate_weight, int | float) and np.isfinite(rate_weight) and rate_weight > 0):
        raise ProblemError(f"rate_weight must be a positive number, got {rate_weight!r}")
    key = _features_key(features)
    augmented, augmented_features = _augmented(dynamics, key, tuple(lb), tuple(ub))
    changes = np.empty_like(u_guess)  # the guess made feasible: the clip a vehicle applies
    applied = prev
    for k, u_k in enumerate(u_guess):
        nxt = np.clip(applied + np.clip(u_k - applied, dlb, dub), lb, ub)
        changes[k], applied = nxt - applied, nxt
    n1, d = means.shape
    means_z = np.hstack([means, np.zeros((n1, nu))])
    prec_z = np.zeros((n1, d + nu, d + nu))
    prec_z[:, :d, :d] = prec
    prec_z[:, d:, d:] = r
    result = track(
        augmented,
        np.concatenate([x0, prev]),
        means_z,
        prec_z,
        features=augmented_features,
        R=float(rate_weight),
        u_bounds=(dlb, dub),
        n_iter=n_iter,
        tol=tol,
        u_init=changes,
        deadline=deadline,
    )
    return TrackingResult(
        x=result.x[:, :nx],
        u=result.x[1:, nx:],
        cost=result.cost - float(prev @ r @ prev),  # the constant term of the given u_prev
        iterations=result.iterations,
        converged=result.converged,
    )


def _cholesky(h: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Cholesky factor ``L`` (lower) of the symmetric ``h``, unrolled, and a flag that is 1 when a
    pivot is not positive (or NaN): ``h`` is not positive definite (LAPACK ``potrf``'s test)."""
    n = h.size1()
    low = ca.SX.zeros(n, n)
    failed = ca.SX(0)
    for j in range(n):
        pivot = h[j, j] - ca.sumsqr(low[j, :j]) if j else h[j, j]
        failed = ca.logic_or(failed, ca.logic_not(pivot > 0))
        low[j, j] = ca.sqrt(pivot)
        for i in range(j + 1, n):
            dot = ca.dot(low[i, :j], low[j, :j]) if j else 0
            low[i, j] = (h[i, j] - dot) / low[j, j]
    return low, failed


def _solve_cholesky(low: ca.SX, rhs: ca.SX) -> ca.SX:
    """``(L L^T)^-1 rhs`` by forward and back substitution, unrolled."""
    n = low.size1()
    y = ca.SX.zeros(rhs.shape)
    for i in range(n):
        y[i, :] = (rhs[i, :] - ca.mtimes(low[i, :i], y[:i, :])) / low[i, i]
    sol = ca.SX.zeros(rhs.shape)
    for i in reversed(range(n)):
        sol[i, :] = (y[i, :] - ca.mtimes(low[i + 1 :, i].T, sol[i + 1 :, :])) / low[i, i]
    return sol


@functools.lru_cache(maxsize=16)
def _riccati_stage(nx: int, nu: int) -> ca.Function:
    """One step of the sweep: ``(V_x, V_xx, d1, d2, failed)`` and step ``k``'s ``(A_k, B_k,
    l_x, l_xx, l_u, at_lb, at_ub, l_uu, mu)`` -> the same five for step ``k`` and its gains
    ``(kff_k, vec K_k)``.

    The clamping rule of the module docstring, branch-free: with ``D = diag(free)`` it solves
    ``(D (Q_uu + mu I) D + I - D) s = D [Q_u, Q_ux]``, whose fixed rows are 0 and whose free rows
    are the free subspace's solution; ``failed`` turns 1 when that matrix has a pivot <= 0 (the
    regularised free ``Q_uu`` is not positive definite) and stays 1."""
    vx, vxx = ca.SX.sym("vx", nx), ca.SX.sym("vxx", nx, nx)
    d1, d2, failed = ca.SX.sym("d1"), ca.SX.sym("d2"), ca.SX.sym("failed")
    a, b = ca.SX.sym("a", nx, nx), ca.SX.sym("b", nx, nu)
    lx, lxx, lu = ca.SX.sym("lx", nx), ca.SX.sym("lxx", nx, nx), ca.SX.sym("lu", nu)
    at_lb, at_ub = ca.SX.sym("at_lb", nu), ca.SX.sym("at_ub", nu)
    luu, mu = ca.SX.sym("luu", nu, nu), ca.SX.sym("mu")
    qx = lx + ca.mtimes(a.T, vx)
    qu = lu + ca.mtimes(b.T, vx)
    vxx_a = ca.mtimes(vxx, a)
    qxx = lxx + ca.mtimes(a.T, vxx_a)
    quu = luu + ca.mtimes([b.T, vxx, b])
    qux = ca.mtimes(b.T, vxx_a)
    held = ca.logic_or(ca.logic_and(at_lb, qu > 0), ca.logic_and(at_ub, qu < 0))
    free = ca.diag(1 - held)
    low, singular = _cholesky(ca.mtimes([free, quu + mu * ca.SX.eye(nu), free]) + ca.diag(held))
    step = -ca.mtimes(free, _solve_cholesky(low, ca.mtimes(free, ca.horzcat(qu, qux))))
    kff, kfb = step[:, 0], step[:, 1:]
    vx_new = (
        qx + ca.mtimes(kfb.T, ca.mtimes(quu, kff)) + ca.mtimes(kfb.T, qu) + ca.mtimes(qux.T, kff)
    )
    vxx_new = qxx + ca.mtimes([kfb.T, quu, kfb]) + ca.mtimes(kfb.T, qux) + ca.mtimes(qux.T, kfb)
    return ca.Function(
        "riccati_stage",
        [vx, vxx, d1, d2, failed, a, b, lx, lxx, lu, at_lb, at_ub, luu, mu],
        [
            vx_new,
            0.5 * (vxx_new + vxx_new.T),
            d1 + ca.dot(kff, qu),
            d2 + 0.5 * ca.mtimes([kff.T, quu, kff]),
            ca.logic_or(failed, singular),
            kff,
            ca.vec(kfb),
        ],
    )


@functools.lru_cache(maxsize=64)
def _sweep(nx: int, nu: int, horizon: int) -> _Numeric:
    """The Riccati sweep as one CasADi function (``_backward``'s inputs and outputs, in step
    order): ``_riccati_stage`` run by ``mapaccum`` over the steps taken in reverse order."""
    stages = _riccati_stage(nx, nu).mapaccum("riccati_stages", horizon, 5)
    steps = list(range(horizon - 1, -1, -1))

    def reverse(m: ca.MX, width: int) -> ca.MX:
        return m[:, [k * width + c for k in steps for c in range(width)]]

    a_all, b_all = ca.MX.sym("a", nx, nx * horizon), ca.MX.sym("b", nx, nu * horizon)
    lx_all, lxx_all = ca.MX.sym("lx", nx, horizon + 1), ca.MX.sym("lxx", nx, nx * (horizon + 1))
    lu_all = ca.MX.sym("lu", nu, horizon)
    lb_all, ub_all = ca.MX.sym("at_lb", nu, horizon), ca.MX.sym("at_ub", nu, horizon)
    luu_m, mu_m = ca.MX.sym("luu", nu, nu), ca.MX.sym("mu")
    out = stages(
        lx_all[:, horizon],
        lxx_all[:, horizon * nx :],
        0,
        0,
        0,
        reverse(a_all, nx),
        reverse(b_all, nu),
        reverse(lx_all[:, :horizon], 1),
        reverse(lxx_all[:, : horizon * nx], nx),
        reverse(lu_all, 1),
        reverse(lb_all, 1),
        reverse(ub_all, 1),
        ca.repmat(luu_m, 1, horizon),
        ca.repmat(mu_m, 1, horizon),
    )
    sweep = ca.Function(
        "riccati",
        [a_all, b_all, lx_all, lxx_all, lu_all, lb_all, ub_all, luu_m, mu_m],
        [reverse(out[5], 1), reverse(out[6], 1), *(o[:, horizon - 1] for o in out[2:5])],
    )
    return _numeric(sweep)


def _backward(a, b, lx, lxx, lu, luu, at_lb, at_ub, mu):
    """Riccati sweep over steps ``0..N-1`` in the CasADi layout (``a`` (nx, nx N) and ``b``
    (nx, nu N) as ``linearize`` returns them, ``lx`` (nx, N+1), ``lxx`` (nx, nx (N+1)), ``lu``,
    ``at_lb``, ``at_ub`` (nu, N)); returns the feed-forward ``kff`` (nu, N), the feedback gains
    ``kfb`` (nu nx, N, column-major ``K_k`` per step, the rollout's layout) and the predicted cost
    change terms ``d1``, ``d2``, or ``None`` when a regularised ``Q_uu`` is not positive definite."""
    nx, nu, n = b.shape[0], lu.shape[0], lu.shape[1]
    kff, kfb, d1, d2, failed = _sweep(nx, nu, n)(a, b, lx, lxx, lu, at_lb, at_ub, luu, mu)
    if failed[0, 0]:
        return None
    return kff, kfb, float(d1[0, 0]), float(d2[0, 0])
