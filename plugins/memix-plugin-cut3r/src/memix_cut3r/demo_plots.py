"""The demo's pictures of what each update rule does (matplotlib ``Figure``, no pyplot).

Every function takes the demo's per-policy outputs and writes one PNG atomically:

* ``trajectories.png``: the aligned camera centres (x–z, metres) with a distinct marker and line
  style per policy, so rules whose paths coincide stay visible, and beside it each policy's
  per-frame distance from the first policy's path (millimetres), which shows by how much they
  differ when the paths overlap;
* ``errors_per_frame.png``: per-frame depth Abs Rel (one scale per sequence) and camera
  position error after the Sim(3) alignment (metres);
* ``write_counts.png``: the per-token write-count histogram (the MeMix paper's Fig. A1): how
  many state tokens were written how many times over the stream;
* ``writes_over_time.png``: per policy, the write gate G = M ⊙ β of every state token at every
  frame (0 = kept bit-exactly, 1 = fully rewritten).

The global matplotlib backend is never switched: figures are ``matplotlib.figure.Figure``
objects rendered by the Agg canvas on save.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from memix.atomic import atomic_path

__all__ = ["MARKERS", "write_plots"]

MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
LINESTYLES = ("-", "--", "-.", ":")


def _style(i: int) -> dict[str, Any]:
    return {
        "marker": MARKERS[i % len(MARKERS)],
        "linestyle": LINESTYLES[i % len(LINESTYLES)],
        "markersize": 4,
        "markerfacecolor": "none",
        "linewidth": 1.2,
    }


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return path


def write_plots(
    out_dir: Path,
    labels: Sequence[str],
    centres: Sequence[np.ndarray],
    gt_centres: np.ndarray,
    depth_err: Sequence[np.ndarray],
    gates: Sequence[np.ndarray],
    write_counts: Sequence[np.ndarray],
) -> list[Path]:
    """Write the four PNGs into ``out_dir``; returns their paths.

    Args:
        labels: one per policy.
        centres: per policy [T, 3] aligned camera centres (first camera frame, m).
        gt_centres: [T, 3] ground-truth centres (same frame, m).
        depth_err: per policy [T] per-frame depth Abs Rel.
        gates: per policy [T, S] write gate G in [0, 1] per frame and state token.
        write_counts: per policy [S] int, frames in which each token was written (mask M).
    """
    from matplotlib.figure import Figure

    written = []
    frames = np.arange(len(gt_centres))

    fig = Figure(figsize=(11, 4.5))
    ax = fig.subplots(1, 2)
    ax[0].plot(gt_centres[:, 0], gt_centres[:, 2], "k-", lw=2.5, label="ground truth")
    for i, (lab, c) in enumerate(zip(labels, centres)):
        ax[0].plot(c[:, 0], c[:, 2], label=lab, markevery=max(1, len(c) // 12), **_style(i))
    ax[0].set(title="camera centres (x–z, Sim(3) aligned)", xlabel="x (m)", ylabel="z (m)")
    ax[0].axis("equal")
    ref = centres[0]
    for i, (lab, c) in enumerate(zip(labels, centres)):
        if i == 0:
            continue
        gap = np.linalg.norm(c - ref, axis=1) * 1000.0
        ax[1].plot(frames, gap, label=f"{lab} − {labels[0]}", **_style(i))
    ax[1].set(
        title=f"distance from {labels[0]}'s aligned path",
        xlabel="frame",
        ylabel="camera centre difference (mm)",
    )
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out_dir / "trajectories.png"))

    fig = Figure(figsize=(11, 4))
    ax = fig.subplots(1, 2)
    for i, (lab, c, e) in enumerate(zip(labels, centres, depth_err)):
        ax[0].plot(frames, e, label=lab, **_style(i))
        ax[1].plot(frames, np.linalg.norm(c - gt_centres, axis=1), label=lab, **_style(i))
    ax[0].set(
        title="depth error per frame (one L1 scale per sequence)",
        xlabel="frame",
        ylabel="Abs Rel (unitless)",
    )
    ax[1].set(
        title="camera position error per frame (Sim(3) aligned)",
        xlabel="frame",
        ylabel="error (m)",
    )
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out_dir / "errors_per_frame.png"))

    fig = Figure(figsize=(6.5, 4))
    ax = fig.subplots()
    n_frames = len(gt_centres)
    bins = np.arange(n_frames + 2) - 0.5
    for i, (lab, wc) in enumerate(zip(labels, write_counts)):
        ax.hist(np.asarray(wc), bins=bins, histtype="step", lw=1.5, label=lab,
                linestyle=LINESTYLES[i % len(LINESTYLES)])  # fmt: skip
    ax.set(
        title=f"per-token write counts over {n_frames} frames (paper Fig. A1)",
        xlabel="frames in which the token was written",
        ylabel="state tokens",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out_dir / "write_counts.png"))

    cols = min(len(labels), 3)
    rows = -(-len(labels) // cols)
    fig = Figure(figsize=(4.2 * cols, 3.4 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    image = None
    for a, lab, g in zip(axes, labels, gates):
        image = a.imshow(np.asarray(g), aspect="auto", origin="lower", vmin=0.0, vmax=1.0,
                         cmap="viridis", interpolation="nearest")  # fmt: skip
        a.set(title=lab, xlabel="state token", ylabel="frame")
    for a in axes[len(labels) :]:
        a.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=list(axes[: len(labels)]), label="write gate G (0 = kept)")
    fig.suptitle("which state tokens each policy rewrote, frame by frame")
    written.append(_save(fig, out_dir / "writes_over_time.png"))
    return written
