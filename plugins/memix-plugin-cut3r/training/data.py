"""Training data: a pre-rendered cache of synthetic sequences, sampled into batches.

The cache holds ``num_seqs`` sequences of ``seq_len`` frames with seeds ``seed_base + i``
(training seeds start at 10_000; held-out streams used by the tests, demo and experiments
use seeds below 10_000, so they never overlap). Two sources:

* ``synth`` (default): ``memix_stream.synth.generate`` — the scenes of ``memix stream synth``,
  the same generator the demo, tests and experiments draw their held-out streams from;
* ``rooms``: this directory's :mod:`synthrooms` (other trajectories/textures; a fallback).

Intrinsics are stored in the pixel-centre convention of :func:`objective.backproject`
(pixel (u, v) centred at (u + 0.5, v + 0.5)); the synth generator's K (pixel centres at
integers) is shifted by +0.5 accordingly.

A batch is B windows of T frames (T uniform in [min_frames, max_frames]), taken with a
random frame stride and direction from random cached sequences.
Everything is drawn from ``numpy.random.default_rng((seed, step))``, so batch ``step`` is
the same whether or not the run was resumed.

Shapes: imgs ``[B, T, 3, H, W]`` float32 in [-1, 1]; depth ``[B, T, H, W]`` float32;
c2w ``[B, T, 4, 4]`` float64; K ``[3, 3]`` float64.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from synthrooms import SynthSequence, render

TRAIN_SEED_BASE = 10_000
DATA_SOURCES = ("synth", "rooms")


@dataclass
class Cache:
    rgb: np.ndarray  # [Nseq, L, H, W, 3] uint8
    depth: np.ndarray  # [Nseq, L, H, W] float32
    c2w: np.ndarray  # [Nseq, L, 4, 4] float64
    K: np.ndarray  # [3, 3]


def render_sequence(source: str, seed: int, num_frames: int) -> SynthSequence:
    """One sequence from ``source`` ('synth' or 'rooms'), K in the +0.5 pixel-centre convention."""
    if source == "rooms":
        return render(seed, num_frames)
    if source not in DATA_SOURCES:
        raise ValueError(f"unknown data source {source!r}; valid: {', '.join(DATA_SOURCES)}")
    from memix_stream import synth

    frames = list(synth.generate(num_frames, seed=seed))
    K = frames[0].intrinsics.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return SynthSequence(
        rgb=np.stack([f.image for f in frames]),
        depth=np.stack([f.depth for f in frames]).astype(np.float32),
        c2w=np.stack([f.pose for f in frames]),
        K=K,
    )


def _render_or_skip(job: tuple[str, int, int]) -> tuple[int, SynthSequence | str]:
    """(seed, sequence), or (seed, reason) for a seed whose scene cannot be built."""
    source, seed, num_frames = job
    try:
        return seed, render_sequence(source, seed, num_frames)
    except ValueError as exc:
        return seed, str(exc)


def render_sequences(
    num_seqs: int, seq_len: int, source: str, seed_base: int, procs: int = 1
) -> list[SynthSequence]:
    """The first ``num_seqs`` seeds from ``seed_base`` on whose scenes render, in seed order.

    ``procs`` > 1 renders on that many forked processes; the result is the same sequences
    (rendering is a function of the seed), and no seed is rendered that a one-process
    render would not. Prints progress every 50 sequences."""
    t0 = time.time()
    seqs: list[SynthSequence] = []
    seed = seed_base
    pool = mp.get_context("fork").Pool(procs) if procs > 1 else None
    try:
        while len(seqs) < num_seqs:  # each round renders the seeds still needed, in order
            jobs = [(source, s, seq_len) for s in range(seed, seed + num_seqs - len(seqs))]
            seed += len(jobs)
            results = (
                pool.imap(_render_or_skip, jobs, chunksize=4)
                if pool
                else map(_render_or_skip, jobs)
            )
            for job_seed, got in results:
                if isinstance(got, str):  # a generator that cannot build this seed's scene
                    print(f"seed {job_seed}: skipped ({got})", flush=True)
                    continue
                seqs.append(got)
                if len(seqs) % 50 == 0:
                    print(
                        f"rendered {len(seqs)}/{num_seqs} sequences ({time.time() - t0:.0f}s)",
                        flush=True,
                    )
    finally:
        if pool is not None:
            pool.terminate()
    return seqs


def build_cache(
    path: Path,
    num_seqs: int,
    seq_len: int,
    source: str = "synth",
    seed_base: int = TRAIN_SEED_BASE,
    procs: int = 1,
) -> Cache:
    """Load the cache at ``path`` or render it (on ``procs`` processes; atomically written
    .npz). The content does not depend on ``procs``."""
    if path.exists():
        z = np.load(path)
        if (
            z["rgb"].shape[:2] == (num_seqs, seq_len)
            and int(z["seed_base"]) == seed_base
            and str(z["source"]) == source
        ):
            return Cache(z["rgb"], z["depth"], z["c2w"], z["K"])
        print(f"cache {path} has other sizes/seeds/source, re-rendering", flush=True)
    seqs = render_sequences(num_seqs, seq_len, source, seed_base, procs)
    cache = Cache(
        np.stack([s.rgb for s in seqs]),
        np.stack([s.depth for s in seqs]),
        np.stack([s.c2w for s in seqs]),
        seqs[0].K,
    )
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        rgb=cache.rgb,
        depth=cache.depth,
        c2w=cache.c2w,
        K=cache.K,
        seed_base=seed_base,
        source=source,
    )
    os.replace(tmp, path)
    return cache


@dataclass
class Batch:
    imgs: torch.Tensor
    depth: torch.Tensor
    c2w: torch.Tensor
    K: torch.Tensor


def to_batch(rgb: np.ndarray, depth: np.ndarray, c2w: np.ndarray, K: np.ndarray) -> Batch:
    """Numpy [B,T,H,W,3] uint8 / [B,T,H,W] / [B,T,4,4] → :class:`Batch` tensors."""
    imgs = torch.from_numpy(rgb).permute(0, 1, 4, 2, 3).float() / 127.5 - 1.0
    return Batch(
        imgs.contiguous(),
        torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)),
        torch.from_numpy(np.ascontiguousarray(c2w, dtype=np.float64)),
        torch.from_numpy(np.asarray(K, dtype=np.float64)),
    )


def draw_window_shape(
    rng: np.random.Generator, min_frames: int, max_frames: int, frames_per_batch: int
) -> tuple[int, int]:
    """(T, B) of a batch: T ~ U[min_frames, max_frames], B = max(1, frames_per_batch // T)."""
    t = int(rng.integers(min_frames, max_frames + 1))
    return t, max(1, frames_per_batch // t)


def draw_window_frames(
    rng: np.random.Generator, t: int, seq_len: int, max_stride: int
) -> np.ndarray:
    """Frame indices of one T-frame window of a ``seq_len``-frame sequence.

    Stride ~ U[1, max_stride] (made smaller until the window fits), start uniform over the
    positions where it fits, and reversed with probability 1/2. Needs ``t <= seq_len``.
    """
    stride = int(rng.integers(1, max_stride + 1))
    while (t - 1) * stride + 1 > seq_len:
        stride -= 1
    span = (t - 1) * stride + 1
    start = int(rng.integers(0, seq_len - span + 1))
    frames = np.arange(start, start + span, stride)
    return frames[::-1] if rng.random() < 0.5 else frames


def sample_batch(
    cache: Cache,
    seed: int,
    step: int,
    min_frames: int = 4,
    max_frames: int = 16,
    frames_per_batch: int = 32,
    max_stride: int = 2,
) -> Batch:
    """Batch ``step`` of the run: T ~ U[min,max], B = max(1, frames_per_batch // T)."""
    rng = np.random.default_rng((seed, step))
    n_seq, seq_len = cache.rgb.shape[:2]
    t, b = draw_window_shape(rng, min_frames, max_frames, frames_per_batch)
    idx = []
    for _ in range(b):
        s = int(rng.integers(0, n_seq))
        idx.append((s, draw_window_frames(rng, t, seq_len, max_stride)))
    rgb = np.stack([cache.rgb[s, f] for s, f in idx])
    depth = np.stack([cache.depth[s, f] for s, f in idx])
    c2w = np.stack([cache.c2w[s, f] for s, f in idx])
    return to_batch(rgb, depth, c2w, cache.K)


def blanked_pixels(
    rng: np.random.Generator, b: int, t: int, h: int, w: int, frac: float, patch: int
) -> np.ndarray:
    """[B, T, H, W] bool: True on a random ``frac`` of the ``patch``-pixel patches.

    Frame 0 of each window is never blanked. The draw is ``rng.random((B, T, H/p, W/p))``,
    so B = 1 gives the same mask as a [T, H, W] stream drawn from the same generator.
    """
    if not 0.0 <= frac < 1.0:
        raise ValueError(f"mask fraction must be in [0, 1), got {frac}")
    if h % patch or w % patch:
        raise ValueError(f"image {h}x{w} is not a whole number of {patch}-pixel patches")
    blank = rng.random((b, t, h // patch, w // patch)) < frac
    blank[:, 0] = False
    return blank.repeat(patch, 2).repeat(patch, 3)


def mask_patches(imgs: torch.Tensor, frac: float, patch: int, seed: int, step: int) -> torch.Tensor:
    """Blank a random ``frac`` of the patch grid in every frame but each window's first.

    ``imgs`` [B, T, 3, H, W] in [-1, 1]; blanked patches are set to 0 (mid grey), the
    same for all three channels. Frame 0 is never masked, so a window always starts from
    a complete view. A masked patch carries no image evidence, so its depth can come only
    from the frame's other patches or from what the state holds of earlier frames: an
    input augmentation that rewards the network for reading its state (the loss is
    unchanged). Drawn from ``default_rng((seed, step, 1))``, so masks are the same on a
    resumed run. Returns a new tensor; ``frac`` = 0 or a one-frame window returns ``imgs``.
    """
    if not 0.0 <= frac < 1.0:
        raise ValueError(f"mask fraction must be in [0, 1), got {frac}")
    if frac == 0.0 or imgs.shape[1] < 2:
        return imgs
    b, t, _, h, w = imgs.shape
    blank = blanked_pixels(np.random.default_rng((seed, step, 1)), b, t, h, w, frac, patch)
    return imgs * torch.from_numpy(~blank)[:, :, None].to(imgs.dtype)


def blanked_frames(rng: np.random.Generator, b: int, t: int, frac: float) -> np.ndarray:
    """[B, T] bool: True on a random ``frac`` of the frames after each window's first.

    The draw is ``rng.random((B, T))``; frame 0 is never blanked.
    """
    if not 0.0 <= frac < 1.0:
        raise ValueError(f"blanked-frame fraction must be in [0, 1), got {frac}")
    blank = rng.random((b, t)) < frac
    blank[:, 0] = False
    return blank


def blank_frames(imgs: torch.Tensor, frac: float, seed: int, step: int) -> torch.Tensor:
    """Set a random ``frac`` of the frames after each window's first to 0 (mid grey).

    ``imgs`` [B, T, 3, H, W] in [-1, 1]. A blanked frame is a view that is fully blocked:
    the targets (its depth and pose) are unchanged, so the network can only get them from
    what its state holds of the earlier frames and the smooth motion. Drawn from
    ``default_rng((seed, step, 2))`` (:func:`mask_patches` uses stream 1), so a resumed
    run blanks the same frames. Returns a new tensor; ``frac`` = 0 or a one-frame window
    returns ``imgs`` itself.
    """
    if not 0.0 <= frac < 1.0:
        raise ValueError(f"blanked-frame fraction must be in [0, 1), got {frac}")
    if frac == 0.0 or imgs.shape[1] < 2:
        return imgs
    b, t = imgs.shape[:2]
    blank = blanked_frames(np.random.default_rng((seed, step, 2)), b, t, frac)
    return imgs * torch.from_numpy(~blank)[:, :, None, None, None].to(imgs.dtype)
