"""Atomic file output: write to a temporary file in the target folder, then ``os.replace``.

A reader (or a resumed run) therefore sees either the previous complete file or the new complete
file, never a partial one. Temporary files are named ``.<name>.<random>.tmp`` and removed on error;
the result gets the permissions ``open()`` would give it (:func:`match_umask`). The one
implementation of atomic output in memix: the evaluation outputs, the resume state, converted
checkpoints, stream snapshots, :func:`memix.metrics.trajectory_io.write_tum` and
:mod:`memix.diagnostics_io` use it (``memix_stream``, a lower layer, has its own in the recorder).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_path", "atomic_write", "match_umask", "write_bytes", "write_json", "write_text"]


def match_umask(path: str | os.PathLike[str]) -> None:
    """Give ``path`` the mode ``open()`` would have created it with (``0o666 & ~umask``).

    ``tempfile.mkstemp`` creates its file with mode 0600 whatever the umask, so a result
    written through a temp file would otherwise be readable by its owner only."""
    mask = os.umask(0o022)  # the umask can only be read by setting it
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    Use it for writers that want a file name (safetensors, MCAP, matplotlib).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        match_umask(tmp_path)
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file for writing (``"w"`` or ``"wb"``); it replaces ``path`` on success."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode) as f:
        yield f
        f.flush()
        os.fsync(f.fileno())


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_write(path) as f:
        f.write(text)


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented JSON (keys in insertion order, NaN allowed) atomically."""
    write_text(path, json.dumps(obj, indent=1) + "\n")
