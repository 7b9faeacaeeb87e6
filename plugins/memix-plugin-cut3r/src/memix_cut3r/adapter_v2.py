"""The adapter API v2 seams of the CUT3R hook file: the pose-memory slot and the prefix read.

* **pose-memory slot** (``pose_memory``, per item ``(local_mem_size, 2·dec_embed_dim)``):
  ``pose_retriever.update_mem`` is wrapped on the instance; its new memory goes through
  ``engine.commit_slot("pose_memory", mem, new_mem)`` and the model then writes the result
  where ``img_mask & update``, as it always does. The model calls ``update_mem`` after the
  state decoder, so the frame's state commit has happened by then.
* **prefix read** (``prefix_read: selected``): while ``dec_blocks[i].cross_attn`` (the image
  stream attending to the state) runs, its ``scaled_dot_product_attention`` call gets the
  additive mask MeMix builds for its pose sparse read: ``finfo.min`` on the unselected state
  keys of the prefix query rows (the pose token), 0 elsewhere, shape [B, 1, 1+N, S].
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from memix.adapter import Removable, UpdateEngine
from memix.slots import StateSlot
from torch import nn
from torch.overrides import TorchFunctionMode

POSE_MEMORY = "pose_memory"


def pose_memory_slot(model: nn.Module) -> StateSlot | None:
    """The pose retriever's local memory as a slot (None for a model without a pose head)."""
    retriever = getattr(model, "pose_retriever", None)
    mem = getattr(retriever, "mem", None)
    if mem is None:
        return None
    return StateSlot(
        POSE_MEMORY,
        tuple(int(d) for d in mem.shape[1:]),
        "pose_retriever.update_mem, after the state commit; kept where not img_mask & update",
    )


def install_pose_memory_seam(model: nn.Module, engine: UpdateEngine) -> Removable:
    """Route the pose retriever's memory write through ``engine.commit_slot``."""
    from memix.patching import patch_method

    def update_mem_seam(original: Any, mem: torch.Tensor, *args: Any, **kwargs: Any) -> Any:
        new_mem = original(mem, *args, **kwargs)
        return engine.commit_slot(POSE_MEMORY, mem, new_mem)

    return patch_method(model.pose_retriever, "update_mem", update_mem_seam)


class _PrefixMaskMode(TorchFunctionMode):
    """Adds the prefix-read mask to the SDPA call of one image-stream cross-attention."""

    def __init__(self, mask_for: Any) -> None:
        super().__init__()
        self.mask_for = mask_for

    def __torch_function__(self, func, types, args=(), kwargs=None):  # type: ignore[override]
        kwargs = dict(kwargs or {})
        if func is F.scaled_dot_product_attention and kwargs.get("attn_mask") is None:
            q = args[0] if args else kwargs["query"]
            k = args[1] if len(args) > 1 else kwargs["key"]
            mask = self.mask_for(q, k)
            if mask is not None:
                if len(args) > 3:
                    args = (*args[:3], mask, *args[4:])
                else:
                    kwargs["attn_mask"] = mask
        return func(*args, **kwargs)


class _Handles:
    def __init__(self, handles: list[Any]) -> None:
        self._handles = handles

    def remove(self) -> None:
        for h in reversed(self._handles):
            h.remove()
        self._handles = []


def install_prefix_read_seam(
    blocks: list[nn.Module], engine: UpdateEngine, num_prefix: int
) -> Removable:
    """Restrict the prefix queries of every image-stream cross-attention in ``blocks``
    (``dec_blocks``) to ``engine.prefix_read_mask()``; nothing changes where it is None."""
    cache: dict[str, Any] = {}

    def mask_for(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor | None:
        keys = engine.prefix_read_mask()
        if keys is None:
            return None
        b, s = keys.shape
        nq = q.shape[-2]
        hit = cache.get("mask")
        if hit is not None and hit[0] is keys and hit[1] == (nq, q.dtype):
            return hit[2]
        if k.shape[-2] != s:
            raise RuntimeError(
                f"prefix read: the image stream's cross-attention has {k.shape[-2]} keys, the "
                f"state has {s} tokens"
            )
        add = torch.zeros(b, nq, s, dtype=q.dtype, device=q.device)
        add[:, :num_prefix, :] = ((~keys).to(q.dtype)[:, None, :] * torch.finfo(q.dtype).min).to(
            q.device
        )
        mask = add.unsqueeze(1)
        cache["mask"] = (keys, (nq, q.dtype), mask)
        return mask

    handles: list[Any] = []
    modes: list[_PrefixMaskMode] = []

    def pre(_m: nn.Module, _args: Any) -> None:
        mode = _PrefixMaskMode(mask_for)
        mode.__enter__()
        modes.append(mode)

    def post(_m: nn.Module, _args: Any, _out: Any) -> None:
        if modes:
            modes.pop().__exit__(None, None, None)

    try:
        for blk in blocks:
            handles.append(blk.cross_attn.register_forward_pre_hook(pre))
            handles.append(blk.cross_attn.register_forward_hook(post, always_call=True))
    except Exception:
        _Handles(handles).remove()
        raise
    return _Handles(handles)
