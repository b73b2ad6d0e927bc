"""Figure of demonstrations, state Gaussians (ellipses) and a reproduction, like the paper's
Fig. 1a. Uses a bare ``Figure`` with the Agg canvas, so the global pyplot backend is untouched."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from hsmm.errors import HSMMError
from hsmm.model import HSMM


def plot_model(
    model: HSMM,
    demos: Sequence[np.ndarray],
    reproduction: np.ndarray | None = None,
    *,
    dims: tuple[int, int] = (0, 1),
    n_std: float = 2.0,
    title: str | None = None,
) -> Figure:
    """Demos (grey), each state's ``n_std`` ellipse in ``dims`` (red, numbered) and an optional
    reproduction ``(T, >= max(dims)+1)`` (blue). Save with ``fig.savefig(path)``."""
    i, j = dims
    if max(i, j) >= model.n_features_in_ or i == j:
        raise HSMMError(f"dims {dims} must be two different features of {model.n_features_in_}")
    fig = Figure(figsize=(6, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k, demo in enumerate(demos):
        ax.plot(
            demo[:, i], demo[:, j], color="0.6", lw=1, label="demonstrations" if k == 0 else None
        )
    sub = model.covariances_[:, [i, j]][:, :, [i, j]]
    vals, vecs = np.linalg.eigh(sub)
    angles = np.degrees(np.arctan2(vecs[:, 1, 1], vecs[:, 0, 1]))
    for k in np.flatnonzero(~model.skipped_):
        width, height = 2 * n_std * np.sqrt(np.maximum(vals[k, ::-1], 0.0))
        centre = model.means_[k, [i, j]]
        ax.add_patch(
            Ellipse(centre, width, height, angle=angles[k], fc=(1, 0, 0, 0.15), ec="red", lw=1)
        )
        ax.annotate(str(k), centre, ha="center", va="center", fontsize=8, color="darkred")
    if reproduction is not None:
        rep = np.asarray(reproduction)
        ax.plot(rep[:, i], rep[:, j], color="tab:blue", lw=2, label="reproduction")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"feature {i}")
    ax.set_ylabel(f"feature {j}")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return fig
