"""Widen a trained network's decoder side ×2 without changing what it computes.

Usage::

    python plugins/memix-plugin-cut3r/training/widen.py IN.safetensors OUT.safetensors \
        [--noise 0.5] [--seed 0]
    python plugins/memix-plugin-cut3r/training/widen.py --report WIDE.safetensors

Every feature of width D on the decoder side (the two decoder streams, the pose retriever
of width 2D, the heads) is duplicated, so a token x becomes [x, x] and a retriever token
[a, b] becomes [a, a, b, b]; MLP hidden units are duplicated the same way. With the head
count doubled, the head width stays the same, and every new attention head is a copy of an
old one, so attention maps, LayerNorm statistics (the mean and variance of [x, x] are those
of x) and RoPE are unchanged. A linear layer reading a duplicated input gets each old weight
split between the two copies as w/2 + ε and w/2 − ε: the sum is w, so the output is exactly
the old one whatever ε is (up to float32 rounding), while ε (Gaussian, std ``--noise`` × the
layer's weight std) lets the copies drift apart in training; with ε = 0 they would stay
identical forever. ε must be large: after 600 steps at ``--noise 1e-3`` the two copies of a
unit still computed functions 0.02–0.06 % apart (their weights on the old inputs) and the
run tracked the narrow network's validation to within 0.01; at 0.5 they were 8–17 % apart
(docs/experiments.md §2.15). So the default is 0.5. The encoder side (width E) is
unchanged.

The output has configuration ``tiny-wide`` when the input is ``tiny-encoder``: the same
config with ``dec_embed_dim``, ``dec_num_heads`` and ``state_dec_num_heads`` doubled.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import torch
from model_io import load_weights, save_weights, tiny_config_from
from tiny_cut3r import TinyCUT3R

_ENCODER_SIDE = re.compile(
    r"^(patch_embed|patch_embed_ray_map|enc_blocks|enc_blocks_ray_map|enc_norm|enc_norm_ray_map)\.|"
    r"^(masked_img_token|masked_ray_map_token|register_tokens\.weight)$"
)


def copies(blocks: int, d: int) -> torch.Tensor:
    """New indices of an axis made of ``blocks`` D-wide blocks, each duplicated in place.

    Row i of the result holds the two new positions of old index i: block j of width d
    (old indices j·d … j·d + d − 1) becomes new blocks 2j and 2j + 1.
    """
    i = torch.arange(blocks * d)
    j, r = i // d, i % d
    return torch.stack([2 * j * d + r, (2 * j + 1) * d + r], 1)


def axis_map(name: str, shape: tuple[int, ...], d: int) -> list[torch.Tensor | None]:
    """Per axis of parameter ``name``: its :func:`copies` table, or None if not widened."""
    if _ENCODER_SIDE.search(name):
        return [None] * len(shape)
    e_in = {  # linear layers reading the encoder side (width E) into the decoder side
        "decoder_embed.weight",
        "decoder_embed_state.weight",
        "pose_retriever.proj_q.weight",
    }

    def widened(n: int) -> torch.Tensor | None:
        if n % d:
            return None
        return copies(n // d, d)

    if name in e_in:
        return [widened(shape[0]), None]
    if name.startswith("downstream_head.") and name.endswith(("fc2.weight", "fc2.bias")):
        out_dim = shape[0]
        keep_out = (
            out_dim % d != 0
            or "pose_head" in name
            or name.split(".")[1] in ("proj", "cross_proj", "rgb_proj")
        )
        if keep_out:  # points (4·p²) or the 7-vector pose: the output is not widened
            return [None] + ([widened(shape[1])] if len(shape) == 2 else [])
    if name in ("pose_token", "pose_retriever.masked_token", "pose_retriever.mem"):
        return [None, None, widened(shape[2])]
    return [widened(n) for n in shape]


def widen_tensor(name: str, t: torch.Tensor, d: int, noise: float, gen: torch.Generator):
    """The widened copy of parameter ``t`` (see the module docstring)."""
    maps = axis_map(name, tuple(t.shape), d)
    out = t
    for axis, m in enumerate(maps):
        if m is None:
            continue
        new_shape = list(out.shape)
        new_shape[axis] *= 2
        wide = out.new_zeros(new_shape)
        is_input = t.dim() == 2 and axis == 1  # a linear layer's input axis: split the weight
        for c in range(2):
            idx = m[:, c]
            src = out / 2 if is_input else out
            wide.index_copy_(axis, idx, src)
        out = wide
        if is_input and noise > 0:
            std = float(t.std()) if t.numel() > 1 else 0.0
            eps = torch.randn(out.index_select(1, m[:, 0]).shape, generator=gen) * noise * std
            out.index_add_(1, m[:, 0], eps)
            out.index_add_(1, m[:, 1], -eps)
    return out


def widen_state_dict(sd: dict[str, torch.Tensor], d: int, noise: float, seed: int):
    gen = torch.Generator().manual_seed(seed)
    return {k: widen_tensor(k, v, d, noise, gen) for k, v in sd.items()}


def wide_config(cfg: dict) -> dict:
    out = dict(cfg)
    for k in ("dec_embed_dim", "dec_num_heads", "state_dec_num_heads"):
        out[k] = 2 * cfg[k]
    return out


def widen(model: TinyCUT3R, cfg: dict, noise: float = 0.5, seed: int = 0):
    """(wide model, wide config) computing what ``model`` computes (up to float rounding).

    Only the linear head is handled (the trainer builds no other); anything else is refused.
    """
    if cfg.get("head_type", "linear") != "linear":
        raise ValueError(f"widen: only the linear head is supported, got {cfg['head_type']!r}")
    wcfg = wide_config(cfg)
    wide = TinyCUT3R(tiny_config_from(wcfg))
    sd = widen_state_dict(model.state_dict(), cfg["dec_embed_dim"], noise, seed)
    wide.load_state_dict(sd, strict=True)
    return wide.eval(), wcfg


def copy_divergence(sd: dict[str, torch.Tensor], d: int) -> dict[str, float]:
    """How far the two copies of each unit have drifted apart, per widened linear layer.

    ``sd`` is a widened state dict and ``d`` the *old* width. For a layer whose input and
    output were both duplicated, each copy's weights on the old inputs (the sum over an
    input's two copies) are compared: ‖w₁ − w₂‖ / ‖w₁‖ over all units. 0 right after
    :func:`widen`, whatever ε; it grows only as training makes the copies compute different
    things.
    """
    out = {}
    for name, w in sd.items():
        if w.dim() != 2:
            continue
        old_shape = (w.shape[0] // 2, w.shape[1] // 2)
        maps = axis_map(name, old_shape, d)
        if maps[0] is None or maps[1] is None or w.shape[0] % 2 or w.shape[1] % 2:
            continue
        m_out, m_in = maps
        on_old_inputs = w[:, m_in[:, 0]] + w[:, m_in[:, 1]]
        a, b = on_old_inputs[m_out[:, 0]], on_old_inputs[m_out[:, 1]]
        out[name] = float((a - b).norm() / a.norm().clamp_min(1e-12))
    return out


def report(path: Path) -> int:
    """Print the median and largest :func:`copy_divergence` of a widened weights file."""
    model, cfg = load_weights(path)
    div = copy_divergence(model.state_dict(), cfg["dec_embed_dim"] // 2)
    if not div:
        raise SystemExit(f"{path}: no widened layer (is it a widen.py output?)")
    vals = sorted(div.values())
    worst = max(div, key=div.get)
    print(
        f"{path}: {len(vals)} widened layers, copy divergence median {vals[len(vals) // 2]:.4f}, "
        f"max {vals[-1]:.4f} ({worst})"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path, nargs="?", default=None)
    ap.add_argument("--noise", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--report", action="store_true", help="print how far SRC's copies have drifted apart"
    )
    a = ap.parse_args(argv)
    if not a.src.is_file():
        raise SystemExit(f"{a.src}: no such weights file")
    if a.report:
        return report(a.src)
    if a.dst is None:
        ap.error("DST is needed unless --report is given")
    model, cfg = load_weights(a.src)
    wide, wcfg = widen(model, cfg, a.noise, a.seed)
    save_weights(wide, wcfg, a.dst, {"widened_from": str(a.src), "widen_noise": str(a.noise)})
    n = sum(p.numel() for p in wide.parameters())
    print(f"wrote {a.dst}: {n / 1e6:.2f} M parameters, dec_embed_dim {wcfg['dec_embed_dim']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
