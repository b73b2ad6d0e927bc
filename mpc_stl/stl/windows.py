"""Vectorised window kernels for STL robustness traces.

Two families: exact min/max kernels (scipy's O(n) van Herk filters, ufunc accumulations, and a
clamp-composition scan for until, O(n log w)), and generic kernels that apply any m-ary
reduction ``reduce(values, valid)`` along the last axis of a 2-D block of windows, used by the
smooth and Varnai semantics. Every kernel is vectorised over time; Python loops only run over
window offsets, doubling steps or memory chunks, never over samples.

Conventions: windows look forward, ``x[t + lo .. t + hi]``; ``hi=None`` means up to the last
sample. A kernel returns one value per ``t`` whose window fits in ``x``. The exact kernels work
along the last axis, so a ``(B, n)`` block of signals is evaluated as ``B`` traces at once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from mpc_stl.errors import SignalError
from mpc_stl.validate import MAX_WINDOW_WORK

Reducer = Callable[[np.ndarray, np.ndarray | None], np.ndarray]
"""Reduces the last axis of ``values``; ``valid`` (same shape, bool) masks out padding."""

CHUNK = 1 << 22
"""Largest number of window elements materialised at once by the generic kernels."""

# --------------------------------------------------------------------------- exact kernels


def sliding_extreme(x: np.ndarray, width: int, take_max: bool) -> np.ndarray:
    """``min`` (or ``max``) of ``x[..., t : t + width]`` for ``t = 0 .. n - width``."""
    filt = maximum_filter1d if take_max else minimum_filter1d
    out = filt(x, width, axis=-1, origin=-(width // 2), mode="nearest")
    return out[..., : x.shape[-1] - width + 1]


def suffix_extreme(x: np.ndarray, take_max: bool) -> np.ndarray:
    """``min`` (or ``max``) of ``x[..., t:]`` for every ``t``."""
    ufunc = np.maximum if take_max else np.minimum
    return ufunc.accumulate(x[..., ::-1], axis=-1)[..., ::-1]


def window_extreme(x: np.ndarray, lo: int, hi: int | None, take_max: bool) -> np.ndarray:
    """Exact ``min``/``max`` of ``x[..., t + lo .. t + hi]`` (``hi=None``: to the end)."""
    if hi is None:
        return suffix_extreme(x[..., lo:], take_max)
    return sliding_extreme(x[..., lo:], hi - lo + 1, take_max)


def _compose(outer: tuple, inner: tuple) -> tuple:
    """Clamp ``[L1, H1]`` after clamp ``[L2, H2]`` is the clamp ``[clip(L2), clip(H2)]``."""
    lo1, hi1 = outer
    lo2, hi2 = inner
    return np.clip(lo2, lo1, hi1), np.clip(hi2, lo1, hi1)


def until_extreme(p: np.ndarray, q: np.ndarray, lo: int, hi: int | None) -> np.ndarray:
    """Exact ``max_{j in [lo, hi]} min(q[t+j], min(p[t .. t+j-1]))`` (``hi=None``: to the end).

    Each step ``f_i(x) = max(q_i, min(p_i, x))`` is a clamp to ``[q_i, max(p_i, q_i)]``; the
    ``[0, w]`` until at ``t`` is ``f_t o ... o f_{t+w}`` applied to ``-inf``, i.e. the lower end
    of the composed clamp. Clamps compose associatively, so windows of exactly ``w + 1`` steps
    come from binary lifting and suffixes from a doubling scan: ``O(n log w)`` vectorised work.
    A lower bound ``lo > 0`` factors out as ``min(min(p[t .. t+lo-1]), U_[0, hi-lo](t + lo))``.
    """
    step = (q, np.maximum(p, q))
    if hi is None:
        lower = _suffix_compose(step)[0][..., lo:]
    else:
        lower = _window_compose(step, hi - lo + 1)[0][..., lo:]
    if lo == 0:
        return lower
    n = lower.shape[-1]
    return np.minimum(sliding_extreme(p, lo, take_max=False)[..., :n], lower)


def _window_compose(step: tuple, width: int) -> tuple:
    """Compositions ``f_t o ... o f_{t+width-1}`` for every ``t`` by binary lifting."""
    n = step[0].shape[-1]
    block, size = step, 1
    acc, acc_len = None, 0
    remaining = width
    while remaining:
        if remaining & 1:
            if acc is None:
                acc = block
            else:
                m = n - acc_len - size + 1
                acc = _compose(
                    (acc[0][..., :m], acc[1][..., :m]),
                    (block[0][..., acc_len:], block[1][..., acc_len:]),
                )
            acc_len += size
        remaining >>= 1
        if remaining:
            m = block[0].shape[-1] - size
            block = _compose(
                (block[0][..., :m], block[1][..., :m]),
                (block[0][..., size:], block[1][..., size:]),
            )
            size *= 2
    return acc


def _suffix_compose(step: tuple) -> tuple:
    """Compositions ``f_t o ... o f_{n-1}`` for every ``t`` by a Hillis-Steele doubling scan."""
    lo, hi = (a.copy() for a in step)
    n, shift = lo.shape[-1], 1
    while shift < n:
        new_lo, new_hi = _compose(
            (lo[..., :-shift], hi[..., :-shift]), (lo[..., shift:], hi[..., shift:])
        )
        lo[..., :-shift], hi[..., :-shift] = new_lo, new_hi
        shift *= 2
    return lo, hi


# --------------------------------------------------------------------------- generic kernels


def _check_work(work: float, what: str) -> None:
    """Refuse, before any allocation, a generic window reduction that would take too long."""
    if work > MAX_WINDOW_WORK:
        raise SignalError(
            f"too much to evaluate: {what} reduces {work:.3g} window values; the limit is "
            f"{MAX_WINDOW_WORK:.3g} (use the space semantics, or shorter windows or signals)"
        )


def window_reduce(x: np.ndarray, lo: int, hi: int | None, reduce: Reducer) -> np.ndarray:
    """``reduce`` over ``x[t + lo .. t + hi]`` (``hi=None``: to the end) for every ``t``."""
    x = x[lo:]
    n = len(x)
    width = n if hi is None else hi - lo + 1
    _check_work(float(max(n, 0)) * width / (2 if hi is None else 1), "a temporal operator")
    if hi is not None:
        view = sliding_window_view(x, hi - lo + 1)
        rows = max(1, CHUNK // view.shape[1])
        return np.concatenate([reduce(view[i : i + rows], None) for i in range(0, len(view), rows)])
    out = np.empty(n)
    rows = max(1, CHUNK // n)
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        block = np.broadcast_to(x[start:], (stop - start, n - start))
        valid = np.arange(n - start)[None, :] >= np.arange(stop - start)[:, None]
        out[start:stop] = reduce(block, valid)
    return out


def until_reduce(
    p: np.ndarray,
    q: np.ndarray,
    lo: int,
    hi: int | None,
    inner: Reducer,
    outer: Reducer,
) -> np.ndarray:
    """``outer_{j in [lo, hi]} inner(q[t+j], p[t], ..., p[t+j-1])`` for every ``t``.

    The inner reduction is one flat m-ary reduction over ``j + 1`` values; ``hi=None`` runs
    ``j`` to the last sample (fewer offsets near the end, masked). Cost ``O(n w^2)``.
    """
    n = len(p)
    last = n - 1 if hi is None else hi
    n_out = n - (lo if hi is None else hi)
    _check_work(float(max(n_out, 0)) * (last - lo + 1) * (last + 2) / 2, "an until")
    terms = np.empty((n_out, last - lo + 1))
    valid = np.zeros(terms.shape, dtype=bool) if hi is None else None
    for j in range(lo, last + 1):
        m = min(n_out, n - j)
        block = q[j : j + m, None]
        if j:
            block = np.concatenate([block, sliding_window_view(p, j)[:m]], axis=1)
        terms[:m, j - lo] = inner(block, None)
        if valid is not None:
            valid[:m, j - lo] = True
    return outer(terms, valid)
