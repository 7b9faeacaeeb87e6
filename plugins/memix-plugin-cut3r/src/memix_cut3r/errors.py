"""The CUT3R plugin's user-facing error and the checks shared by checkpoint reading and
weight loading (file present, a ``.pth`` where safetensors is needed, non-finite tensors)."""

from __future__ import annotations

import os
from pathlib import Path

import torch
from memix.errors import MemixError

__all__ = [
    "CheckpointError",
    "CheckpointNotFoundError",
    "existing_file",
    "non_finite_tensors",
    "non_finite_text",
    "not_safetensors",
]


class CheckpointError(MemixError, ValueError):
    """A checkpoint cannot be read, converted or loaded (the message says why; the ``memix``
    CLI prints it without a traceback)."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """A checkpoint or snapshot path that does not exist or is a folder (also a
    ``FileNotFoundError``, as torch / safetensors raised before these checks)."""


_PICKLE_MAGIC = (b"PK\x03\x04", b"\x80")  # torch.save zip archive, legacy pickle protocol


def existing_file(path: str | os.PathLike[str], what: str = "file") -> None:
    """Raise :class:`CheckpointNotFoundError` unless ``path`` is an existing file (a folder is
    named; an empty path, which ``Path`` would read as the current folder, is refused)."""
    if not os.fspath(path):
        raise CheckpointNotFoundError(f"empty path; give the checkpoint {what}")
    path = Path(path)
    if path.is_dir():
        raise CheckpointNotFoundError(f"{path}: is a folder; give the checkpoint {what}")
    if not path.is_file():
        raise CheckpointNotFoundError(f"{path}: no such file")


def not_safetensors(path: Path, why: object) -> CheckpointError:
    """The error for a file safetensors cannot parse (a ``.pth`` gets the conversion hint)."""
    with open(path, "rb") as f:
        head = f.read(4)
    if head.startswith(_PICKLE_MAGIC):
        return CheckpointError(
            f"{path}: is a PyTorch .pth checkpoint, not safetensors; convert it first: "
            f"memix cut3r convert {path} OUT.safetensors"
        )
    return CheckpointError(f"{path}: not a readable safetensors file ({why})")


def non_finite_tensors(sd: dict[str, torch.Tensor]) -> list[str]:
    """Names of the floating-point tensors holding NaN or ±inf (reads every value once)."""
    return [
        k
        for k, v in sd.items()
        if v.is_floating_point() and v.numel() and not bool(torch.isfinite(v).all())
    ]


def non_finite_text(names: list[str]) -> str:
    """The message for the tensors :func:`non_finite_tensors` found (at most five named)."""
    more = f" and {len(names) - 5} more" if len(names) > 5 else ""
    return (
        f"{len(names)} tensor(s) hold NaN or inf values: {', '.join(names[:5])}{more}; the "
        "checkpoint is damaged or comes from a diverged training run"
    )
