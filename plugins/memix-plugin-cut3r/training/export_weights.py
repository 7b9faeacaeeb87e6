"""Export a training checkpoint (``ckpt.pt``) as shippable safetensors weights.

Usage::

    python plugins/memix-plugin-cut3r/training/export_weights.py RUN_DIR/ckpt.pt OUT.safetensors

The output has the same format as the trainer's final ``weights.safetensors`` (float32
tensors; ``format``, ``cut3r_config``, ``training_config``, ``steps``, ``seed`` metadata).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch
from model_io import build_model, save_weights


def export(ckpt: Path, out: Path) -> int:
    ck = torch.load(ckpt, map_location="cpu", weights_only=False)
    args = ck["args"]
    model, cfg = build_model(args.get("config", "tiny"))
    model.load_state_dict(ck["model"])
    save_weights(model, cfg, out, {"steps": str(ck["step"]), "seed": str(args.get("seed", 0))})
    return int(ck["step"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("out", type=Path)
    a = ap.parse_args(argv)
    step = export(a.ckpt, a.out)
    print(f"wrote {a.out} (step {step})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
