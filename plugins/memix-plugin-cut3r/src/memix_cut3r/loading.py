"""Model construction: named configuration + weights (safetensors, memory-mapped) or seeded
random weights."""

from __future__ import annotations

import math
from typing import Any

import torch

from .checkpoint import CheckpointError, config_from_file, load_safetensors
from .model import Cut3rConfig, Cut3rModel, get_config
from .named_weights import resolve_weights

DEFAULT_CONFIG = "cut3r-512-dpt"

_OPTION_KEYS = ("encoder_rope_dtype", "pose_query_after_reset", "state_write_rule")


def random_init_(model: Cut3rModel, seed: int = 0) -> Cut3rModel:
    """Fill every tensor deterministically (fan-in scaled normal weights, small biases,
    LayerNorm weights near 1, unit-normal tokens). For tests and benchmarks only."""
    g = torch.Generator().manual_seed(int(seed))
    with torch.no_grad():
        for name, p in model.named_parameters():
            last = name.rsplit(".", 1)[-1]
            p.normal_(generator=g)  # in place: no second copy of a 3 GB model
            if last == "bias":
                p.mul_(0.02)
            elif "token" in name or last != "weight":
                pass
            elif p.dim() == 1:
                p.mul_(0.1).add_(1.0)
            else:
                p.mul_(1.0 / math.sqrt(math.prod(p.shape[1:])))
    return model


def build_model(
    config: str | Cut3rConfig | None = None,
    weights: str | None = None,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    **options: Any,
) -> Cut3rModel:
    """Build a :class:`Cut3rModel` in eval mode.

    Args:
        config: a named configuration, a :class:`Cut3rConfig`, or None (the configuration in
            ``weights``' metadata, else ``cut3r-512-dpt``).
        weights: a safetensors file (strictly checked; memory-mapped) or a shipped name
            (``cut3r-synth-tiny``, :mod:`memix_cut3r.named_weights`); None → random weights.
        seed: seed of the random weights.
        device: where to put the model.
        options: ``encoder_rope_dtype`` ('float16' official / 'float32' MeMix),
            ``pose_query_after_reset`` ('retriever' / 'pose_token'), ``state_write_rule``
            ('masked' / 'ttsa3r').
    """
    weights = resolve_weights(weights)
    unknown = sorted(set(options) - set(_OPTION_KEYS))
    if unknown:
        raise TypeError(f"unknown build options {unknown}; valid: {list(_OPTION_KEYS)}")
    if isinstance(config, Cut3rConfig):
        cfg = config.with_options(**options) if options else config
    elif config is None and weights is not None:
        stored = config_from_file(weights)
        if stored is None:
            raise CheckpointError(
                f"{weights}: no CUT3R configuration in the metadata; pass config=... "
                "(or convert the checkpoint with `memix cut3r convert`)"
            )
        cfg = stored.with_options(**options) if options else stored
    else:
        try:
            cfg = get_config(config or DEFAULT_CONFIG, **options)
        except ValueError as e:  # an unknown name or option value (the message lists valid ones)
            raise CheckpointError(str(e)) from None
    if weights is not None:
        with torch.device("meta"):
            model = Cut3rModel(cfg)
        load_safetensors(model, weights, assign=True)
    else:
        model = random_init_(Cut3rModel(cfg), seed)
    return model.to(device).eval()
