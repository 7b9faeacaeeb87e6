"""Reading a model's weights from a safetensors file, with errors that name the file."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from memix.errors import InputError, InputFileNotFoundError

if TYPE_CHECKING:
    from torch import Tensor, nn

__all__ = ["read_state_dict"]


def read_state_dict(path: str, model: nn.Module, what: str) -> dict[str, Tensor]:
    """The tensors of the safetensors file ``path``, checked against ``model``'s state dict
    (names, shapes, dtypes, finiteness).

    ``what`` names what the file must fit in the message, e.g. ``"toy config 'toy-tiny'"``.

    Raises:
        InputFileNotFoundError: ``path`` is empty, a folder or missing.
        InputError: not a readable safetensors file, or it does not fit ``model`` (every
            mismatch listed, the first ten shown).
    """
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not path:
        raise InputFileNotFoundError("--weights: empty path; give a .safetensors weights file")
    p = Path(path)
    if p.is_dir():
        raise InputFileNotFoundError(f"--weights {path}: is a folder; give a .safetensors file")
    if not p.is_file():
        raise InputFileNotFoundError(f"--weights {path}: no such file")
    try:
        sd = load_file(str(p))
    except (SafetensorError, OSError) as exc:
        raise InputError(f"--weights {path}: not a readable safetensors file: {exc}") from exc
    want = model.state_dict()
    problems = [f"missing {k}" for k in want if k not in sd]
    problems += [f"unexpected {k}" for k in sd if k not in want]
    for k, v in want.items():
        got = sd.get(k)
        if got is None:
            continue
        if got.shape != v.shape or got.dtype != v.dtype:
            problems.append(
                f"{k}: file {got.dtype} {tuple(got.shape)} vs model {v.dtype} {tuple(v.shape)}"
            )
        elif got.is_floating_point() and not bool(torch.isfinite(got).all()):
            problems.append(f"{k}: has NaN or inf values")
    if problems:
        shown = "; ".join(problems[:10]) + (
            f"; … {len(problems) - 10} more" if len(problems) > 10 else ""
        )
        raise InputError(f"--weights {path}: does not fit {what}: {shown}")
    return sd
