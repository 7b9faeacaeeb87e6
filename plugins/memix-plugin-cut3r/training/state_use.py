"""Does a model's depth use its state? Abs Rel streamed against each frame on its own.

Usage::

    python plugins/memix-plugin-cut3r/training/state_use.py [--weights W] \
        [--seeds 9000 ... 9007] [--frames 32] [--blank F]

For each held-out stream (policy ``cut3r``) the depth maps are predicted twice: once as a
stream (frame t sees the state written by frames 0..t-1) and once with every frame run as
a stream of its own, from the initial state. Both are scored like the test: Abs Rel with
one median scale per sequence, over all pixels and over the near pixels (GT depth below
half the sequence median, where §2.4 found most of the error). If the two columns agree,
the depth head is a single-frame predictor and the state adds nothing to depth. The last
columns split the streamed Abs Rel (same scale) over the first and the last quarter of
the frames. Defaults: the shipped weights and validation seeds (not the test seeds).

``--blank F`` first blanks a random fraction ``F`` of the model's patches (mid grey) in
every frame but the first (:func:`blank_patches`, as ``train.py --mask-patches`` does in
training), and scores only the blanked pixels: there the image shows nothing, so a
streamed prediction better than the frame-alone one is depth read from the state.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from data import blanked_pixels
from valmetrics import rel_errors

NEAR = 0.5
"""Near pixels: GT depth below this fraction of the sequence's median GT depth."""


def _mean(err: np.ndarray, where: np.ndarray) -> float:
    return float(err[where].mean()) if where.any() else float("nan")


def summary(pred: np.ndarray, gt: np.ndarray, where: np.ndarray | None = None) -> dict[str, float]:
    """Abs Rel over all pixels, near pixels and the first / last quarter of the frames.

    The scale is fitted on all pixels; ``where`` ([T, H, W] bool, default all) restricts
    every mean to those pixels. A mean over no pixels is NaN.
    """
    err = rel_errors(pred, gt)
    where = np.ones(gt.shape, bool) if where is None else where
    near = gt < NEAR * np.median(gt)
    q = max(1, gt.shape[0] // 4)
    return {
        "abs_rel": _mean(err, where),
        "near": _mean(err, where & near),
        "first": _mean(err[:q], where[:q]),
        "last": _mean(err[-q:], where[-q:]),
    }


def blank_patches(
    rgb: np.ndarray, frac: float, patch: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(``rgb`` with a random ``frac`` of its patches set to 128, blanked-pixel mask).

    ``rgb`` [T, H, W, 3] uint8, H and W multiples of ``patch``; frame 0 is never blanked.
    The patches are drawn from ``default_rng(seed)`` by :func:`data.blanked_pixels`, the
    grid ``train.py --mask-patches`` uses; the mask is [T, H, W] bool.
    """
    t, h, w, _ = rgb.shape
    blank = blanked_pixels(np.random.default_rng(seed), 1, t, h, w, frac, patch)[0]
    out = rgb.copy()
    out[blank] = 128
    return out, blank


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
    ap.add_argument("--blank", type=float, default=0.0, help="fraction of patches to blank")
    a = ap.parse_args(argv)
    if a.frames < 4:
        ap.error(f"--frames must be at least 4 (quarters of the stream), got {a.frames}")
    if not 0.0 <= a.blank < 1.0:
        ap.error(f"--blank must be in [0, 1), got {a.blank}")
    if any(seed >= 10_000 or seed < 0 for seed in a.seeds):
        ap.error(f"--seeds must be held-out scene seeds in [0, 10000), got {a.seeds}")
    import torch

    from memix_cut3r.checkpoint import CheckpointError
    from memix_cut3r.demo import held_out_stream, load_model, run_policy

    torch.set_num_threads(1)
    try:
        adapter, model = load_model(a.weights)
    except CheckpointError as exc:
        raise SystemExit(f"--weights: {exc}") from None
    print(
        "| seed | streamed | alone | streamed, near | alone, near | first quarter | last quarter |"
    )
    print("|---|---|---|---|---|---|---|")
    rows = []
    for seed in a.seeds:
        st = held_out_stream(a.frames, seed)
        rgb, where = st.rgb, None
        if a.blank > 0:
            rgb, where = blank_patches(st.rgb, a.blank, model.config.patch_size, seed)
        s = summary(run_policy(adapter, model, "cut3r", rgb).depth, st.depth, where)
        i = summary(isolated_depth(adapter, model, rgb), st.depth, where)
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
