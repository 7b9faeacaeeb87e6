"""Store a training checkpoint (``ckpt.pt``) in git-sized parts, and rebuild it exactly.

Usage::

    python plugins/memix-plugin-cut3r/training/ckpt_pack.py pack RUN/ckpt.pt DIR
    python plugins/memix-plugin-cut3r/training/ckpt_pack.py unpack DIR RUN/ckpt.pt

A ``ckpt.pt`` holds the weights and AdamW's two moment buffers (about 3 × 20.8 MB for the
``tiny-encoder`` preset), more than one file of the repository may hold (25 MB). ``pack``
writes, into ``DIR``:

* ``weights.safetensors``: the model, float32, in the plugin's weights format
  (:func:`model_io.save_weights`), so ``--weights DIR/weights.safetensors`` loads it;
* ``exp_avg.safetensors``, ``exp_avg_sq.safetensors``: AdamW's moments, float32, keyed by
  parameter name (a frozen parameter has none);
* ``ckpt.json``: the step, the run's arguments (paths as the strings given), the
  optimiser's hyper-parameters and each parameter's AdamW step count.

``unpack`` rebuilds a ``ckpt.pt`` whose tensors are bit-identical to the packed one, so
``train.py --resume`` continues with the same batches and the same numbers as the run that
was packed (``tests/test_training_state.py`` checks it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch
from model_io import build_model, save_weights

MOMENTS = ("exp_avg", "exp_avg_sq")
FORMAT = "memix-cut3r-train-ckpt/1"


def _param_names(model: torch.nn.Module) -> list[str]:
    """Names in ``model.parameters()`` order: the optimiser's integer parameter ids."""
    return [n for n, _ in model.named_parameters()]


def pack(ckpt_path: Path, out_dir: Path) -> int:
    """Write ``ckpt_path``'s parts into ``out_dir``; returns the checkpoint's step."""
    from safetensors.torch import save_file

    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    args = {k: str(v) if isinstance(v, Path) else v for k, v in ck["args"].items()}
    model, cfg = build_model(args["config"])
    model.load_state_dict(ck["model"])
    names = _param_names(model)
    opt = ck["opt"]
    if len(opt["param_groups"]) != 1:
        raise SystemExit(f"{ckpt_path}: expected one optimiser parameter group")
    out_dir.mkdir(parents=True, exist_ok=True)
    save_weights(model, cfg, out_dir / "weights.safetensors", {"steps": str(ck["step"])})
    steps: dict[str, float] = {}
    moments: dict[str, dict[str, torch.Tensor]] = {m: {} for m in MOMENTS}
    for idx, st in opt["state"].items():
        name = names[idx]
        steps[name] = float(st["step"])
        for m in MOMENTS:
            moments[m][name] = st[m].contiguous()
    for m in MOMENTS:
        tmp = out_dir / f"{m}.safetensors.tmp"
        save_file(moments[m], str(tmp))
        os.replace(tmp, out_dir / f"{m}.safetensors")
    group = {k: v for k, v in opt["param_groups"][0].items() if k != "params"}
    meta = {"format": FORMAT, "step": int(ck["step"]), "args": args, "group": group}
    meta["adam_steps"] = steps
    tmp = out_dir / "ckpt.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, out_dir / "ckpt.json")
    return int(ck["step"])


def unpack(in_dir: Path, ckpt_path: Path) -> int:
    """Rebuild ``ckpt_path`` from the parts in ``in_dir``; returns its step."""
    from safetensors.torch import load_file

    meta_path = in_dir / "ckpt.json"
    if not meta_path.is_file():
        raise SystemExit(f"unpack: no {meta_path} (a folder written by 'ckpt_pack.py pack')")
    meta = json.loads(meta_path.read_text())
    if meta.get("format") != FORMAT:
        raise SystemExit(f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    model, _ = build_model(meta["args"]["config"])
    weights = load_file(str(in_dir / "weights.safetensors"))
    model.load_state_dict(weights)
    names = _param_names(model)
    parts = {m: load_file(str(in_dir / f"{m}.safetensors")) for m in MOMENTS}
    state = {}
    for idx, name in enumerate(names):
        if name not in meta["adam_steps"]:
            continue  # never updated (frozen): AdamW keeps no state for it
        state[idx] = {
            "step": torch.tensor(meta["adam_steps"][name], dtype=torch.float32),
            **{m: parts[m][name] for m in MOMENTS},
        }
    group = dict(meta["group"])
    group["betas"] = tuple(group["betas"])
    group["params"] = list(range(len(names)))
    ck = {
        "model": model.state_dict(),
        "opt": {"state": state, "param_groups": [group]},
        "step": int(meta["step"]),
        "args": meta["args"],
    }
    ckpt_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = ckpt_path.with_suffix(".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, ckpt_path)
    return int(meta["step"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("pack", help="ckpt.pt → DIR of parts")
    p.add_argument("ckpt", type=Path)
    p.add_argument("dir", type=Path)
    u = sub.add_parser("unpack", help="DIR of parts → ckpt.pt")
    u.add_argument("dir", type=Path)
    u.add_argument("ckpt", type=Path)
    a = ap.parse_args(argv)
    if a.cmd == "pack":
        if not a.ckpt.is_file():
            raise SystemExit(f"pack: no checkpoint at {a.ckpt}")
        step = pack(a.ckpt, a.dir)
        print(f"packed {a.ckpt} (step {step}) into {a.dir}")
    else:
        step = unpack(a.dir, a.ckpt)
        print(f"unpacked {a.dir} (step {step}) into {a.ckpt}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
