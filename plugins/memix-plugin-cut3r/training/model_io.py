"""Architecture presets for training and the safetensors weights format.

The config is stored with the official ``ARCroco3DStereoConfig`` argument names, so the
plugin's ``Cut3rConfig.from_dict`` rebuilds the same network from the file's metadata.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from tiny_cut3r import TinyConfig, TinyCUT3R

CONFIGS: dict[str, dict] = {
    # ~5.3 M parameters (21 MB float32); 64×48 input, patch 8 → 8×6 = 48 tokens.
    "tiny": dict(
        output_mode="pts3d+pose",
        head_type="linear",
        pose_head=True,
        rgb_head=False,
        pos_embed="RoPE100",
        state_pe="2d",
        img_size=[48, 64],
        patch_size=8,
        enc_embed_dim=128,
        enc_depth=3,
        enc_num_heads=4,
        dec_embed_dim=96,
        dec_depth=4,
        dec_num_heads=4,
        state_dec_num_heads=4,
        state_size=64,
        local_mem_size=16,
        ray_enc_depth=2,
        mlp_ratio=4.0,
        landscape_only=False,
        encoder_rope_dtype="float32",
    ),
}
CONFIGS["tiny-encoder"] = {
    # ~5.2 M parameters (as tiny): D = 64 shrinks the pose retriever (width 2D) and frees
    # the budget for a wider, deeper image encoder (docs/experiments.md §2.5).
    **CONFIGS["tiny"],
    "enc_embed_dim": 192,
    "enc_depth": 6,
    "enc_num_heads": 6,
    "dec_embed_dim": 64,
    "dec_num_heads": 4,
    "state_dec_num_heads": 4,
    "ray_enc_depth": 1,
}
CONFIGS["tiny-fine"] = {
    # ~5.0 M parameters: tiny-encoder on a 4-pixel patch grid (16×12 = 192 tokens per
    # frame), so near objects and boundaries span several tokens (docs/experiments.md §2.7).
    # A training step takes about 2.5× as long as tiny-encoder's on one CPU thread.
    **CONFIGS["tiny-encoder"],
    "patch_size": 4,
}
CONFIGS["tiny-wide"] = {
    # ~10.6 M parameters (21.3 MB stored as float16): tiny-encoder with the decoder, the pose
    # retriever and the heads twice as wide (D = 128, head width still 16), so it can start
    # from a tiny-encoder checkpoint widened without changing its function (widen.py;
    # docs/experiments.md §2.15).
    **CONFIGS["tiny-encoder"],
    "dec_embed_dim": 128,
    "dec_num_heads": 8,
    "state_dec_num_heads": 8,
}
CONFIGS["tiny-encoder-s256"] = {
    # ~5.2 M parameters: tiny-encoder with four times the state tokens (S = 256), for the
    # state-dependence experiments of issue #28 (docs/experiments/2026-12-24-state-dependent.md).
    **CONFIGS["tiny-encoder"],
    "state_size": 256,
}
CONFIGS["micro"] = {
    # ~0.6 M parameters: the same structure at toy widths, for the trainer's own tests.
    **CONFIGS["tiny"],
    "enc_embed_dim": 64,
    "enc_depth": 1,
    "enc_num_heads": 2,
    "dec_embed_dim": 32,
    "dec_depth": 1,
    "dec_num_heads": 2,
    "state_dec_num_heads": 2,
    "state_size": 16,
    "local_mem_size": 4,
    "ray_enc_depth": 1,
}


def tiny_config_from(cfg: dict) -> TinyConfig:
    """The training network's sizes from an official-names config dict."""
    return TinyConfig(
        img_size=tuple(cfg["img_size"]),
        patch_size=cfg["patch_size"],
        enc_embed_dim=cfg["enc_embed_dim"],
        enc_depth=cfg["enc_depth"],
        enc_num_heads=cfg["enc_num_heads"],
        dec_embed_dim=cfg["dec_embed_dim"],
        dec_depth=cfg["dec_depth"],
        dec_num_heads=cfg["dec_num_heads"],
        state_dec_num_heads=cfg["state_dec_num_heads"],
        state_size=cfg["state_size"],
        local_mem_size=cfg["local_mem_size"],
        ray_enc_depth=cfg["ray_enc_depth"],
        mlp_ratio=cfg["mlp_ratio"],
        rgb_head=cfg["rgb_head"],
    )


def build_model(name: str) -> tuple[TinyCUT3R, dict]:
    if name not in CONFIGS:
        raise ValueError(f"unknown training config {name!r}; valid: {sorted(CONFIGS)}")
    cfg = dict(CONFIGS[name])
    return TinyCUT3R(tiny_config_from(cfg)), cfg


def plugin_config_json(cfg: dict) -> str:
    """The plugin's full ``Cut3rConfig`` JSON for ``cfg`` (validated by the plugin)."""
    from memix_cut3r.model.config import Cut3rConfig

    return json.dumps(Cut3rConfig.from_dict(cfg).to_dict())


def save_weights(model: torch.nn.Module, cfg: dict, path: Path, extra: dict[str, str]) -> None:
    """Write float32 weights atomically, with the plugin's metadata keys.

    Metadata: ``format`` = ``memix-cut3r/1`` and ``cut3r_config`` (the plugin's full config
    JSON, so ``memix_cut3r.loading.build_model(None, path)`` rebuilds the network), plus
    ``training_config`` (the official-names subset used here) and ``extra``.
    """
    from safetensors.torch import save_file

    tensors = {k: v.detach().to(torch.float32).contiguous() for k, v in model.state_dict().items()}
    meta = {
        "format": "memix-cut3r/1",
        "cut3r_config": plugin_config_json(cfg),
        "cut3r_config_name": "",
        "training_config": json.dumps(cfg),
        **extra,
    }
    tmp = Path(str(path) + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)


def load_weights(path: Path) -> tuple[TinyCUT3R, dict]:
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(str(path), "pt") as f:
        cfg = json.loads(f.metadata()["training_config"])
    model = TinyCUT3R(tiny_config_from(cfg))
    model.load_state_dict(load_file(str(path)))
    return model.eval(), cfg
