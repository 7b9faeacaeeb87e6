"""Training batches from freshly rendered scenes: every window of a run is its own scene.

The cache of :mod:`data` holds a fixed set of scenes that a run revisits; here each window
of batch ``step`` is cut from a sequence rendered for it alone, so no scene is seen twice.
Window ``i`` of batch ``step`` under run seed ``seed`` uses scene seed
``FRESH_SEED_BASE + seed * SEEDS_PER_RUN + step * max_windows + i`` (``max_windows`` =
``frames_per_batch // min_frames``, the most windows a batch can have), so scene seeds are
unique within a run, differ between run seeds, and never meet the cache's seeds (from
10_000) or the held-out streams' (below 10_000). A seed whose scene the generator cannot
build is replaced by the same seed plus ``RETRY_OFFSET`` (then twice that, …).

Window length T, stride and direction are drawn as in :func:`data.sample_batch`
(:func:`data.draw_window_shape`, :func:`data.draw_window_frames`), from
``numpy.random.default_rng((seed, step))``, so batch ``step`` is the same whether or not the
run was resumed, and with or without the prefetching worker.

Rendering a 48-frame 64×48 scene takes about 0.13 s on this project's CPU, about 1.9 s for
an average batch of 128 frames; :class:`FreshBatches` renders ahead in a second process
(the second core) so a one-thread training run does not wait for it.
"""

from __future__ import annotations

import multiprocessing as mp
import queue as queue_mod
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from data import (
    DATA_SOURCES,
    Batch,
    draw_window_frames,
    draw_window_shape,
    render_sequence,
    to_batch,
)
from synthrooms import SynthSequence

FRESH_SEED_BASE = 1_000_000_000
SEEDS_PER_RUN = 1_000_000_000
RETRY_OFFSET = 7_919
MAX_RETRIES = 16
_TRAINING_DIR = str(Path(__file__).resolve().parent)


def scene_seed(seed: int, step: int, window: int, max_windows: int) -> int:
    """The scene seed of window ``window`` of batch ``step`` (see the module docstring)."""
    if not 0 <= window < max_windows:
        raise ValueError(f"window index {window} outside 0..{max_windows - 1}")
    return FRESH_SEED_BASE + seed * SEEDS_PER_RUN + step * max_windows + window


def fresh_arrays(
    seed: int,
    step: int,
    min_frames: int = 4,
    max_frames: int = 16,
    frames_per_batch: int = 32,
    max_stride: int = 2,
    seq_len: int = 48,
    source: str = "synth",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Batch ``step`` as numpy: rgb [B,T,H,W,3] uint8, depth [B,T,H,W], c2w [B,T,4,4], K [3,3].

    T ~ U[min_frames, max_frames], B = max(1, frames_per_batch // T); each window takes T
    frames of its own ``seq_len``-frame sequence at a random stride (≤ ``max_stride``, made
    smaller if the window would not fit), start and direction.
    """
    if not 1 <= min_frames <= max_frames <= seq_len:
        raise ValueError(
            f"need 1 <= min_frames <= max_frames <= seq_len, got {min_frames}, {max_frames}, "
            f"{seq_len}"
        )
    if source not in DATA_SOURCES:  # checked here: the retries below catch ValueError
        raise ValueError(f"unknown data source {source!r}; valid: {', '.join(DATA_SOURCES)}")
    rng = np.random.default_rng((seed, step))
    max_windows = max(1, frames_per_batch // min_frames)
    t, b = draw_window_shape(rng, min_frames, max_frames, frames_per_batch)
    rgb, depth, c2w, K = [], [], [], None
    for i in range(b):
        frames = draw_window_frames(rng, t, seq_len, max_stride)
        seq = _render_with_retries(source, scene_seed(seed, step, i, max_windows), seq_len)
        rgb.append(seq.rgb[frames])
        depth.append(seq.depth[frames])
        c2w.append(seq.c2w[frames])
        K = seq.K
    return np.stack(rgb), np.stack(depth), np.stack(c2w), K


def _render_with_retries(source: str, seed: int, seq_len: int) -> SynthSequence:
    for k in range(MAX_RETRIES):
        try:
            return render_sequence(source, seed + k * RETRY_OFFSET, seq_len)
        except ValueError:
            continue
    raise RuntimeError(f"scene seeds {seed} + k·{RETRY_OFFSET} (k < {MAX_RETRIES}) all failed")


def fresh_batch(seed: int, step: int, *args, **kwargs) -> Batch:
    """:func:`fresh_arrays` as a :class:`data.Batch` of tensors (rendered in this process)."""
    return to_batch(*fresh_arrays(seed, step, *args, **kwargs))


def _worker(queue, seed: int, start: int, stop: int, kwargs: dict) -> None:
    for step in range(start, stop):
        try:
            queue.put((step, fresh_arrays(seed, step, **kwargs)))
        except Exception as exc:  # hand the failure to the trainer instead of hanging it
            queue.put((step, exc))
            return


class FreshBatches:
    """Batches ``start, start+1, …, stop-1`` in order, rendered ahead by one worker process.

    At most ``prefetch`` batches wait in memory (about 2.7 MB each at 128 frames). The
    worker uses the ``spawn`` start method, so it shares no state with the trainer's
    threads. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, seed: int, start: int, stop: int, prefetch: int = 6, **kwargs) -> None:
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue(maxsize=prefetch)
        self._next = start
        self._stop = stop
        self._proc = ctx.Process(
            target=_worker, args=(self._queue, seed, start, stop, kwargs), daemon=True
        )
        # a spawned child unpickles ``_worker`` by importing this module, from the sys.path
        # captured at start(); callers (the tests) may have taken training/ off it again
        added = _TRAINING_DIR not in sys.path
        if added:
            sys.path.insert(0, _TRAINING_DIR)
        try:
            self._proc.start()
        finally:
            if added:
                sys.path.remove(_TRAINING_DIR)

    def __iter__(self) -> Iterator[Batch]:
        while self._next < self._stop:
            yield self.get(self._next)

    def get(self, step: int) -> Batch:
        """The batch of ``step``, which must be the next one not yet taken."""
        if step != self._next:
            raise ValueError(f"batches come in order: expected step {self._next}, got {step}")
        while True:
            try:
                got, arrays = self._queue.get(timeout=10)
                break
            except queue_mod.Empty:
                if not self._proc.is_alive():
                    raise RuntimeError(
                        f"the scene-rendering worker exited (code {self._proc.exitcode}) "
                        f"before batch {step}"
                    ) from None
        if isinstance(arrays, Exception):
            raise RuntimeError(f"rendering batch {got} failed: {arrays}") from arrays
        if got != step:  # cannot happen with one worker; guards against a future change
            raise RuntimeError(f"worker returned batch {got}, expected {step}")
        self._next += 1
        return to_batch(*arrays)

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=5)

    def __enter__(self) -> FreshBatches:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
