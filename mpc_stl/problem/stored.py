"""A built NLP kept on disk beside its compiled library, so that a problem of a known structure
starts without building its graph.

With a compiled library (:mod:`mpc_stl.problem.compiled`) the solver no longer needs the NLP's
SX graph, yet building it took 1 - 2 s of every valet planner's start. What a solve still
needs from a :class:`~mpc_stl.problem.transcription.Built` is its layout, its bounds and the
functions that judge a point (``aux_guess``, ``encoded``, ``costs``, ``objective``). The
library holds those functions, compiled; the layout and the bounds are written once next to
it, under the same name, as one ``.npz`` of plain arrays (no pickles). A file that is missing,
damaged or of another format is ignored, and the graph is built as before.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_stl.atomic import write_bytes
from mpc_stl.problem.transcription import Built, Layout

JUDGES = ("aux_guess", "encoded", "costs", "objective")  # the Built's functions kept
_SLICES = ("p_uprev", "p_means", "p_prec")


def built_path(library: Path) -> Path:
    """Where the layout and bounds of ``library``'s NLP are kept."""
    return library.with_suffix(".npz")


def save_built(built: Built, path: Path) -> None:
    """``built``'s layout and bounds into ``path`` (atomically)."""
    lay = built.layout
    names = list(lay.p_signals)
    arrays = {
        "lbz": built.lbz,
        "ubz": built.ubz,
        "lbg": built.lbg,
        "ubg": built.ubg,
        "sizes": np.array([lay.nx, lay.nu, lay.N, lay.n_aux, lay.n_slacks]),
        "slices": np.array([[getattr(lay, s).start, getattr(lay, s).stop] for s in _SLICES]),
        "signal_names": np.array(names, dtype=str).reshape(len(names)),
        "signal_slices": np.array(
            [[lay.p_signals[n].start, lay.p_signals[n].stop] for n in names], dtype=int
        ).reshape(len(names), 2),
        "du_rows": np.array(
            [] if built.du_rows is None else [built.du_rows.start, built.du_rows.stop]
        ),
        "description": np.array(built.description),
        "k": np.array(built.k),
    }
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, buffer.getvalue())


def load_built(library: Path) -> Built | None:
    """The :class:`Built` of the compiled ``library``: its judges from the library, its
    layout and bounds from :func:`built_path` (its ``nlp`` None: not built); None when either
    is missing or unreadable."""
    try:
        with np.load(built_path(library), allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        sizes = [int(v) for v in arrays["sizes"]]
        slices = [slice(int(a), int(b)) for a, b in arrays["slices"]]
        signals = {
            str(name): slice(int(a), int(b))
            for name, (a, b) in zip(arrays["signal_names"], arrays["signal_slices"], strict=True)
        }
        du = [int(v) for v in arrays["du_rows"]]
        judges = {name: ca.external(name, str(library)) for name in JUDGES}
        return Built(
            nlp=None,
            layout=Layout(*sizes, signals, *slices),
            lbz=arrays["lbz"],
            ubz=arrays["ubz"],
            lbg=arrays["lbg"],
            ubg=arrays["ubg"],
            du_rows=slice(*du) if du else None,
            description=str(arrays["description"]),
            k=float(arrays["k"]),
            **judges,
        )
    except (OSError, EOFError, KeyError, ValueError, TypeError, RuntimeError, zipfile.BadZipFile):
        return None
