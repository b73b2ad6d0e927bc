"""The one way files are written in place: into a temporary file next to the target, synced,
then renamed over it. A reader never sees a torn file, and an interrupted or failed write
leaves neither a partial target nor the temporary file behind. (``results.write_run`` stages a
whole run folder the same way, by renaming the folder.)"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # matplotlib is imported by whoever draws, not by every writer
    from matplotlib.figure import Figure


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder to write; renamed onto ``path`` when the block
    ends without an error, removed in every case."""
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    tmp.chmod(0o666 & ~umask())  # mkstemp makes it private; the target gets open()'s mode
    try:
        yield tmp
        with tmp.open("rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def umask() -> int:
    """The process's file-mode creation mask (read without changing it for good)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: Path, text: str) -> None:
    """``text`` (UTF-8, newlines as given) into ``path``, atomically."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="")


def write_bytes(path: Path, data: bytes) -> None:
    """``data`` into ``path``, atomically."""
    with replacing(path) as tmp:
        tmp.write_bytes(data)


def save_figure(figure: Figure, path: Path, **savefig) -> None:
    """``figure`` into ``path`` (format from its suffix), atomically."""
    path = Path(path)
    with replacing(path) as tmp:
        figure.savefig(tmp, format=path.suffix.lstrip("."), **savefig)
