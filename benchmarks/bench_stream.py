"""Replay speed and memory of memix_stream.

1. Frames per second replaying a 1,000-frame 512×384 stream (RGB + depth + intrinsics + pose,
   zstd chunks) through ``memix/StreamReplay-v0``, as a ratio to iterating the same file's raw
   MCAP messages with the ``mcap`` library in the same run. Two files: images as rgb8
   ``sensor_msgs/Image`` and as PNG ``CompressedImage`` (the PNG ratio includes PNG decoding).
2. Peak memory (max RSS, measured in fresh subprocesses) replaying a 10,000-frame 128×96
   file vs a 100-frame one.

The frames are a cycle of a few rendered synthetic views (rendering 1,000 distinct 512×384
views would dominate the runtime); every message is still written, compressed and read.

Timings alternate raw and replay passes over the same (page-cached) file and keep the best
of each, so both see the same machine conditions.

Usage: ``python benchmarks/bench_stream.py [--frames 1000] [--repeats 4] [--keep DIR]``.
Last line: ``replay_vs_raw: <rgb8 ratio>``.
"""

from __future__ import annotations

import argparse
import io
import os
import subprocess
import sys
import tempfile
import time

MEM_SCRIPT = """
import resource, sys
import memix_stream
from memix_stream.envs.replay import StreamReplayEnv
env = StreamReplayEnv(sys.argv[1])
env.reset()
n, done = 1, False
while not done:
    _, _, done, _, _ = env.step(0)
    n += 1
env.close()
print(n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def write_cycled(path: str, n: int, width: int, height: int, distinct: int, png: bool) -> None:
    from PIL import Image

    import memix_stream as ms
    from memix_stream import synth

    views = list(synth.generate(distinct, width=width, height=height, seed=11))
    blobs = []
    if png:
        for v in views:
            buf = io.BytesIO()
            Image.fromarray(v.image).save(buf, format="PNG")
            blobs.append(buf.getvalue())
    with ms.Recorder(path) as rec:
        for i in range(n):
            v = views[i % distinct]
            img = blobs[i % distinct] if png else v.image
            rec.add_frame(i * 33_333_333, img, depth=v.depth, intrinsics=v.intrinsics, pose=v.pose)


def raw_fps(path: str) -> tuple[float, float]:
    """(frames per wall second, frames per CPU second) iterating every raw message."""
    from mcap.reader import make_reader

    t0, c0 = time.perf_counter(), time.process_time()
    frames = 0
    with open(path, "rb") as f:
        for _schema, channel, msg in make_reader(f).iter_messages():
            _ = len(msg.data)
            frames += channel.topic.startswith("/camera/color/image")
    return frames / (time.perf_counter() - t0), frames / (time.process_time() - c0)


def replay_fps(path: str) -> tuple[float, float]:
    """(frames per wall second, frames per CPU second, all threads) through StreamReplay-v0."""
    import gymnasium as gym

    import memix_stream  # noqa: F401  (registers the env ids)

    env = gym.make("memix/StreamReplay-v0", path=path)
    t0, c0 = time.perf_counter(), time.process_time()
    env.reset()
    frames, done = 1, False
    while not done:
        _, _, done, _, _ = env.step(0)
        frames += 1
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return frames / dt, frames / dc


def peak_rss_kib(path: str) -> tuple[int, int]:
    out = subprocess.run(
        [sys.executable, "-c", MEM_SCRIPT, path], capture_output=True, text=True, check=True
    )
    n, rss = out.stdout.split()
    return int(n), int(rss)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--keep", help="write the files here instead of a temp dir")
    ap.add_argument("--repeats", type=int, default=4, help="interleaved timing runs (rgb8)")
    args = ap.parse_args()
    tmp = args.keep or tempfile.mkdtemp(prefix="bench_stream_")
    os.makedirs(tmp, exist_ok=True)
    ratios = {}
    for kind in ("rgb8", "png"):
        path = os.path.join(tmp, f"replay_{kind}.mcap")
        t0 = time.perf_counter()
        write_cycled(path, args.frames, 512, 384, distinct=6, png=kind == "png")
        size = os.path.getsize(path) / 2**20
        print(
            f"[{kind}] wrote {args.frames} frames 512x384 ({size:.0f} MiB) "
            f"in {time.perf_counter() - t0:.1f} s"
        )
        raw_fps(path)  # warm the page cache
        raws, reps = [], []
        for _ in range(args.repeats if kind == "rgb8" else 2):  # interleaved: same conditions
            raws.append(raw_fps(path))
            reps.append(replay_fps(path))
        raw, rep = max(r[0] for r in raws), max(r[0] for r in reps)  # best of n (wall)
        raw_cpu, rep_cpu = max(r[1] for r in raws), max(r[1] for r in reps)
        ratios[kind] = rep / raw
        print(
            f"[{kind}] raw mcap iteration {raw:8.1f} frames/s | "
            f"StreamReplay-v0 {rep:8.1f} frames/s | ratio {rep / raw:.3f} "
            f"(per CPU second: {raw_cpu:.1f} vs {rep_cpu:.1f}, ratio {rep_cpu / raw_cpu:.3f})"
        )
        os.unlink(path)
    rss = {}
    for n in (100, 10_000):
        path = os.path.join(tmp, f"mem_{n}.mcap")
        write_cycled(path, n, 128, 96, distinct=50, png=False)
        steps, kib = peak_rss_kib(path)
        assert steps == n, (steps, n)
        rss[n] = kib
        print(
            f"[memory] {n:6d} frames ({os.path.getsize(path) / 2**20:6.1f} MiB): "
            f"peak RSS {kib / 1024:7.1f} MiB"
        )
        os.unlink(path)
    print(f"peak_rss_10000_vs_100: {rss[10_000] / rss[100]:.3f}")
    print(f"replay_vs_raw_png: {ratios['png']:.3f}")
    print(f"replay_vs_raw: {ratios['rgb8']:.3f}")


if __name__ == "__main__":
    main()
