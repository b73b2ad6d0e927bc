"""Save / load the model parameters as a NumPy ``.npz`` archive (no pickle)."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from hsmm.errors import HSMMError

FORMAT = "hsmm-npz-1"


def write_params(path: str | os.PathLike, params: dict[str, np.ndarray]) -> Path:
    """Write ``params`` with a format tag; the file appears complete or not at all."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, format=np.array(FORMAT), **params)
    tmp.replace(path)
    return path


def read_params(path: str | os.PathLike, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read the arrays named ``keys`` from a file written by ``write_params``."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("a single array, not an archive")
        with data:
            stored = {name: data[name] for name in data.files}
    except FileNotFoundError as err:
        raise HSMMError(f"{path}: no such file") from err
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise HSMMError(f"{path}: not an HSMM .npz file ({err})") from err
    if str(stored.get("format", "")) != FORMAT:
        raise HSMMError(f"{path}: not an HSMM model file (format tag {FORMAT!r} missing)")
    missing = [k for k in keys if k not in stored]
    if missing:
        raise HSMMError(f"{path}: missing entries {', '.join(missing)}")
    return {k: stored[k] for k in keys}
