"""The ``HSMM`` estimator: fit on demonstrations, reproduce timing-aware references, tweak timing.

Fitting follows pbdlib (Tanwani & Calinon): Baum-Welch EM of a Gaussian HMM (banded
left-to-right by default), then Viterbi decoding of the demonstrations; the run lengths of the
decoded segments give each state's Gaussian duration, and the HMM's off-diagonal transition
probabilities, renormalised, give the semi-Markov transition matrix. Models are immutable
after ``fit``: the timing knobs return new models that share the unchanged arrays.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hsmm import em, io
from hsmm.durations import (
    auto_max_duration,
    duration_pmf,
    geometric_durations,
    residual_pmf,
    segment_durations,
)
from hsmm.errors import HSMMError
from hsmm.forward import forward_variables as _forward
from hsmm.gaussian import inverse_cholesky, log_gaussian
from hsmm.sampling import sample_observations, sample_states
from hsmm.timing import bypass
from hsmm.validation import check_array, check_demos, check_observation, check_stochastic

_SAVED = (
    "means",
    "covariances",
    "transmat",
    "hmm_transmat",
    "startprob",
    "duration_means",
    "duration_stds",
    "skipped",
    "max_duration",
)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.asarray(arr)
    arr.flags.writeable = False
    return arr


class HSMM:
    """Hidden semi-Markov model with Gaussian states and Gaussian (discretised) durations.

    Parameters
    ----------
    n_states : number of states K.
    left_to_right : banded transitions ``i -> i, i+1`` during EM and a start in state 0; the
        last state is *terminal*: its ``transmat_`` row is all zeros and, once entered, the
        reproduction stays in it (``transmat_`` rows of other states sum to 1).
    max_duration : truncation of the duration distributions in steps; ``None`` picks
        ``ceil(max(mu_d + 5 sigma_d))`` from the current durations (also after ``with_timing``).
    reg_covar : added to the covariance diagonals (numerical safety, thin demonstrations).
    min_duration_std : floor of the fitted duration standard deviations (steps).
    init : ``"time"`` (equal time segments of each demo) or ``"kmeans"`` (scikit-learn KMeans).
    n_iter, tol : EM stops after ``n_iter`` rounds or a log-likelihood gain below ``tol``.
    random_state : seed for KMeans.

    Fitted attributes: ``means_`` (K, D), ``covariances_`` (K, D, D), ``precisions_``,
    ``transmat_`` (K, K, zero diagonal), ``startprob_`` (K,), ``duration_means_`` and
    ``duration_stds_`` (K,, steps), ``hmm_transmat_`` (the EM's HMM matrix, with
    self-transitions), ``skipped_`` (K,, bool), ``log_likelihood_``, ``n_iter_``, ``converged_``.
    """

    def __init__(
        self,
        n_states: int,
        *,
        left_to_right: bool = True,
        max_duration: int | None = None,
        reg_covar: float = 1e-6,
        min_duration_std: float = 1.0,
        init: str = "time",
        n_iter: int = 100,
        tol: float = 1e-2,
        random_state: int | None = None,
    ) -> None:
        if isinstance(n_states, bool) or not isinstance(n_states, int | np.integer) or n_states < 1:
            raise HSMMError(f"n_states must be an integer >= 1, got {n_states!r}")
        if init not in ("time", "kmeans"):
            raise HSMMError(f"init must be 'time' or 'kmeans', got {init!r}")
        if max_duration is not None and (int(max_duration) != max_duration or max_duration < 1):
            raise HSMMError(f"max_duration must be None or an integer >= 1, got {max_duration!r}")
        if not reg_covar >= 0:
            raise HSMMError(f"reg_covar must be >= 0, got {reg_covar!r}")
        if not min_duration_std > 0:
            raise HSMMError(f"min_duration_std must be > 0, got {min_duration_std!r}")
        if int(n_iter) != n_iter or n_iter < 1:
            raise HSMMError(f"n_iter must be an integer >= 1, got {n_iter!r}")
        if not tol >= 0:
            raise HSMMError(f"tol must be >= 0, got {tol!r}")
        self.n_states = int(n_states)
        self.left_to_right = bool(left_to_right)
        self.max_duration = None if max_duration is None else int(max_duration)
        self.reg_covar = float(reg_covar)
        self.min_duration_std = float(min_duration_std)
        self.init = init
        self.n_iter = int(n_iter)
        self.tol = float(tol)
        self.random_state = random_state

    def __repr__(self) -> str:
        fitted = "fitted" if hasattr(self, "means_") else "not fitted"
        return (
            f"HSMM(n_states={self.n_states}, left_to_right={self.left_to_right}, "
            f"init={self.init!r}, {fitted})"
        )

    # ------------------------------------------------------------------ learning
    def fit(self, demos: Sequence[np.ndarray]) -> HSMM:
        """Learn all parameters from a list of ``(T_i, D)`` demonstrations; returns ``self``."""
        demos = check_demos(demos, self.n_states)
        start = em.init_params(
            demos,
            self.n_states,
            method=self.init,
            left_to_right=self.left_to_right,
            reg_covar=self.reg_covar,
            random_state=self.random_state,
        )
        result = em.baum_welch(
            demos, start, reg_covar=self.reg_covar, n_iter=self.n_iter, tol=self.tol
        )
        hmm = result.params
        mean, std, count = segment_durations(em.decode(demos, hmm), self.n_states)
        geo_mean, geo_std = geometric_durations(np.diag(hmm.transmat), max(map(len, demos)))
        unseen = count == 0
        mean[unseen], std[unseen] = geo_mean[unseen], geo_std[unseen]
        off = hmm.transmat * (1.0 - np.eye(self.n_states))
        rows = off.sum(axis=1, keepdims=True)
        transmat = np.divide(off, rows, out=np.zeros_like(off), where=rows > 1e-12)
        self._set_params(
            means=hmm.means,
            covariances=hmm.covariances,
            transmat=transmat,
            hmm_transmat=hmm.transmat,
            startprob=hmm.startprob,
            duration_means=mean,
            duration_stds=np.maximum(std, self.min_duration_std),
            skipped=np.zeros(self.n_states, dtype=bool),
        )
        self.log_likelihood_ = result.log_likelihood
        self.n_iter_ = result.n_iter
        self.converged_ = result.converged
        return self

    @classmethod
    def from_params(
        cls,
        means: np.ndarray,
        covariances: np.ndarray,
        transmat: np.ndarray,
        startprob: np.ndarray,
        duration_means: np.ndarray,
        duration_stds: np.ndarray,
        *,
        hmm_transmat: np.ndarray | None = None,
        skipped: np.ndarray | None = None,
        max_duration: int | None = None,
    ) -> HSMM:
        """A fitted model from given parameters (validated; ``HSMMError`` names the problem).

        ``hmm_transmat`` defaults to the HMM with the same mean durations (self-transition
        ``1 - 1/mu_d``), which ``score`` uses.
        """
        means = check_array("means", means, np.shape(means))
        if means.ndim != 2 or means.shape[0] < 1 or means.shape[1] < 1:
            raise HSMMError(f"means must have shape (K, D), got {means.shape}")
        k, d = means.shape
        model = cls(k, max_duration=max_duration)
        cov = check_array("covariances", covariances, (k, d, d))
        trans = check_array("transmat", transmat, (k, k))
        start = check_array("startprob", startprob, (k,))
        mu = check_array("duration_means", duration_means, (k,))
        sigma = check_array("duration_stds", duration_stds, (k,))
        if not np.allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-10 * np.abs(cov).max()):
            raise HSMMError("covariances must be symmetric")
        check_stochastic("transmat", trans, allow_zero_rows=True)
        if np.any(np.diag(trans) != 0):
            raise HSMMError("transmat must have a zero diagonal (durations model the stays)")
        check_stochastic("startprob", start, allow_zero_rows=False)
        if (mu < 1).any() or (sigma <= 0).any():
            raise HSMMError("duration_means must be >= 1 and duration_stds > 0 (in steps)")
        if hmm_transmat is None:
            stay = 1.0 - 1.0 / mu
            hmm = np.where(trans.sum(axis=1, keepdims=True) > 0, (1.0 - stay)[:, None] * trans, 0.0)
            hmm[np.diag_indices(k)] = np.where(trans.sum(axis=1) > 0, stay, 1.0)
        else:
            hmm = check_array("hmm_transmat", hmm_transmat, (k, k))
            check_stochastic("hmm_transmat", hmm, allow_zero_rows=False)
        skip = np.zeros(k, bool) if skipped is None else np.asarray(skipped, dtype=bool)
        if skip.shape != (k,):
            raise HSMMError(f"skipped must have shape ({k},), got {skip.shape}")
        if (start[skip] > 0).any() or (trans[:, skip] > 0).any() or (trans[skip] > 0).any():
            raise HSMMError("skipped states must have zero start and transition probabilities")
        model._set_params(
            means=means,
            covariances=cov,
            transmat=trans,
            hmm_transmat=hmm,
            startprob=start,
            duration_means=mu,
            duration_stds=sigma,
            skipped=skip,
        )
        return model

    def _set_params(self, **params: np.ndarray) -> None:
        for name, value in params.items():
            setattr(self, name + "_", _frozen(np.array(value)))
        if "covariances" in params:
            inv_chol, log_det = inverse_cholesky(self.covariances_)
            self._inv_chol, self._log_det = _frozen(inv_chol), _frozen(log_det)
            self.precisions_ = _frozen(np.einsum("kji,kjl->kil", inv_chol, inv_chol))

    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise HSMMError("this HSMM is not fitted yet: call fit(demos) or HSMM.from_params")

    @property
    def n_features_in_(self) -> int:
        self._check_fitted()
        return self.means_.shape[1]

    @property
    def max_duration_(self) -> int:
        """The duration truncation in use (``max_duration`` or the automatic one)."""
        self._check_fitted()
        if self.max_duration is not None:
            return self.max_duration
        return auto_max_duration(self.duration_means_, self.duration_stds_)

    def duration_pmf(self) -> np.ndarray:
        """``(K, max_duration_)`` discretised duration distributions, ``[:, d-1] = P(d)``."""
        self._check_fitted()
        return duration_pmf(self.duration_means_, self.duration_stds_, self.max_duration_)

    # ------------------------------------------------------------------ reproduction
    def forward_variable(self, n_steps: int, start: np.ndarray | None = None) -> np.ndarray:
        """``(n_steps, K)`` state probabilities of the explicit-duration forward recursion.

        Without ``start`` the chain begins with ``startprob_`` and fresh durations. With
        ``start`` (an observation of length D, e.g. the current pose features) the first step
        is ``P(i | start)`` from the emission likelihood under a uniform prior over the
        non-skipped states, with the remaining duration distribution of a visit entered at an
        unknown time (``P(R = d) ~ P(D >= d)``): the planner re-derives the reference mid-task.
        """
        return forward_variables([self], n_steps, start)[0]

    def state_sequence(self, n_steps: int, start: np.ndarray | None = None) -> np.ndarray:
        """The most probable state at each step (argmax of the forward variable)."""
        return state_paths([self], n_steps, start)[0]

    def reference(
        self, n_steps: int, start: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-step ``(means (n, D), covariances (n, D, D))`` of the state sequence's states."""
        return references([self], n_steps, start)[0]

    def _initial(self, start: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The residual-duration table of step 0 and the duration pmf, both ``(K, Dmax)``."""
        pmf = self.duration_pmf()
        if start is None:
            return self.startprob_[:, None] * pmf, pmf
        obs = check_observation("start", start, self.n_features_in_)
        log_p = log_gaussian(obs, self.means_, self._inv_chol, self._log_det)
        log_p[self.skipped_] = -np.inf
        post = np.exp(log_p - log_p.max())
        return (post / post.sum())[:, None] * residual_pmf(pmf), pmf

    def score(self, demos: Sequence[np.ndarray]) -> float:
        """Total log-likelihood of the demos under the HMM part (``startprob_``,
        ``hmm_transmat_``, ``means_``, ``covariances_``), comparable with hmmlearn's ``score``."""
        self._check_fitted()
        demos = check_demos(demos, 1)
        if demos[0].shape[1] != self.n_features_in_:
            raise HSMMError(f"demos have D={demos[0].shape[1]}, the model D={self.n_features_in_}")
        params = em.HMMParams(self.startprob_, self.hmm_transmat_, self.means_, self.covariances_)
        return em.score(demos, params)

    def sample(
        self, n_steps: int | None = None, random_state: int | np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``(observations (T, D), states (T,))``; ``n_steps=None`` runs until a terminal
        state's visit ends (variable length, like demonstrations)."""
        self._check_fitted()
        rng = np.random.default_rng(random_state)
        states = sample_states(self.startprob_, self.transmat_, self.duration_pmf(), n_steps, rng)
        return sample_observations(states, self.means_, self.covariances_, rng), states

    # ------------------------------------------------------------------ timing knobs
    def with_timing(
        self,
        duration_shifts: Sequence[int] | np.ndarray | None = None,
        skip: Sequence[int] | np.ndarray | None = None,
    ) -> HSMM:
        """A new model with per-state duration shifts (integer steps; means clipped to >= 1)
        and/or extra skipped states (indices or a boolean mask of length K), see ``timing.bypass``.
        """
        self._check_fitted()
        k = self.n_states
        new = copy.copy(self)
        if duration_shifts is not None:
            shifts = check_array("duration_shifts", np.ravel(duration_shifts), (k,))
            if (shifts != np.round(shifts)).any():
                raise HSMMError(f"duration_shifts must be integers (steps), got {shifts}")
            new._set_params(duration_means=np.maximum(self.duration_means_ + shifts, 1.0))
        if skip is not None:
            mask = self.skipped_ | _skip_mask(skip, k)
            trans, start = bypass(np.array(self.transmat_), np.array(self.startprob_), mask)
            new._set_params(transmat=trans, startprob=start, skipped=mask)
        return new

    def with_means(self, means: np.ndarray) -> HSMM:
        """A new model whose state means are ``means`` (K, D); everything else is shared."""
        self._check_fitted()
        new = copy.copy(self)
        new._set_params(means=check_array("means", means, self.means_.shape))
        return new

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the parameters to an ``.npz`` file (see ``HSMM.load``)."""
        self._check_fitted()
        params = {name: getattr(self, name + "_") for name in _SAVED[:-1]}
        params["max_duration"] = np.array(-1 if self.max_duration is None else self.max_duration)
        return io.write_params(path, params)

    @classmethod
    def load(cls, path: str | os.PathLike) -> HSMM:
        """Read a model written by ``save``; a bad or inconsistent file raises ``HSMMError``."""
        p = io.read_params(path, _SAVED)
        try:
            max_duration = int(p.pop("max_duration"))
            return cls.from_params(
                p.pop("means"),
                p.pop("covariances"),
                p.pop("transmat"),
                p.pop("startprob"),
                p.pop("duration_means"),
                p.pop("duration_stds"),
                max_duration=None if max_duration < 0 else max_duration,
                **p,
            )
        except (HSMMError, TypeError, ValueError) as err:
            raise HSMMError(f"{path}: invalid model: {err}") from err


def forward_variables(
    models: Sequence[HSMM], n_steps: int, start: np.ndarray | None = None
) -> np.ndarray:
    """``(B, n_steps, K)``: ``HSMM.forward_variable`` of each of ``models`` (fitted, of one
    number of states; e.g. one model under many timings) in one recursion over the steps."""
    if not models:
        raise HSMMError("forward_variables needs at least one model")
    for model in models:
        model._check_fitted()
    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise HSMMError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if len({model.n_states for model in models}) > 1:
        raise HSMMError("forward_variables needs models of one number of states")
    tables = [model._initial(start) for model in models]
    d_max = max(pmf.shape[1] for _, pmf in tables)

    def padded(a: np.ndarray) -> np.ndarray:
        return np.pad(a, ((0, 0), (0, d_max - a.shape[1])))

    initial = np.stack([padded(table) for table, _ in tables])
    pmf = np.stack([padded(pmf) for _, pmf in tables])
    transmat = np.stack([model.transmat_ for model in models])
    return _forward(initial, transmat, pmf, int(n_steps))


def state_paths(
    models: Sequence[HSMM], n_steps: int, start: np.ndarray | None = None
) -> np.ndarray:
    """``(B, n_steps)``: each model's most likely state per step (the argmax of its forward
    variables), computed in one pass."""
    return forward_variables(models, n_steps, start).argmax(axis=2)


def references(
    models: Sequence[HSMM], n_steps: int, start: np.ndarray | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``HSMM.reference`` of each of ``models``, their forward variables in one pass."""
    states = state_paths(models, n_steps, start)
    return [(m.means_[q], m.covariances_[q]) for m, q in zip(models, states, strict=True)]


def _skip_mask(skip: Sequence[int] | np.ndarray, n_states: int) -> np.ndarray:
    arr = np.asarray(skip)
    if arr.dtype == bool:
        if arr.shape != (n_states,):
            raise HSMMError(f"skip mask must have shape ({n_states},), got {arr.shape}")
        return arr
    arr = np.ravel(arr)
    if arr.size and (
        not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() >= n_states
    ):
        raise HSMMError(f"skip must be state indices in 0..{n_states - 1}, got {arr.tolist()}")
    mask = np.zeros(n_states, dtype=bool)
    mask[arr] = True
    return mask
