"""Ablate the pose retriever's memory: its write step becomes the identity, for good.

CUT3R's pose retriever (``LocalMemory``) keeps M memory tokens that every frame writes
(``update_mem``) and every later frame reads (``inquire``) to form its pose query. A
network trained with it can take its pose from that memory instead of from the recurrent
state, and memix's state-update rules never touch the memory, so such a network's poses
barely depend on the rule (docs/experiments.md §4). :func:`ablate_pose_memory` removes
that path without changing the architecture: the residual branches of the two write
blocks (``attn.proj``, ``cross_attn.proj``, ``mlp.fc2``) are set to zero and every
parameter of the write blocks is frozen (``requires_grad = False``, so AdamW neither
updates nor decays them). Then ``update_mem(mem, g, p) == mem`` exactly, in training and
in the plugin's ``Cut3rModel`` with the exported weights: the memory stays at its learned
initial value, the pose query depends on the current frame only, and the pose relative
to the first frame can come only from the state.

:func:`scale_pose_query` (``train.py --pose-query-scale``) shrinks the retriever's read
path instead, so that the pose token it hands the decoder is no longer one large constant.
"""

from __future__ import annotations

import torch
from torch import nn

_RESIDUAL_OUTPUTS = ("attn.proj", "cross_attn.proj", "mlp.fc2")


def ablate_pose_memory(model: nn.Module) -> int:
    """Zero the residual outputs of ``model.pose_retriever.write_blocks`` and freeze them.

    Returns the number of frozen parameters (elements). Idempotent; call it after loading
    weights (``--init`` or ``--resume``), before the first optimiser step.
    """
    frozen = 0
    with torch.no_grad():
        for block in model.pose_retriever.write_blocks:
            for name in _RESIDUAL_OUTPUTS:
                layer = block.get_submodule(name)
                layer.weight.zero_()
                layer.bias.zero_()
            for p in block.parameters():
                p.requires_grad_(False)
                frozen += p.numel()
    return frozen


def pose_memory_is_ablated(state: dict[str, torch.Tensor]) -> bool:
    """Whether a state dict's write blocks have all-zero residual outputs (identity writes)."""
    keys = [
        k
        for k in state
        if k.startswith("pose_retriever.write_blocks.")
        and any(f".{n}." in k for n in _RESIDUAL_OUTPUTS)
    ]
    return bool(keys) and all(not state[k].any() for k in keys)


def scale_pose_query(model: nn.Module, factor: float) -> None:
    """Multiply the residual outputs of ``model.pose_retriever.read_blocks`` by ``factor``.

    The retriever's answer (``inquire``) is the pose token the decoder starts from. In
    ``cut3r-synth-tiny`` it has norm about 68 against 16 for an image token, and 98 % of it
    is one direction shared by every frame, so the decoder's pre-norm blocks see an almost
    constant pose token and add to it an almost constant update: what the frames show
    barely reaches the pose (issue #28). Shrinking the read blocks' contributions shrinks
    that constant (the read path only; the memory writes are untouched). This changes the
    network's function, so it is a starting point for fine-tuning, applied once after
    ``--init``, with ``factor`` in (0, 1].
    """
    if not 0 < factor <= 1:
        raise ValueError(f"pose query scale must be in (0, 1], got {factor}")
    with torch.no_grad():
        for block in model.pose_retriever.read_blocks:
            for name in _RESIDUAL_OUTPUTS:
                layer = block.get_submodule(name)
                layer.weight.mul_(factor)
                layer.bias.mul_(factor)
