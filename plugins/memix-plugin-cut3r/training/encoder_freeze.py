"""Freeze the image encoder for a fine-tune (``train.py --freeze-encoder``, issue #28).

CUT3R's own later training stages (``freeze='encoder'`` in the configs of its 224 linear
and 512 DPT checkpoints, docs in ``cut3r_reference.md``) train the decoders, the pose
retriever and the heads on longer sequences with the ViT encoder fixed. Here it serves a
second purpose: on a CPU the encoder's backward pass is most of a training step of the
``tiny-encoder`` preset (2.7 M of its 5.2 M parameters), so a frozen encoder makes each
step about 1.7× faster while the state, which is what issue #28 trains, keeps learning.

:func:`freeze_encoder` sets ``requires_grad = False`` on every encoder parameter; their
gradients stay ``None``, so AdamW neither updates nor decays them (the same mechanism as
``pose_memory.ablate_pose_memory``), and their moments are absent from a checkpoint.
"""

from __future__ import annotations

from torch import nn

ENCODER_PREFIXES = ("patch_embed.", "enc_blocks.", "enc_norm.")
"""Parameter-name prefixes of the image encoder (patch embedding, ViT blocks, final norm)."""


def encoder_parameters(model: nn.Module) -> list[tuple[str, nn.Parameter]]:
    """The encoder's ``(name, parameter)`` pairs, in ``named_parameters`` order."""
    return [(n, p) for n, p in model.named_parameters() if n.startswith(ENCODER_PREFIXES)]


def freeze_encoder(model: nn.Module) -> int:
    """Freeze the encoder's parameters in place; return how many elements were frozen.

    Idempotent; call it after loading weights (``--init`` or ``--resume``) and before the
    first optimiser step. Raises ``ValueError`` if the model has no encoder parameters.
    """
    params = encoder_parameters(model)
    if not params:
        raise ValueError(f"no parameter starts with any of {ENCODER_PREFIXES}")
    for _, p in params:
        p.requires_grad_(False)
    return sum(p.numel() for _, p in params)
