"""From demonstrations to soft references: HSMM fitting on pose features, precisions, guesses.

The HSMM is fitted in the vehicle models' feature space (``VehicleModel.features``:
``(x, y, cos theta, sin theta)`` of the pose, shared by every model) so headings never jump
at +-pi. Its
per-step Gaussians become the NLP's soft reference: means and precisions (inverse
covariances, with a floor on the standard deviation so that no direction is tracked with an
unbounded weight).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hsmm import HSMM
from hsmm.model import state_paths
from mpc_stl.tracking import track
from mpc_stl.vehicles import VehicleModel


def fit_demonstrations(demos: Sequence[np.ndarray], n_states: int, *, seed: int | None = 0) -> HSMM:
    """Fit a left-to-right HSMM on the pose features of demonstrations ``(T_i, >= 3)``.

    ``reg_covar = 1e-3``: cos / sin lie on the unit circle, so without it the covariances are
    nearly singular and the precisions explode (trackers then fail to converge).
    """
    nx = len(VehicleModel.state_names)
    feats = [VehicleModel.features(np.asarray(d, dtype=float)[:, :nx]) for d in demos]
    return HSMM(n_states, left_to_right=True, reg_covar=1e-3, random_state=seed).fit(feats)


def soft_reference(
    model: HSMM, n_steps: int, start_pose: np.ndarray | None = None, min_std: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """``(means (n, 4), precisions (n, 4, 4))`` of the model's reproduction over ``n`` steps.

    ``start_pose`` conditions the first step on the current pose (re-timing mid-task).
    """
    return soft_references([model], n_steps, start_pose, min_std)[0]


def soft_references(
    models: Sequence[HSMM],
    n_steps: int,
    start_pose: np.ndarray | None = None,
    min_std: float = 0.05,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`soft_reference` of each of ``models`` (e.g. one model under many timings), their
    HSMM reproductions in one pass."""
    start = None if start_pose is None else VehicleModel.features(np.asarray(start_pose)[:3])
    out = []
    for model, states in zip(models, state_paths(models, n_steps, start), strict=True):
        d = model.means_.shape[1]
        # one precision per state (the same values as inverting every step's covariance)
        precisions = np.linalg.inv(model.covariances_ + (min_std**2) * np.eye(d))
        out.append((model.means_[states], precisions[states]))
    return out


def smooth_path(means: np.ndarray, start_pose: np.ndarray | None = None) -> np.ndarray:
    """Poses ``(n, 3)`` through the centres (in time) of the reference's piecewise-constant
    segments, linearly interpolated: a path to start the NLP from, not a dynamic rollout."""
    n = means.shape[0]
    change = np.flatnonzero(np.any(np.diff(means, axis=0) != 0, axis=1)) + 1
    edges = np.concatenate([[0], change, [n]])
    knots_t = 0.5 * (edges[:-1] + edges[1:] - 1)
    knots = means[edges[:-1]]
    if start_pose is not None:
        knots_t = np.concatenate([[0.0], knots_t[knots_t > 0]])
        knots = np.vstack(
            [VehicleModel.features(np.asarray(start_pose)[:3]), knots[-len(knots_t) + 1 :]]
        )
    grid = np.arange(n)
    path = np.column_stack([np.interp(grid, knots_t, knots[:, j]) for j in range(knots.shape[1])])
    poses = VehicleModel.pose(path)
    # heading along the path where it moves, so the guess is nearly dynamically consistent
    delta = np.gradient(poses[:, :2], axis=0)
    moving = np.hypot(delta[:, 0], delta[:, 1]) > 1e-6
    poses[moving, 2] = np.arctan2(delta[moving, 1], delta[moving, 0])
    poses[:, 2] = np.unwrap(poses[:, 2])
    return poses


def reproduce(
    model: HSMM,
    vehicle: VehicleModel,
    x_now: np.ndarray,
    n_steps: int,
    *,
    u_prev: np.ndarray | None = None,
    min_std: float = 0.1,
    input_weight: float = 10.0,
    n_iter: int = 30,
    tol: float = 1e-4,
    rate_limits: bool = True,
    deadline: float = math.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """The HSMM reproduction (paper Sec. 2.1) as the vehicle would execute it.

    The model's reference over ``n_steps`` samples, conditioned on the current pose, is tracked
    by iLQR from ``x_now`` within the vehicle's input bounds, starting from the inputs along the
    reference's poses. ``rate_limits``: the iLQR also enforces the vehicle's rate limits from
    ``u_prev`` (``tracking.track(du_bounds=...)``), so the tracked plan is what the vehicle
    drives; ``False``: the earlier reproduction, whose iLQR knows no rate limits. Either way the
    inputs are passed through the vehicle's limits (from ``u_prev``; a no-op for the rate-aware
    tracker) and rolled out: states ``(n_steps, nx)`` and inputs ``(n_steps - 1, nu)`` that the
    world reproduces exactly. ``deadline``: as for ``tracking.track`` (raises
    ``tracking.DeadlinePassed``).
    """
    means, precisions = soft_reference(model, n_steps, x_now, min_std)
    x_now = np.asarray(x_now, dtype=float)
    previous = vehicle.rest() if u_prev is None else np.asarray(u_prev, dtype=float)
    rates = {"du_bounds": vehicle.du_bounds, "u_prev": previous} if rate_limits else {}
    poses = vehicle.pose(means)
    poses[:, 2] = np.unwrap(poses[:, 2])
    tracked = track(
        vehicle.dynamics,
        x_now,
        means,
        precisions,
        R=input_weight,
        u_bounds=vehicle.u_bounds,
        features=vehicle.features_casadi,
        u_init=vehicle.inputs_along(poses),
        n_iter=n_iter,
        tol=tol,
        deadline=deadline,
        **rates,
    ).u
    u = np.empty_like(tracked)
    for k, u_k in enumerate(tracked):
        previous = u[k] = vehicle.limit(u_k, previous)
    return vehicle.dynamics.simulate(x_now, u), u
