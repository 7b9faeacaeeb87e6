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
