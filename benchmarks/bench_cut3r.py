"""Per-frame latency and peak memory of CUT3R under six update rules, as ratios to ``cut3r``.

The full ``cut3r-224-linear`` configuration (748 M parameters, random weights, float32, CPU)
runs 224×224 frames. The rules — by default ``cut3r``, ``cut3r_memix``, ``ttt3r``,
``ttt3r_memix``, ``ttsa3r``, ``ttsa3r_memix`` (memix presets, attached through the CUT3R hook
file; ``--rules`` picks a subset) — each get their own model instance sharing one set of
weights and their own stream, and are stepped **interleaved**: every round runs one frame of
each rule, each MeMix rule right next to its base rule (order ``cut3r, cut3r_memix,
ttt3r_memix, ttt3r, ttsa3r, ttsa3r_memix``, reversed every other round), so machine load
affects all alike. A ratio is the median over rounds of the per-round ratio of the two
frames (paired: slow drifts of the machine's load cancel).
Per rule the script reports the median per-frame **CPU time of the computing thread**
(``time.thread_time``; torch runs single-threaded by default here, so this is all of the
frame's compute, and other processes on a shared machine do not inflate it as they do wall
time; ratios use it), the median wall time, and the median per-frame peak RSS above the
pre-frame RSS (Linux ``VmHWM`` reset through ``/proc/self/clear_refs`` before each frame: the
transient working memory of one frame, the 3 GB of shared weights excluded), both as ratios
to ``cut3r``; also each MeMix rule against its base rule.

Targets: every MeMix rule against its base (``cut3r_memix``/``cut3r``, ``ttt3r_memix``/``ttt3r``,
``ttsa3r_memix``/``ttsa3r``) ≤ 1.02 (latency and memory); ``ttt3r``/``cut3r`` and
``ttsa3r``/``cut3r`` ≤ 1.05 (latency). The last line is ``memix_overhead: <worst MeMix/base
ratio>`` over latency and memory.

Usage: ``python benchmarks/bench_cut3r.py [--rounds N] [--warmup W] [--threads T]
[--config NAME] [--size PX] [--rules R,R,…]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np
import torch

from memix.evaluation.procmem import reset_peak_rss, status_kb

RULES = ("cut3r", "cut3r_memix", "ttt3r_memix", "ttt3r", "ttsa3r", "ttsa3r_memix")
"""Every rule, in the interleaving order (each MeMix rule next to its base)."""
BASES = {"cut3r_memix": "cut3r", "ttt3r_memix": "ttt3r", "ttsa3r_memix": "ttsa3r"}
DENSE = ("ttt3r", "ttsa3r")
"""Dense-gate rules held to ≤ 1.05× ``cut3r``."""


ENGINE_CALLS = ("begin_frame", "attention", "layer", "commit", "commit_slot", "prefix_read_mask")
"""The update session's methods the CUT3R hook file calls during a frame: all of memix's work."""


def _time_engine_calls(session: object, clock) -> list[float]:
    """Wrap the session's per-frame methods (instance attributes shadow the class's, and the
    hook file looks them up at call time) so that the time spent in memix code is summed into
    the returned one-element list; nested calls are counted once."""
    total = [0.0]
    depth = [0]

    def wrap(fn):
        def timed(*args, **kwargs):
            depth[0] += 1
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    total[0] += clock() - start

        return timed

    for name in ENGINE_CALLS:
        if hasattr(session, name):
            setattr(session, name, wrap(getattr(session, name)))
    return total


def _shared_instances(n: int, config: str, seed: int):
    """``n`` Cut3rModel instances sharing the parameters of one randomly initialised model."""
    from memix_cut3r.loading import build_model
    from memix_cut3r.model import Cut3rModel

    first = build_model(config, seed=seed)
    models = [first]
    sd = first.state_dict()
    for _ in range(n - 1):
        with torch.device("meta"):
            m = Cut3rModel(first.config)
        m.load_state_dict(sd, strict=True, assign=True)
        models.append(m.eval())
    return models


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="cut3r-224-linear")
    ap.add_argument("--size", type=int, default=224, help="square frame size (pixels)")
    ap.add_argument("--rounds", type=int, default=12, help="timed frames per rule")
    ap.add_argument("--warmup", type=int, default=2, help="untimed frames per rule first")
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (1: ratios of thread CPU time; more: of wall time)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--rules",
        default=",".join(RULES),
        help=f"comma-separated subset of {','.join(RULES)} (cut3r is always run)",
    )
    args = ap.parse_args(argv)
    rules = ("cut3r", *(r for r in RULES if r != "cut3r" and r in args.rules.split(",")))
    unknown = sorted(set(args.rules.split(",")) - set(RULES))
    if unknown:
        ap.error(f"--rules: unknown rule(s) {', '.join(unknown)}; valid: {', '.join(RULES)}")
    if os.environ.get("MALLOC_MMAP_THRESHOLD_") is None and sys.platform.startswith("linux"):
        # a fixed mmap threshold makes glibc return freed blocks to the OS at once, so the
        # per-frame peak RSS measures what the frame allocates (not what the allocator kept)
        env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536")
        argv = sys.argv[1:] if argv is None else argv
        os.execve(sys.executable, [sys.executable, os.path.abspath(__file__), *argv], env)
    torch.set_num_threads(args.threads)

    from memix_cut3r.streaming import Cut3rStreamer
    from memix_cut3r.testing import make_frames

    t0 = time.perf_counter()
    models = _shared_instances(len(rules), args.config, args.seed)
    streams = {
        rule: Cut3rStreamer(m, policy=rule, size=args.size) for rule, m in zip(rules, models)
    }
    clock = time.thread_time if args.threads == 1 else time.perf_counter
    engine_time = {rule: _time_engine_calls(st.session, clock) for rule, st in streams.items()}
    n_frames = args.warmup + args.rounds
    frames = make_frames(n_frames, h=args.size, w=args.size, seed=args.seed)
    print(
        f"# {args.config}: {sum(p.numel() for p in models[0].parameters()) / 1e6:.0f} M "
        f"parameters, {args.size}x{args.size} frames, {args.threads} thread(s), "
        f"setup {time.perf_counter() - t0:.1f} s"
    )
    peak_ok = reset_peak_rss()
    memix_times: dict[str, list[float]] = {r: [] for r in rules}
    times: dict[str, list[float]] = {r: [] for r in rules}
    walls: dict[str, list[float]] = {r: [] for r in rules}
    mems: dict[str, list[float]] = {r: [] for r in rules}
    pair_order = tuple(r for r in RULES if r in rules)
    for i in range(n_frames):
        order = pair_order if i % 2 == 0 else pair_order[::-1]
        for rule in order:
            rss0 = status_kb("VmRSS")
            reset_peak_rss()
            e0 = engine_time[rule][0]
            t, c = time.perf_counter(), time.thread_time()
            pred = streams[rule].step(frames[i])
            dc, dt = time.thread_time() - c, time.perf_counter() - t
            de = engine_time[rule][0] - e0
            extra = (status_kb("VmHWM") - rss0) / 1024 if peak_ok else float("nan")
            assert np.isfinite(pred.depth).all(), rule
            if i >= args.warmup:
                times[rule].append(dc if args.threads == 1 else dt)
                memix_times[rule].append(de)
                walls[rule].append(dt)
                mems[rule].append(extra)
    for s in streams.values():
        s.close()

    def paired(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))

    med_t = {r: statistics.median(times[r]) for r in rules}
    median_t = {r: statistics.median(walls[r]) for r in rules}
    med_m = {r: statistics.median(mems[r]) for r in rules}
    print(
        f"{'rule':<13} {'cpu ms':>9} {'x cut3r':>8} {'wall ms':>10} {'x cut3r':>8} "
        f"{'frame MiB':>10} {'x cut3r':>8}"
    )
    for r in pair_order:
        print(
            f"{r:<13} {1000 * med_t[r]:9.1f} {paired(r, 'cut3r'):8.3f} "
            f"{1000 * median_t[r]:10.1f} {median_t[r] / median_t['cut3r']:8.3f} "
            f"{med_m[r]:10.1f} {med_m[r] / med_m['cut3r']:8.3f}"
        )

    print(
        "memix code per frame (the session's calls from the hook file, timed inside the frame; "
        "free of the frame-to-frame noise of the ratios above):"
    )
    for r in pair_order:
        share = statistics.median(m / t for m, t in zip(memix_times[r], times[r], strict=True))
        print(f"  {r:<13} {1000 * statistics.median(memix_times[r]):8.1f} ms  {100 * share:6.2f} %")
    worst = 0.0
    for memix_rule, base in BASES.items():
        if memix_rule not in rules or base not in rules:
            continue
        lat = paired(memix_rule, base)
        mem = med_m[memix_rule] / med_m[base]
        worst = max(worst, lat, mem if np.isfinite(mem) else 0.0)
        print(
            f"{memix_rule} / {base}: latency {lat:.3f}x, frame memory {mem:.3f}x (target <= 1.02)"
        )
    for dense in (r for r in DENSE if r in rules):
        print(f"{dense} / cut3r: latency {paired(dense, 'cut3r'):.3f}x (target <= 1.05)")
    print(f"memix_overhead: {worst:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
