"""Input checks shared by fitting, reproduction and loading: one clear ``HSMMError`` each."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hsmm.errors import HSMMError


def check_demos(demos: Sequence[np.ndarray], n_states: int) -> list[np.ndarray]:
    """Demonstrations as a list of finite ``(T_i, D)`` float arrays with ``T_i >= n_states``."""
    if isinstance(demos, np.ndarray) and demos.ndim == 2:
        raise HSMMError("demos must be a list of (T, D) arrays; wrap a single demo in a list")
    try:
        items = list(demos)
    except TypeError as err:
        raise HSMMError(
            f"demos must be a list of (T, D) arrays, got {type(demos).__name__}"
        ) from err
    if not items:
        raise HSMMError("no demonstrations given (demos is empty)")
    out = []
    for i, demo in enumerate(items):
        try:
            arr = np.asarray(demo, dtype=float)
        except (TypeError, ValueError) as err:
            raise HSMMError(f"demo {i} is not a numeric array: {err}") from err
        if arr.ndim != 2 or arr.shape[1] < 1:
            raise HSMMError(f"demo {i} must be a 2-D array (T, D), got shape {arr.shape}")
        if out and arr.shape[1] != out[0].shape[1]:
            raise HSMMError(
                f"demo {i} has D={arr.shape[1]} columns but demo 0 has D={out[0].shape[1]}"
            )
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise HSMMError(f"demo {i} has non-finite values (NaN/inf) at row {bad[0]}")
        if arr.shape[0] < n_states:
            raise HSMMError(f"demo {i} has {arr.shape[0]} samples, fewer than n_states={n_states}")
        out.append(arr)
    return out


def check_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """A finite float array of exactly ``shape`` (a new, writable copy)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise HSMMError(f"{name} is not a numeric array: {err}") from err
    if arr.shape != shape:
        raise HSMMError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise HSMMError(f"{name} has non-finite values")
    return arr


def check_stochastic(name: str, arr: np.ndarray, allow_zero_rows: bool) -> None:
    """Non-negative rows summing to 1 (or to 0 where ``allow_zero_rows``: terminal states)."""
    if (arr < 0).any():
        raise HSMMError(f"{name} has negative probabilities")
    sums = np.atleast_1d(arr.sum(axis=-1))
    ok = np.isclose(sums, 1.0, atol=1e-8) | (allow_zero_rows & np.isclose(sums, 0.0))
    if not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        raise HSMMError(f"{name} row {row} sums to {sums[row]:.6g}, not 1")


def check_observation(name: str, value: object, n_features: int) -> np.ndarray:
    """One finite observation vector of length ``n_features``."""
    return check_array(name, np.ravel(np.asarray(value, dtype=float)), (n_features,))
