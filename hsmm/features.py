"""Pose features without the +-pi jump of the heading.

Fit the HSMM (and track) on ``(x, y, cos theta, sin theta)``: a Gaussian over an angle that
wraps at +-pi would put two far-apart clusters in one state, and averaging cos/sin is exact for
any heading. ``features_to_pose`` maps means back with ``atan2``. ``unwrap_heading`` is the
alternative for a 3-D model when headings stay within one turn of the start.
"""

from __future__ import annotations

import numpy as np

from hsmm.errors import HSMMError


def _poses(value: object, width: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape[-1:] != (width,):
        raise HSMMError(f"{name} must have {width} columns, got shape {arr.shape}")
    return arr


def pose_to_features(xy_theta: np.ndarray) -> np.ndarray:
    """``(..., 3)`` poses ``(x, y, theta)`` -> ``(..., 4)`` features ``(x, y, cos, sin)``."""
    p = _poses(xy_theta, 3, "xy_theta")
    return np.concatenate([p[..., :2], np.cos(p[..., 2:]), np.sin(p[..., 2:])], axis=-1)


def features_to_pose(features: np.ndarray) -> np.ndarray:
    """``(..., 4)`` features ``(x, y, cos, sin)`` -> ``(..., 3)`` poses, theta in ``(-pi, pi]``."""
    f = _poses(features, 4, "features")
    return np.concatenate([f[..., :2], np.arctan2(f[..., 3:], f[..., 2:3])], axis=-1)


def unwrap_heading(xy_theta: np.ndarray) -> np.ndarray:
    """``(T, 3)`` poses with the heading made continuous in time (no 2 pi jumps)."""
    p = _poses(xy_theta, 3, "xy_theta").copy()
    p[..., 2] = np.unwrap(p[..., 2], axis=0)
    return p
