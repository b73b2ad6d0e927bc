"""The Gaussian-HMM part: initialisation, scaled forward-backward, Baum-Welch EM, Viterbi.

All demonstrations are processed at once: they are padded to the longest one with emission
log-likelihood 0 (probability 1), which leaves the scaled recursions exact for the shorter ones,
and the padded steps are masked out of the sufficient statistics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.cluster import KMeans

from hsmm.gaussian import inverse_cholesky, log_gaussian

# Scaled emission likelihoods (relative to the best state at each step) are floored here so that
# an observation that the transition structure cannot explain gives a tiny number, not NaN.
_EMISSION_FLOOR = 1e-300
# States with less total responsibility than this keep their previous parameters in the M-step.
_MIN_WEIGHT = 1e-8


@dataclass(frozen=True)
class HMMParams:
    """Parameters of a Gaussian HMM with K states in D dimensions (self-transitions allowed)."""

    startprob: np.ndarray  # (K,)
    transmat: np.ndarray  # (K, K)
    means: np.ndarray  # (K, D)
    covariances: np.ndarray  # (K, D, D)


@dataclass(frozen=True)
class EMResult:
    params: HMMParams
    log_likelihood: float
    n_iter: int
    converged: bool


def _structure(
    n_states: int, mean_stay: float, left_to_right: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Start probabilities and a transition matrix with expected stay ``mean_stay`` steps."""
    stay = 1.0 - 1.0 / max(mean_stay, 1.0 + 1e-9)
    if n_states == 1:
        return np.ones(1), np.ones((1, 1))
    if left_to_right:
        trans = np.diag(np.full(n_states, stay)) + np.diag(np.full(n_states - 1, 1.0 - stay), 1)
        trans[-1, -1] = 1.0
        start = np.eye(n_states)[0]
    else:
        trans = np.full((n_states, n_states), (1.0 - stay) / (n_states - 1))
        np.fill_diagonal(trans, stay)
        start = np.full(n_states, 1.0 / n_states)
    return start, trans


def _moments(data: np.ndarray, labels: np.ndarray, n_states: int, reg_covar: float):
    """Per-label mean and (regularised) covariance; a label with < 2 points gets the data's."""
    d = data.shape[1]
    fallback = np.cov(data, rowvar=False, bias=True).reshape(d, d)
    means = np.empty((n_states, d))
    covs = np.empty((n_states, d, d))
    for k in range(n_states):
        pts = data[labels == k]
        means[k] = pts.mean(axis=0)
        covs[k] = np.cov(pts, rowvar=False, bias=True).reshape(d, d) if len(pts) > 1 else fallback
    return means, covs + reg_covar * np.eye(d)


def init_params(
    demos: list[np.ndarray],
    n_states: int,
    *,
    method: str,
    left_to_right: bool,
    reg_covar: float,
    random_state: int | None,
) -> HMMParams:
    """Initial HMM from equal time segments per demo (``time``) or k-means clusters (``kmeans``).

    k-means clusters are numbered by the mean normalised time of their points, so that a
    left-to-right structure follows the demonstrations' order.
    """
    data = np.concatenate(demos)
    phase = np.concatenate([np.linspace(0.0, 1.0, len(x), endpoint=False) for x in demos])
    if method == "time":
        labels = np.minimum((phase * n_states).astype(int), n_states - 1)
    else:
        raw = KMeans(n_states, n_init=10, random_state=random_state).fit_predict(data)
        counts = np.maximum(np.bincount(raw, minlength=n_states), 1)
        order = np.argsort(np.bincount(raw, weights=phase, minlength=n_states) / counts)
        labels = np.argsort(order)[raw]
    means, covs = _moments(data, labels, n_states, reg_covar)
    start, trans = _structure(n_states, len(data) / (len(demos) * n_states), left_to_right)
    return HMMParams(start, trans, means, covs)


def _pad(demos: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(N, T_max, D)`` zero-padded data and the ``(N, T_max)`` mask of real samples."""
    lengths = np.array([len(x) for x in demos])
    t_max = lengths.max()
    data = np.zeros((len(demos), t_max, demos[0].shape[1]))
    for i, x in enumerate(demos):
        data[i, : len(x)] = x
    return data, np.arange(t_max) < lengths[:, None]


def emission_log_likelihood(data: np.ndarray, mask: np.ndarray, params: HMMParams) -> np.ndarray:
    """``log p(x_t | z_t = k)`` of shape ``(N, T, K)``, 0 on padded steps."""
    inv_chol, log_det = inverse_cholesky(params.covariances)
    return np.where(mask[..., None], log_gaussian(data, params.means, inv_chol, log_det), 0.0)


def forward_backward(
    log_b: np.ndarray, startprob: np.ndarray, transmat: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scaled forward-backward over ``log_b`` ``(N, T, K)`` (``mask`` ``(N, T)``: real samples).

    Returns the log-likelihood per sequence ``(N,)``, the state posteriors ``(N, T, K)`` (0 on
    padded steps) and the expected transition counts summed over sequences and time ``(K, K)``.
    """
    if mask is None:
        mask = np.ones(log_b.shape[:2], dtype=bool)
    n, t_max, k = log_b.shape
    shift = log_b.max(axis=2, keepdims=True)
    b = np.maximum(np.exp(log_b - shift), _EMISSION_FLOOR)
    alpha = np.empty((n, t_max, k))
    scale = np.empty((n, t_max))
    a = startprob * b[:, 0]
    for t in range(t_max):
        if t:
            a = (alpha[:, t - 1] @ transmat) * b[:, t]
        scale[:, t] = a.sum(axis=1)
        alpha[:, t] = a / scale[:, t, None]
    beta = np.empty_like(alpha)
    beta[:, -1] = 1.0
    weighted = b / scale[..., None]  # b_{t} / c_{t}
    for t in range(t_max - 2, -1, -1):
        beta[:, t] = (weighted[:, t + 1] * beta[:, t + 1]) @ transmat.T
    log_likelihood = np.where(mask, np.log(scale) + shift[..., 0], 0.0).sum(axis=1)
    gamma = alpha * beta * mask[..., None]
    ahead = weighted[:, 1:] * beta[:, 1:] * mask[:, 1:, None]
    xi = transmat * np.einsum("nti,ntj->ij", alpha[:, :-1], ahead)
    return log_likelihood, gamma, xi


def viterbi(log_b: np.ndarray, startprob: np.ndarray, transmat: np.ndarray) -> np.ndarray:
    """Most likely state path of one sequence, ``log_b`` ``(T, K)`` -> ``(T,)`` ints."""
    t_max, k = log_b.shape
    with np.errstate(divide="ignore"):
        log_a = np.log(transmat)
        delta = np.log(startprob) + log_b[0]
    back = np.empty((t_max, k), dtype=int)
    for t in range(1, t_max):
        scores = delta[:, None] + log_a
        back[t] = scores.argmax(axis=0)
        delta = scores[back[t], np.arange(k)] + log_b[t]
    path = np.empty(t_max, dtype=int)
    path[-1] = int(delta.argmax())
    for t in range(t_max - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def _m_step(
    data: np.ndarray, gamma: np.ndarray, xi: np.ndarray, old: HMMParams, reg_covar: float
) -> HMMParams:
    weight = gamma.sum(axis=(0, 1))
    keep = weight < _MIN_WEIGHT
    safe = np.where(keep, 1.0, weight)
    means = np.einsum("ntk,ntd->kd", gamma, data) / safe[:, None]
    diff = data[:, :, None, :] - means  # (N, T, K, D)
    covs = np.einsum("ntk,ntkd,ntke->kde", gamma, diff, diff) / safe[:, None, None]
    covs += reg_covar * np.eye(data.shape[2])
    means[keep], covs[keep] = old.means[keep], old.covariances[keep]
    rows = xi.sum(axis=1, keepdims=True)
    trans = np.where(rows > 0, xi / np.where(rows > 0, rows, 1.0), old.transmat)
    start = gamma[:, 0].mean(axis=0)
    return HMMParams(start / start.sum(), trans, means, covs)


def baum_welch(
    demos: list[np.ndarray], params: HMMParams, *, reg_covar: float, n_iter: int, tol: float
) -> EMResult:
    """EM until the total log-likelihood improves by less than ``tol`` (or ``n_iter`` rounds).

    Zero entries of the initial start and transition probabilities stay zero, so a banded
    left-to-right initialisation stays left-to-right.
    """
    data, mask = _pad(demos)
    previous = -np.inf
    total = -np.inf
    for it in range(1, n_iter + 1):
        log_b = emission_log_likelihood(data, mask, params)
        log_lik, gamma, xi = forward_backward(log_b, params.startprob, params.transmat, mask)
        total = float(log_lik.sum())
        if total - previous < tol:
            return EMResult(params, total, it, True)
        previous = total
        params = _m_step(data, gamma, xi, params, reg_covar)
    return EMResult(params, total, n_iter, False)


def score(demos: list[np.ndarray], params: HMMParams) -> float:
    """Total log-likelihood of the demonstrations under the Gaussian HMM."""
    data, mask = _pad(demos)
    log_b = emission_log_likelihood(data, mask, params)
    log_lik, _, _ = forward_backward(log_b, params.startprob, params.transmat, mask)
    return float(log_lik.sum())


def decode(demos: list[np.ndarray], params: HMMParams) -> list[np.ndarray]:
    """Viterbi state path of each demonstration."""
    inv_chol, log_det = inverse_cholesky(params.covariances)
    return [
        viterbi(log_gaussian(x, params.means, inv_chol, log_det), params.startprob, params.transmat)
        for x in demos
    ]
