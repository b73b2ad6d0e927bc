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
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_stl.dynamics import Dynamics
from mpc_stl.errors import ProblemError
from mpc_stl.vehicles.base import pose_features_casadi

Features = Callable[[ca.SX], ca.SX] | Sequence[str | int] | None

_ALPHAS = 0.5 ** np.arange(10)
_MU_MIN, _MU_MAX = 1e-9, 1e10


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


@dataclass(frozen=True)
class _Compiled:
    n_features: int
    linearize: ca.Function  # (X (nx, N), U (nu, N)) -> (A (nx, nx N), B (nx, nu N))
    features: ca.Function  # X (nx, N+1) -> (phi (D, N+1), J (D, nx (N+1)))
    rollout: ca.Function  # (x0, xbar, ubar, kff, Kfb, alpha, lb, ub) -> (X (nx, N), U (nu, N))


@functools.lru_cache(maxsize=64)
def _compile(dynamics: Dynamics, features: Features, horizon: int) -> _Compiled:
    nx, nu = dynamics.nx, dynamics.nu
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    nxt = dynamics.step(x, u)
    phi = _feature_map(dynamics, features, x)
    lin = ca.Function("lin", [x, u], [ca.jacobian(nxt, x), ca.jacobian(nxt, u)])
    feat = ca.Function("feat", [x], [phi, ca.jacobian(phi, x)])
    xbar, ubar, kff = ca.SX.sym("xbar", nx), ca.SX.sym("ubar", nu), ca.SX.sym("kff", nu)
    kfb = ca.SX.sym("kfb", nu * nx)
    alpha, lb, ub = ca.SX.sym("alpha"), ca.SX.sym("lb", nu), ca.SX.sym("ub", nu)
    u_cl = ubar + alpha * kff + ca.mtimes(ca.reshape(kfb, nu, nx), x - xbar)
    u_cl = ca.fmin(ca.fmax(u_cl, lb), ub)
    closed = ca.Function(
        "closed_loop", [x, xbar, ubar, kff, kfb, alpha, lb, ub], [dynamics.step(x, u_cl), u_cl]
    )
    return _Compiled(
        n_features=phi.size1(),
        linearize=lin.map(horizon),
        features=feat.map(horizon + 1),
        rollout=closed.mapaccum("rollout", horizon),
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
        return np.vstack([x0, np.asarray(xs).T]), np.asarray(us).T

    def cost_of(xs, us):
        phi, jac = fns.features(xs.T)
        err = np.asarray(phi).T - means
        value = np.einsum("ti,tij,tj->", err, prec, err) + np.einsum("ti,ij,tj->", us, r, us)
        return float(value), err, jac

    x, u = rollout(np.zeros((n, nx)), u, zeros_k, zeros_kfb, 0.0)
    cost, err, jac = cost_of(x, u)
    mu = 1e-6
    converged = False
    iterations = 0
    for iterations in range(1, n_iter + 1):  # noqa: B007
        a_all, b_all = fns.linearize(x[:-1].T, u.T)
        a = np.asarray(a_all).reshape(nx, n, nx).transpose(1, 0, 2)
        b = np.asarray(b_all).reshape(nx, n, nu).transpose(1, 0, 2)
        j = np.asarray(jac).reshape(-1, n + 1, nx).transpose(1, 0, 2)
        pj = prec @ j
        lx = 2.0 * np.einsum("tdi,td->ti", pj, err)
        lxx = 2.0 * np.einsum("tdi,tdj->tij", j, pj)
        lu = 2.0 * u @ r
        at_lb, at_ub = u <= lb + 1e-12, u >= ub - 1e-12
        step = _backward(a, b, lx, lxx, lu, 2.0 * r, at_lb, at_ub, mu)
        if step is None:
            mu *= 10.0
            if mu > _MU_MAX:
                break
            continue
        kff, kfb, d1, d2 = step
        gains = kfb.transpose(0, 2, 1).reshape(n, nu * nx).T  # column-major K per step
        if -d1 <= tol * (1.0 + cost):
            converged = True
            break
        for alpha in _ALPHAS:
            x_new, u_new = rollout(x[:-1], u, kff.T, gains, alpha)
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
    )
    return TrackingResult(
        x=result.x[:, :nx],
        u=result.x[1:, nx:],
        cost=result.cost - float(prev @ r @ prev),  # the constant term of the given u_prev
        iterations=result.iterations,
        converged=result.converged,
    )


def _backward(a, b, lx, lxx, lu, luu, at_lb, at_ub, mu):
    """Riccati sweep; returns gains ``kff (N, nu)``, ``kfb (N, nu, nx)`` and the predicted
    cost change terms, or ``None`` when a regularised ``Q_uu`` is not positive definite."""
    n, nx, nu = b.shape
    kff = np.zeros((n, nu))
    kfb = np.zeros((n, nu, nx))
    vx, vxx = lx[-1], lxx[-1]
    d1 = d2 = 0.0
    reg = mu * np.eye(nu)
    for k in range(n - 1, -1, -1):
        ak, bk = a[k], b[k]
        qx = lx[k] + ak.T @ vx
        qu = lu[k] + bk.T @ vx
        vxx_a = vxx @ ak
        qxx = lxx[k] + ak.T @ vxx_a
        quu = luu + bk.T @ vxx @ bk
        qux = bk.T @ vxx_a
        free = ~((at_lb[k] & (qu > 0)) | (at_ub[k] & (qu < 0)))
        if free.any():
            # all free (the common case): no fancy indexing, which dominated this loop's cost
            f = slice(None) if free.all() else np.flatnonzero(free)
            q_ff = (quu + reg) if free.all() else (quu + reg)[f][:, f]
            try:
                np.linalg.cholesky(q_ff)
            except np.linalg.LinAlgError:
                return None
            sol = np.linalg.solve(q_ff, np.concatenate([qu[f, None], qux[f]], axis=1))
            kff[k, f] = -sol[:, 0]
            kfb[k, f] = -sol[:, 1:]
        kk, kk_fb = kff[k], kfb[k]
        d1 += kk @ qu
        d2 += 0.5 * kk @ quu @ kk
        vx = qx + kk_fb.T @ (quu @ kk) + kk_fb.T @ qu + qux.T @ kk
        vxx = qxx + kk_fb.T @ quu @ kk_fb + kk_fb.T @ qux + qux.T @ kk_fb
        vxx = 0.5 * (vxx + vxx.T)
    return kff, kfb, d1, d2
