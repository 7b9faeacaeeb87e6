"""Where a model's depth error comes from: Abs Rel split by how near each pixel is.

Usage::

    python plugins/memix-plugin-cut3r/training/depth_error_bins.py [--weights W] \
        [--seeds 9000 9001 9002 9003] [--frames 32]

For each held-out stream (policy ``cut3r``, one median scale per sequence as in the test),
pixels are binned by GT depth relative to the sequence's median GT depth (q = d / median d).
Per bin it prints the pixel fraction, the bin's mean relative error and its contribution
to the sequence's Abs Rel (the contributions sum to Abs Rel). Defaults: the shipped
weights and the validation seeds (not the test seeds).
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
from valmetrics import rel_errors

BINS = (0.0, 0.5, 0.8, 1.25, 2.0, np.inf)


def error_bins(pred: np.ndarray, gt: np.ndarray) -> list[tuple[float, float, float]]:
    """(fraction, mean |s·d̂ − d| / d, contribution) per bin of ``BINS``; shapes [T, H, W]."""
    err = rel_errors(pred, gt)
    q = gt / np.median(gt)
    out = []
    for lo, hi in itertools.pairwise(BINS):
        m = (q >= lo) & (q < hi)
        mean_err = float(err[m].mean()) if m.any() else 0.0
        out.append((float(m.mean()), mean_err, float(err[m].sum() / err.size)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=[9000, 9001, 9002, 9003])
    ap.add_argument("--frames", type=int, default=32)
    a = ap.parse_args(argv)
    import torch

    from memix_cut3r.demo import held_out_stream, load_model, run_policy

    torch.set_num_threads(1)
    adapter, model = load_model(a.weights)
    labels = [f"q in [{lo:g}, {hi:g})" for lo, hi in itertools.pairwise(BINS)]
    print("| seed | Abs Rel | " + " | ".join(labels) + " |")
    print("|---|---|" + "---|" * len(labels))
    for seed in a.seeds:
        st = held_out_stream(a.frames, seed)
        pred = run_policy(adapter, model, "cut3r", st.rgb).depth
        bins = error_bins(pred, st.depth)
        cells = [f"{f:.2f} / {e:.2f} / {c:.3f}" for f, e, c in bins]
        total = sum(c for _, _, c in bins)
        print(f"| {seed} | {total:.3f} | " + " | ".join(cells) + " |")
    print("cells: pixel fraction / mean relative error / contribution to Abs Rel")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
