"""Draw state sequences and observations from an HSMM (for tests, studies and demos)."""

from __future__ import annotations

import numpy as np

from hsmm.errors import HSMMError

_MAX_SEGMENTS = 100_000


def sample_states(
    startprob: np.ndarray,
    transmat: np.ndarray,
    pmf: np.ndarray,
    n_steps: int | None,
    rng: np.random.Generator,
) -> np.ndarray:
    """A state sequence of ``n_steps`` steps, or (``None``) up to the end of a terminal visit."""
    k, d_max = pmf.shape
    terminal = transmat.sum(axis=1) == 0.0
    if n_steps is None and not terminal.any():
        raise HSMMError("sample: n_steps is required for a model without a terminal state")
    segments = []
    length = 0
    state = rng.choice(k, p=startprob)
    for _ in range(_MAX_SEGMENTS):
        d = int(rng.choice(d_max, p=pmf[state])) + 1
        if n_steps is not None and terminal[state]:
            d = max(d, n_steps - length)
        segments.append(np.full(d, state))
        length += d
        if terminal[state] or (n_steps is not None and length >= n_steps):
            return np.concatenate(segments)[:n_steps]
        state = rng.choice(k, p=transmat[state])
    raise HSMMError(f"sample: no terminal state reached within {_MAX_SEGMENTS} visits")


def sample_observations(
    states: np.ndarray, means: np.ndarray, covariances: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Gaussian observations ``(T, D)`` for a state sequence."""
    chol = np.linalg.cholesky(covariances)
    z = rng.standard_normal((len(states), means.shape[1]))
    return means[states] + np.einsum("tij,tj->ti", chol[states], z)
