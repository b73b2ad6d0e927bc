"""Global strategies of ``Problem.solve()``: escape the local optima of disjunctive STL specs.

An NLP solver climbs the smooth robustness from its start point and stops in whichever
either-or branch, target order or side of an obstacle that start point leads to. The strategies
here choose start points globally and leave the polishing to the NLP:

- ``local``: one NLP solve from the given guess (zero inputs by default) or warm start.
- ``sampling``: cross-entropy search (Rubinstein; Kapoor et al. 2020 use it for STL) over
  smooth input sequences. Inputs are piecewise linear between a few knots inside the bounds
  (rate-limited when the problem has rate bounds), rolled out through the model in one batched
  CasADi call, and scored by the *exact* space robustness of all rollouts in one vectorised pass
  (milliseconds for hundreds). Elites refit a Gaussian over the knots; the best distinct
  candidates seed NLP solves.
- ``continuation``: NLP solves at increasing smooth temperatures ``k`` (loose to the problem's
  own), each warm-started from the last: at small ``k`` the Boltzmann soft-max is close to the
  mean of a disjunction's branches, so gradients see every branch before the encoding tightens.
- ``auto`` (default): with an initial guess or warm start, ``local`` from it and ``sampling``
  only when that misses the robustness margin; without, ``sampling`` (the zero-input sequence in
  its first population) and, if that misses the margin, a last NLP solve from the default start.

Whatever the strategy, the returned solution's robustness is the exact one of its trajectory,
and raw sampled rollouts compete too (they are dynamically exact by construction), so a
``time_limit`` that stops the NLP early still returns the best verified trajectory found.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.validate import integer, number

STRATEGIES = ("auto", "local", "sampling", "continuation")


@dataclass(frozen=True)
class SearchSettings:
    """Knobs of the global strategies (defaults measured in ``benchmarks/global_stl.py``).

    samples, iterations, elite: cross-entropy population per iteration, iteration cap, elite
        share. knots: input knots per channel (piecewise linear between them). smoothing: weight
        of the new elite statistics in each update. patience: iterations without improvement
        before a round stops. rounds: independent cross-entropy rounds, each followed by an NLP
        solve from its best rollout, until one reaches the margin. continuation: smooth
        temperatures solved before the problem's own ``k``.
    """

    samples: int = 256
    iterations: int = 25
    elite: float = 0.1
    knots: int = 8
    smoothing: float = 0.7
    patience: int = 8
    rounds: int = 5
    continuation: tuple[float, ...] = (1.0, 3.0)

    def __post_init__(self) -> None:
        for name, low in (("samples", 2), ("iterations", 1), ("knots", 2), ("patience", 1)):
            integer(getattr(self, name), f"search setting {name}", minimum=low, maximum=100_000)
        integer(self.rounds, "search setting rounds", minimum=1, maximum=1000)
        number(self.elite, "search setting elite", positive=True, maximum=0.5)
        if self.elite * self.samples < 2:
            raise ProblemError(
                f"search setting elite = {self.elite:g} leaves fewer than 2 elites among "
                f"{self.samples} samples"
            )
        number(self.smoothing, "search setting smoothing", positive=True, maximum=1.0)
        if not isinstance(self.continuation, tuple | list):
            raise ProblemError("search setting continuation must be a tuple of temperatures")
        for k in self.continuation:
            number(k, "search setting continuation temperature", positive=True)


def check_strategy(strategy: str) -> None:
    """A :class:`ProblemError` unless ``strategy`` names one of :data:`STRATEGIES`."""
    if strategy not in STRATEGIES:
        raise ProblemError(f"unknown strategy {strategy!r}; choose one of {STRATEGIES}")


def knot_inputs(knots: np.ndarray, n: int) -> np.ndarray:
    """Piecewise-linear input sequences ``(B, n, nu)`` through ``knots`` ``(B, K, nu)`` spread
    evenly over the ``n`` steps."""
    _b, k, _nu = knots.shape
    pos = np.linspace(0.0, k - 1.0, n)
    left = np.minimum(pos.astype(int), k - 2)
    frac = (pos - left)[None, :, None]
    return knots[:, left] * (1 - frac) + knots[:, left + 1] * frac


def rate_limit(u: np.ndarray, u_prev: np.ndarray, du_low: np.ndarray, du_high: np.ndarray):
    """``u`` ``(B, n, nu)`` made to respect per-step change bounds, starting from ``u_prev``:
    each step moves toward its target as far as the bounds allow."""
    out = np.empty_like(u)
    last = np.broadcast_to(u_prev, (u.shape[0], u.shape[2]))
    for j in range(u.shape[1]):
        last = last + np.clip(u[:, j] - last, du_low, du_high)
        out[:, j] = last
    return out


@dataclass(frozen=True)
class Candidate:
    """A sampled input sequence with the exact robustness (penalised score) of its rollout."""

    score: float
    inputs: np.ndarray  # (n_free, nu)
    feasible: bool  # inside the state bounds


def cross_entropy(
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    low: np.ndarray,
    high: np.ndarray,
    n: int,
    settings: SearchSettings,
    rng: np.random.Generator,
    *,
    target: float,
    out_of_time: Callable[[], bool],
    seeds: tuple[np.ndarray, ...] = (),
) -> Candidate:
    """Cross-entropy maximisation of ``evaluate`` over knot inputs within ``[low, high]``.

    ``evaluate(u)`` maps input sequences ``(B, n, nu)`` to ``(scores, feasible)``. ``seeds``
    are input sequences ``(n, nu)`` scored in the first population (e.g. the local solution).
    Stops at ``target``, after the iteration cap, after ``patience`` iterations without
    improvement or when ``out_of_time()``. Returns the best candidate seen.
    """
    nu = low.shape[0]
    k = min(settings.knots, n) if n >= 2 else 2
    mean = np.broadcast_to((low + high) / 2, (k, nu)).copy()
    std = np.broadcast_to((high - low) / 2, (k, nu)).copy()
    n_elite = max(2, int(settings.elite * settings.samples))
    best: Candidate | None = None
    stale = 0
    for it in range(settings.iterations):
        knots = np.clip(mean + std * rng.standard_normal((settings.samples, k, nu)), low, high)
        u = knot_inputs(knots, n)
        if it == 0 and seeds:
            u = np.concatenate([np.stack(seeds), u])
            knots = np.concatenate([np.stack([_fit_knots(s, k) for s in seeds]), knots])
        scores, feasible = evaluate(u)
        order = np.argsort(-scores)
        top = order[0]
        if best is None or scores[top] > best.score + 1e-9:
            best, stale = Candidate(float(scores[top]), u[top], bool(feasible[top])), 0
        else:
            stale += 1
        elite = knots[order[:n_elite]]
        a = settings.smoothing
        mean = (1 - a) * mean + a * elite.mean(axis=0)
        std = (1 - a) * std + a * elite.std(axis=0)
        if best.score >= target or stale >= settings.patience or out_of_time():
            break
    return best


def _fit_knots(u: np.ndarray, k: int) -> np.ndarray:
    """Knots ``(k, nu)`` sampled from an input sequence, so a seed joins the elite statistics."""
    idx = np.round(np.linspace(0, u.shape[0] - 1, k)).astype(int)
    return u[idx]
