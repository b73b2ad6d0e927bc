"""State durations: statistics of decoded segments and the discretised Gaussian duration pmf."""

from __future__ import annotations

import numpy as np


def segment_durations(
    paths: list[np.ndarray], n_states: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard deviation (population) and number of the run lengths of each state.

    A state that never appears in the paths gets mean and std NaN and count 0.
    """
    states, lengths = [], []
    for path in paths:
        starts = np.flatnonzero(np.diff(path, prepend=-1))
        states.append(path[starts])
        lengths.append(np.diff(starts, append=len(path)))
    states = np.concatenate(states)
    lengths = np.concatenate(lengths).astype(float)
    count = np.bincount(states, minlength=n_states)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(states, weights=lengths, minlength=n_states) / count
        second = np.bincount(states, weights=lengths**2, minlength=n_states) / count
    return mean, np.sqrt(np.maximum(second - mean**2, 0.0)), count


def geometric_durations(self_transition: np.ndarray, cap: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of the geometric duration implied by HMM self-transitions (mean <= ``cap``)."""
    p_leave = np.maximum(1.0 - self_transition, 1.0 / cap)
    return 1.0 / p_leave, np.sqrt(1.0 - p_leave) / p_leave


def auto_max_duration(means: np.ndarray, stds: np.ndarray) -> int:
    """A truncation that keeps all but ~3e-7 of every state's Gaussian duration mass."""
    return max(int(np.ceil(np.max(means + 5.0 * stds))), 1)


def duration_pmf(means: np.ndarray, stds: np.ndarray, max_duration: int) -> np.ndarray:
    """``P(d)`` for ``d = 1..max_duration`` per state ``(K, max_duration)``, rows summing to 1.

    The Gaussian density is evaluated at the integers in log space and normalised there, so a
    mean far beyond the truncation still gives a valid (edge-concentrated) distribution.
    """
    d = np.arange(1, max_duration + 1)
    log_p = -0.5 * ((d - means[:, None]) / stds[:, None]) ** 2
    p = np.exp(log_p - log_p.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


def residual_pmf(pmf: np.ndarray) -> np.ndarray:
    """Remaining-duration distribution when entry time is unknown: ``P(R = d) ~ P(D >= d)``."""
    survival = np.cumsum(pmf[:, ::-1], axis=1)[:, ::-1]
    return survival / survival.sum(axis=1, keepdims=True)
