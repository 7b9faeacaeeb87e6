"""Where a model's depth error comes from: Abs Rel split by how near each pixel is.

Usage::

    python plugins/memix-plugin-cut3r/training/depth_error_bins.py [--weights W] \
        [--seeds 9000 9001 9002 9003] [--frames 32] [--plot errors.png] [--plot-frames 0 15]

For each held-out stream (policy ``cut3r``, one median scale per sequence as in the test),
pixels are binned by GT depth relative to the sequence's median GT depth (q = d / median d).
Per bin it prints the pixel fraction, the bin's mean relative error and its contribution
to the sequence's Abs Rel (the contributions sum to Abs Rel). A second column gives Abs Rel
with one median scale per *frame*: if it is much lower than the per-sequence value, the
error is scale drift between frames rather than wrong structure within them. Defaults: the
shipped weights and the validation seeds (not the test seeds).

``--plot PNG`` also writes, for every seed and every ``--plot-frames`` frame, the input
image, the GT depth, the scaled predicted depth (same colour range as the GT) and the
per-pixel relative error (written atomically).
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
from valmetrics import median_scale, rel_errors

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


def per_frame_abs_rel(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean over frames of Abs Rel with each frame's own median scale; shapes [T, H, W]."""
    return float(np.mean([rel_errors(p, g).mean() for p, g in zip(pred, gt, strict=True)]))


def plot_errors(
    rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]], frames: list[int], path: Path
) -> None:
    """One figure row per (seed, frame): image, GT depth, scaled prediction, relative error.

    ``rows``: (seed, rgb [T, H, W, 3] uint8, gt [T, H, W] m, pred [T, H, W]); the prediction
    is scaled by the sequence's median scale, as in the metric.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from memix.atomic import atomic_path

    panels = []
    for seed, rgb, gt, pred in rows:  # errors and scaling once per sequence, not per panel
        errs = rel_errors(pred, gt)
        scaled_seq = pred * median_scale(pred, gt)
        panels += [(seed, rgb, gt, scaled_seq[f], errs[f], f) for f in frames]
    fig, axes = plt.subplots(len(panels), 4, figsize=(10, 2.1 * len(panels)), squeeze=False)
    for ax_row, (seed, rgb, gt, scaled, err, f) in zip(axes, panels, strict=True):
        vmax = float(gt[f].max())
        ax_row[0].imshow(rgb[f])
        ax_row[0].set_title(f"seed {seed}, frame {f}", fontsize=8)
        for ax, img, title, kw in (
            (ax_row[1], gt[f], "GT depth (m)", {"vmin": 0, "vmax": vmax}),
            (ax_row[2], scaled, "predicted, scaled", {"vmin": 0, "vmax": vmax}),
            (ax_row[3], err, f"|s·d̂ − d| / d (mean {err.mean():.2f})", {"vmin": 0, "vmax": 1.5}),
        ):
            im = ax.imshow(img, cmap="viridis" if ax is not ax_row[3] else "magma", **kw)
            ax.set_title(title, fontsize=8)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        for ax in ax_row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=60, format="png")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=[9000, 9001, 9002, 9003])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--plot", type=Path, default=None, help="write a figure of the errors here")
    ap.add_argument("--plot-frames", type=int, nargs="+", default=[0, 15])
    a = ap.parse_args(argv)
    if a.frames < 1:
        ap.error(f"--frames must be >= 1, got {a.frames}")
    bad = [f for f in a.plot_frames if not 0 <= f < a.frames]
    if a.plot is not None and bad:
        ap.error(f"--plot-frames {bad} outside the stream's frames 0..{a.frames - 1}")
    import torch

    from memix_cut3r.demo import held_out_stream, load_model, run_policy

    torch.set_num_threads(1)
    adapter, model = load_model(a.weights)
    labels = [f"q in [{lo:g}, {hi:g})" for lo, hi in itertools.pairwise(BINS)]
    print("| seed | Abs Rel | per-frame scale | " + " | ".join(labels) + " |")
    print("|---|---|---|" + "---|" * len(labels))
    rows = []
    for seed in a.seeds:
        st = held_out_stream(a.frames, seed)
        pred = run_policy(adapter, model, "cut3r", st.rgb).depth
        bins = error_bins(pred, st.depth)
        cells = [f"{f:.2f} / {e:.2f} / {c:.3f}" for f, e, c in bins]
        total = sum(c for _, _, c in bins)
        framewise = per_frame_abs_rel(pred, st.depth)
        print(f"| {seed} | {total:.3f} | {framewise:.3f} | " + " | ".join(cells) + " |")
        rows.append((seed, st.rgb, st.depth, pred))
    print("cells: pixel fraction / mean relative error / contribution to Abs Rel")
    if a.plot is not None:
        plot_errors(rows, a.plot_frames, a.plot)
        print(f"wrote {a.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
