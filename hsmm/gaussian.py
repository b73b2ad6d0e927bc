"""Multivariate normal log-densities for K states at once (Cholesky factors computed once)."""

from __future__ import annotations

import numpy as np

from hsmm.errors import HSMMError


def inverse_cholesky(covariances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(L^-1, log det Sigma)`` per state, with ``Sigma = L L^T``; not positive definite -> error."""
    try:
        chol = np.linalg.cholesky(covariances)
    except np.linalg.LinAlgError as err:
        eig = np.linalg.eigvalsh(covariances).min(axis=-1)
        state = int(np.argmin(eig))
        raise HSMMError(
            f"covariance of state {state} is not positive definite (min eigenvalue {eig[state]:.3g})"
        ) from err
    log_det = 2.0 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(axis=-1)
    return np.linalg.inv(chol), log_det


def log_gaussian(
    x: np.ndarray, means: np.ndarray, inv_chol: np.ndarray, log_det: np.ndarray
) -> np.ndarray:
    """``log N(x_t | mu_k, Sigma_k)`` for ``x`` ``(..., D)``; returns ``(..., K)``."""
    diff = x[..., None, :] - means  # (..., K, D)
    z = np.einsum("kij,...kj->...ki", inv_chol, diff)
    d = means.shape[1]
    return -0.5 * (np.einsum("...ki,...ki->...k", z, z) + log_det + d * np.log(2.0 * np.pi))
