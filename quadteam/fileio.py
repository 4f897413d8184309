"""Atomic file writes: a reader (or a resumed run) sees the old file or the new one, never half.

Every file the trainer, evaluator and sweep write goes through these: the
bytes go to a temporary file in the same directory (so the rename stays on
one filesystem), are flushed and fsynced, and then ``os.replace`` swaps the
file in.  A process killed mid-write leaves the previous file intact and, at
worst, a stray ``.<name>.*.tmp`` beside it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success it is fsynced and replaces ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would make the file private
    try:
        yield tmp
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(directory: Path) -> None:
    # The rename itself is durable only once the directory entry is synced.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        f.write(data)
        f.flush()


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_savez_compressed(path: str | os.PathLike, **arrays: Any) -> None:
    """``np.savez_compressed`` to ``path`` (which should end in ``.npz``), atomically."""
    # A file object, not a name: np.savez would append ".npz" to the temporary name.
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        np.savez_compressed(f, **arrays)
        f.flush()


def save_figure(fig: Any, path: str | os.PathLike, dpi: int) -> Path:
    """A matplotlib figure to ``path``, atomically; a PNG as a 256-colour palette
    image.  A plot's flat colours and anti-aliased lines lose nothing a reader
    sees, and the file is about a third of matplotlib's RGBA PNG (118 kB ->
    40 kB for a run's learning curves): figures are committed under results/,
    whose size every clone pays.  Another suffix (.svg, .pdf) is saved as is."""
    import io

    path = Path(path)
    fmt = (path.suffix[1:] or "png").lower()
    if fmt != "png":
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
        return path
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    atomic_write_bytes(path, quantize_png(buf.getvalue()))
    return path


def quantize_png(data: bytes, colors: int = 256) -> bytes:
    """PNG bytes as a palette PNG of at most ``colors`` colours (median cut)."""
    import io

    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        rgba = im.convert("RGBA")
    # Onto white, so a transparent figure (savefig.transparent) reads as one.
    rgb = Image.alpha_composite(Image.new("RGBA", rgba.size, "white"), rgba).convert("RGB")
    out = io.BytesIO()
    rgb.quantize(colors=colors, method=Image.Quantize.MEDIANCUT).save(
        out, format="PNG", optimize=True
    )
    return out.getvalue()


def remove_stray_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Deletes the ``.<name>.*.tmp`` files a killed writer left in ``directory``.

    Only for a directory this process owns (a claimed run directory): another
    writer's temporary file is in use until its rename.
    """
    removed = []
    for tmp in Path(directory).glob(".*.tmp"):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed
