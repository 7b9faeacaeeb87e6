"""Training throughput (frames per second) against batch shape and CPU threads.

Usage::

    python plugins/memix-plugin-cut3r/training/throughput.py [--config tiny-encoder] \
        [--procs 1 2] [--threads 1 2] [--shapes 1x16 8x16] [--steps 5]

Each shape ``BxT`` is B windows of T frames. A timed step is one full training step of
``train.py`` (targets, rollout, CUT3R loss, backward, AdamW) on batches of a small
throw-away cache of ``memix stream synth`` scenes; with ``--procs N`` it is a
data-parallel step of N worker processes (parallel.py), each on its share of the windows
with ``--threads`` threads, gradients summed. Every case runs in a fresh worker process
from the same seeded weights. The first step of every case is a warm-up and is not
timed; the median of the others is reported. The last line is the frames/s of the last
case divided by that of the first, measured in the same run (this machine is noisy):
``frames_per_s_ratio: value``.
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from data import build_cache, sample_batch
from model_io import CONFIGS, build_model
from objective import cut3r_loss, make_targets
from parallel import Replicas, launch
from rollout import rollout


def parse_shape(text: str) -> tuple[int, int]:
    """``"8x16"`` → (8, 16): windows per batch, frames per window (both ≥ 1)."""
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if m is None or int(m[1]) < 1 or int(m[2]) < 1:
        raise argparse.ArgumentTypeError(
            f"shape must be BxT with B, T >= 1 (e.g. 8x16), got {text!r}"
        )
    return int(m[1]), int(m[2])


def seconds_per_step(
    model, opt, cache, windows: int, frames: int, steps: int, rep: Replicas | None = None
) -> float:
    """Median wall seconds of ``steps`` training steps after one warm-up step."""
    rep = rep or Replicas()
    params = list(model.parameters())
    times = []
    for step in range(steps + 1):
        b = sample_batch(cache, 0, step, frames, frames, windows * frames, 3)
        own, share = rep.share(windows)
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        if share > 0:
            gt = make_targets(b.depth[own], b.c2w[own], b.K)
            r = rollout(model, b.imgs[own])
            terms = cut3r_loss(
                r.pts_self, r.conf_self, r.pts_world, r.conf_world, r.pose, gt, pose_weight=2.0
            )
            (terms.total * share).backward()
        rep.sum_grads_(params)
        opt.step()
        times.append(time.perf_counter() - t0)
    return float(np.median(times[1:]))


def _time_case(rep: Replicas, a, cache, threads: int, shape, result: Path) -> int:
    """One case in a worker: seeded weights, ``threads`` threads; rank 0 writes seconds."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model, _ = build_model(a.config)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-5)
    dt = seconds_per_step(model, opt, cache, *shape, a.steps, rep)
    if rep.is_main:
        result.write_text(json.dumps(dt))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="tiny-encoder", choices=sorted(CONFIGS))
    ap.add_argument("--procs", type=int, nargs="+", default=[1], help="worker processes")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="per process")
    ap.add_argument("--shapes", type=parse_shape, nargs="+", default=[(1, 16), (8, 16)])
    ap.add_argument("--steps", type=int, default=5, help="timed steps per case (>= 1)")
    a = ap.parse_args(argv)
    if a.steps < 1 or any(n < 1 for n in (*a.threads, *a.procs)):
        ap.error(
            f"--steps, --procs and --threads must be >= 1, got {a.steps}, {a.procs} and {a.threads}"
        )
    with tempfile.TemporaryDirectory() as tmp:
        cache = build_cache(Path(tmp) / "cache.npz", 4, 48)
        result = Path(tmp) / "seconds.json"
        print("| processes | threads each | windows × frames | s / step | frames / s |")
        print("|---|---|---|---|---|")
        rates = []
        for procs in a.procs:
            for threads in a.threads:
                for windows, frames in a.shapes:
                    launch(procs, _time_case, a, cache, threads, (windows, frames), result,
                           fork_one=True)  # fmt: skip
                    dt = json.loads(result.read_text())
                    rates.append(windows * frames / dt)
                    print(
                        f"| {procs} | {threads} | {windows} × {frames} | {dt:.3f} "
                        f"| {rates[-1]:.1f} |",
                        flush=True,
                    )
    print(f"frames_per_s_ratio: {rates[-1] / rates[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
