"""An input limit indexed by where the state is along a path, not by time.

A limit worked out along a path (the occlusion-aware speed of :mod:`mpc_stl.occlusion`) belongs
to places: read per sample, it holds only while the plan is where the path was at that sample,
and a slower plan is somewhere else. :class:`ArcLengthLimit` keeps it a function of arc length:
at step ``k`` the input is wanted at most ``L(sigma_k)``, where

- ``L`` is a uniform cubic B-spline over arc length (knots ``spacing`` apart on
  ``[0, length]``), its coefficients a per-solve parameter: smooth (C2), so the NLP's penalty
  has no kinks for the solver to chatter on, and changed without a rebuild;
- ``sigma_k`` is the arc length of sample ``k``'s position projected on the path's tangent at
  the path's own sample ``k`` (exact along straight stretches; a curved path is re-read by the
  caller at the plan it gets).

Each sample reads the spline through a window of ``window`` coefficients around its own arc
length on the path (a gather over all coefficients would cost every derivative evaluation
thousands of operations per sample); beyond its window a sample reads the window's edge, so a
plan that moves farther than half a window from the path at some sample is to be re-read
along the new plan (the ``nlp`` planner does).

:meth:`ArcLengthLimit.coefficients` turns a limit evaluated along a path into the spline's
coefficients. Each is the lowest value sampled on its basis function's support, so the spline
lies below the sampled limit everywhere (a B-spline at ``sigma`` is a convex combination of
the coefficients whose support holds ``sigma``). :meth:`ArcLengthLimit.signals` turns a path
and coefficients into the solve's parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_stl.errors import ProblemError
from mpc_stl.validate import number

PARTS = ("s", "x", "y", "tx", "ty")  # per sample: the path's arc length, point and unit tangent


@dataclass(frozen=True)
class ArcLengthLimit:
    """A limit on one input that is a smooth function of arc length along a path given per
    solve (see the module docstring). ``name`` prefixes its parameters: ``name`` holds each
    sample's window of coefficients, ``name.start`` the arc length where the window starts,
    ``name.s``, ``name.x``, ``name.y``, ``name.tx``, ``name.ty`` the path per sample;
    ``position`` names the states that hold the position."""

    name: str
    spacing: float
    length: float
    window: int = 32
    position: tuple[str, str] = ("x", "y")

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ProblemError(f"ArcLengthLimit name must be a non-empty string, got {self.name!r}")
        number(self.spacing, "ArcLengthLimit spacing", positive=True)
        number(self.length, "ArcLengthLimit length", positive=True)
        if self.length / self.spacing > 100_000:
            raise ProblemError(
                f"ArcLengthLimit has {self.length / self.spacing:.0f} knots (length "
                f"{self.length:g} m / spacing {self.spacing:g} m); at most 100000"
            )
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 4:
            raise ProblemError(
                f"ArcLengthLimit window must be an integer >= 4, got {self.window!r}"
            )

    @property
    def n_knots(self) -> int:
        """Knots ``0, spacing, ..., >= length`` (at least a window's worth)."""
        return max(int(np.ceil(self.length / self.spacing - 1e-9)) + 1, self.window - 2)

    @property
    def n_coefficients(self) -> int:
        """One coefficient per knot and one beyond each end."""
        return self.n_knots + 2

    def parameter_sizes(self, n_samples: int) -> dict[str, int]:
        """The known signals this limit reads per solve and their lengths."""
        sizes = {self.name: self.window * n_samples, f"{self.name}.start": n_samples}
        return sizes | {f"{self.name}.{part}": n_samples for part in PARTS}

    # ------------------------------------------------------------------ in the NLP
    def expression(self, positions: ca.SX, signals: dict[str, ca.SX]) -> ca.SX:
        """The limit at positions ``(2, m)`` of samples ``0..m-1`` (a column of ``m``)."""
        m, w = positions.shape[1], self.window
        part = {p: signals[f"{self.name}.{p}"][:m] for p in (*PARTS, "start")}
        sigma = (
            part["s"]
            + part["tx"] * (positions[0, :].T - part["x"])
            + part["ty"] * (positions[1, :].T - part["y"])
        )
        t = ca.fmin(ca.fmax((sigma - part["start"]) / self.spacing, 0.0), (w - 3) * (1 - 1e-12))
        i = ca.floor(t)  # the knot interval in the window (no derivative: a lookup)
        coefficients = ca.reshape(signals[self.name][: w * m], w, m)
        out = ca.SX.zeros(m, 1)
        for shift, b in enumerate(_basis(t - i)):  # coefficient i + shift of each sample's window
            picked = ca.SX.zeros(m, 1)
            for j in range(shift, w - 3 + shift):
                picked += coefficients[j, :].T * (i == j - shift)
            out += b * picked
        return out

    # ------------------------------------------------------------------ per solve
    def coefficients(
        self,
        points: np.ndarray,
        headings: np.ndarray,
        limit: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    ) -> np.ndarray:
        """The spline's coefficients for ``limit(x, y, heading)`` (vectorised) read at every
        knot along the path through ``points`` ``(n, 2)`` with ``headings`` ``(n,)`` (rad)
        (beyond its end: straight on along its last heading)."""
        points, headings, whole = _path(points, headings)
        knots = self.spacing * np.arange(self.n_knots)
        beyond = np.maximum(knots - whole[-1], 0.0)
        heading = np.interp(knots, whole, headings)
        x = np.interp(knots, whole, points[:, 0]) + beyond * np.cos(heading)
        y = np.interp(knots, whole, points[:, 1]) + beyond * np.sin(heading)
        values = np.asarray(limit(x, y, heading), dtype=float)
        # coefficient a (knot a - 1) reaches from knot a - 3 to knot a + 1: the lowest value
        # sampled there (clipped to the knots)
        padded = np.concatenate([np.full(3, values[0]), values, np.full(3, values[-1])])
        return np.lib.stride_tricks.sliding_window_view(padded, 5).min(axis=1)

    def signals(
        self, points: np.ndarray, headings: np.ndarray, coefficients: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The parameters for a path through ``points`` ``(n, 2)`` with ``headings`` ``(n,)``
        (rad) and the spline's ``coefficients``: each sample's window centred on its own arc
        length along the path."""
        points, headings, whole = _path(points, headings)
        w = self.window
        first = np.floor(whole / self.spacing).astype(int) - (w - 3) // 2
        first = np.clip(first, 0, self.n_coefficients - w)
        rows = first[:, None] + np.arange(w)
        return {
            self.name: np.asarray(coefficients, dtype=float)[rows].ravel(),
            f"{self.name}.start": first * self.spacing,
            f"{self.name}.s": whole,
            f"{self.name}.x": points[:, 0],
            f"{self.name}.y": points[:, 1],
            f"{self.name}.tx": np.cos(headings),
            f"{self.name}.ty": np.sin(headings),
        }

    def values(self, coefficients: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """The spline at arc lengths ``sigma`` (numpy; what every window reads inside it)."""
        top = (self.n_knots - 1) * self.spacing
        t = np.clip(np.asarray(sigma, dtype=float), 0.0, top * (1 - 1e-12)) / self.spacing
        i = np.floor(t).astype(int)
        c = np.asarray(coefficients, dtype=float)
        return sum(c[i + shift] * b for shift, b in enumerate(_basis(t - i)))


def _basis(u):
    """The four uniform cubic B-spline basis functions at ``u`` in ``[0, 1)`` of a knot
    interval, for the coefficients of knots ``i - 1 .. i + 2`` (numpy or CasADi)."""
    return (
        (1 - u) ** 3 / 6,
        (3 * u**3 - 6 * u**2 + 4) / 6,
        (-3 * u**3 + 3 * u**2 + 3 * u + 1) / 6,
        u**3 / 6,
    )


def arc_length(points: np.ndarray) -> np.ndarray:
    """The arc length at each of ``points`` ``(n, 2)`` along the polyline through them."""
    points = np.asarray(points, dtype=float)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])


def _path(points, headings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points and unwrapped headings as float arrays, and the arc length at each point."""
    points = np.asarray(points, dtype=float)
    return points, np.unwrap(np.asarray(headings, dtype=float)), arc_length(points)
