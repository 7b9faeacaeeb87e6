"""Does a model's depth use its state? Abs Rel streamed against each frame on its own.

Usage::

    python plugins/memix-plugin-cut3r/training/state_use.py [--weights W] \
        [--seeds 9000 ... 9007] [--frames 32]

For each held-out stream (policy ``cut3r``) the depth maps are predicted twice: once as a
stream (frame t sees the state written by frames 0..t-1) and once with every frame run as
a stream of its own, from the initial state. Both are scored like the test: Abs Rel with
one median scale per sequence, over all pixels and over the near pixels (GT depth below
half the sequence median, where §2.4 found most of the error). If the two columns agree,
the depth head is a single-frame predictor and the state adds nothing to depth. The last
columns split the streamed Abs Rel (same scale) over the first and the last quarter of
the frames. Defaults: the shipped weights and validation seeds (not the test seeds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from valmetrics import median_scale

NEAR = 0.5
"""Near pixels: GT depth below this fraction of the sequence's median GT depth."""


def rel_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """|s·d̂ − d| / d per pixel, s the sequence's median scale; shapes [T, H, W]."""
    return np.abs(median_scale(pred, gt) * pred - gt) / gt


def summary(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Abs Rel over all pixels, near pixels (NaN if none) and the first / last quarter."""
    err = rel_errors(pred, gt)
    near = gt < NEAR * np.median(gt)
    q = max(1, gt.shape[0] // 4)
    return {
        "abs_rel": float(err.mean()),
        "near": float(err[near].mean()) if near.any() else float("nan"),
        "first": float(err[:q].mean()),
        "last": float(err[-q:].mean()),
    }


def isolated_depth(adapter, model, rgb: np.ndarray) -> np.ndarray:
    """Depth [T, H, W] with every frame of ``rgb`` [T, H, W, 3] run from the initial state."""
    from memix_cut3r.demo import run_policy

    return np.concatenate(
        [run_policy(adapter, model, "cut3r", rgb[t : t + 1]).depth for t in range(len(rgb))]
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(9000, 9008)))
    ap.add_argument("--frames", type=int, default=32)
    a = ap.parse_args(argv)
    if a.frames < 4:
        ap.error(f"--frames must be at least 4 (quarters of the stream), got {a.frames}")
    import torch

    from memix_cut3r.demo import held_out_stream, load_model, run_policy

    torch.set_num_threads(1)
    adapter, model = load_model(a.weights)
    print(
        "| seed | streamed | alone | streamed, near | alone, near | first quarter | last quarter |"
    )
    print("|---|---|---|---|---|---|---|")
    rows = []
    for seed in a.seeds:
        st = held_out_stream(a.frames, seed)
        s = summary(run_policy(adapter, model, "cut3r", st.rgb).depth, st.depth)
        i = summary(isolated_depth(adapter, model, st.rgb), st.depth)
        rows.append((s, i))
        print(
            f"| {seed} | {s['abs_rel']:.3f} | {i['abs_rel']:.3f} | {s['near']:.2f} | "
            f"{i['near']:.2f} | {s['first']:.3f} | {s['last']:.3f} |"
        )
    mean = {k: np.mean([r[0][k] for r in rows]) for k in ("abs_rel", "first", "last")}
    alone = np.mean([r[1]["abs_rel"] for r in rows])
    print(
        f"| mean | {mean['abs_rel']:.3f} | {alone:.3f} | | | {mean['first']:.3f} | "
        f"{mean['last']:.3f} |"
    )
    print(f"streamed_vs_alone: {mean['abs_rel'] / alone:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
