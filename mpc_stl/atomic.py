"""The one way files are written in place: into a temporary file next to the target, synced,
then renamed over it. A reader never sees a torn file, and an interrupted or failed write
leaves neither a partial target nor the temporary file behind. (``results.write_run`` stages a
whole run folder the same way, by renaming the folder.)"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # matplotlib is imported by whoever draws, not by every writer
    from matplotlib.figure import Figure


def new_sibling(path: Path, suffix: str, directory: bool = False) -> Path:
    """A new hidden file (or folder) next to ``path``, created with the mode a plain ``open``
    (``mkdir``) gives: the kernel applies the umask, which is never read or changed here
    (``tempfile`` makes private ones, and changing the umask would race other threads)."""
    path = Path(path)
    for _ in range(100):
        name = path.parent / f".{path.name}.{secrets.token_hex(4)}{suffix}"
        try:
            if directory:
                name.mkdir(0o777)
            else:
                os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return name
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name next to {path}")


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder to write; renamed onto ``path`` when the block
    ends without an error, removed in every case."""
    path = Path(path)
    tmp = new_sibling(path, ".partial")
    try:
        yield tmp
        with tmp.open("rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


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
