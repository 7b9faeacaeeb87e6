"""``memix bench``: frames per second and peak memory, with and without each MeMix variant.

Two parts, each policy measured in a **fresh child process** (so one measurement's allocations
cannot leak into the next):

1. **Speed and memory** (paper Table 5 layout): for each base rule (``--bases``, default
   ``cut3r,ttt3r``; also ``ttsa3r``) and its MeMix variant (``<base>_memix``), frames per
   second over ``--fps-frames`` frames after ``--warmup`` frames (median of ``--repeats``
   runs, base and variant interleaved so that load changes on a shared machine hit both), and
   the peak memory of the streaming loop.
2. **Memory against stream length**: one policy (``--growth-policy``, default ``ttt3r_memix``)
   streams ``--frames`` frames (default 200; 2000 for the paper's check); peak memory is read
   at frames 100, 200, 500, 1000, 2000, … The last line printed is
   ``memory_growth: <peak at the last frame / peak at 100>``.

Peak memory: on CUDA ``torch.cuda.max_memory_allocated`` (reset after warm-up); on CPU the
process's peak resident set (``VmHWM`` from ``/proc/self/status``, reset after warm-up by writing
5 to ``/proc/self/clear_refs``), which includes the interpreter and libraries, so the growth ratio
catches per-frame retention (e.g. keeping every frame's state) rather than measuring small
constant working sets. Predictions are discarded as they come; frames are synthetic RGB at
``--size`` (default 64x48, WIDTHxHEIGHT) unless ``--stream`` is given.

Defaults: ``--backbone cut3r`` with its shipped trained weights (``cut3r-synth-tiny``), one torch
thread per child (``--threads``), 30 timed frames after 3 warm-up frames, 3 repeats: a few
minutes on a laptop CPU. A progress bar counts the child runs (off under ``--no-progress``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from memix.cli_text import plain_doc
from memix.errors import InputError
from memix.evaluation.procmem import peak_rss_bytes, reset_peak_rss
from memix.evaluation.spec_args import add_spec_arguments, resolve_spec_arguments

__all__ = ["add_bench_parser", "bench_main", "measure"]

BASES = ("cut3r", "ttt3r", "ttsa3r")
DEFAULT_BASES = ("cut3r", "ttt3r")
DEFAULT_FRAMES = 200
CHECKPOINTS = (100, 200, 500, 1000, 2000, 5000, 10000)


def add_bench_parser(subparsers: Any) -> None:
    from memix.evaluation.runner import add_backbone_arguments

    p = subparsers.add_parser(
        "bench",
        help="fps and peak memory per policy, and memory vs stream length",
        description=plain_doc(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_backbone_arguments(p)
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    p.add_argument(
        "--streamer-opt", action="append", default=[], metavar="KEY=VALUE", help="streamer option"
    )
    p.add_argument(
        "--frames",
        type=int,
        default=DEFAULT_FRAMES,
        help=f"stream length of the memory run (default {DEFAULT_FRAMES}; ≥ 100; the paper's "
        "growth check uses 2000)",
    )
    p.add_argument(
        "--fps-frames", type=int, default=30, help="timed frames per policy (default 30)"
    )
    p.add_argument("--warmup", type=int, default=3, help="untimed frames first (default 3)")
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="fresh-process measurements per policy, base and MeMix interleaved (median fps; "
        "default 3)",
    )
    p.add_argument(
        "--size",
        default="64x48",
        help="synthetic frame size WIDTHxHEIGHT in pixels (default 64x48)",
    )
    p.add_argument(
        "--stream", default=None, help="stream .mcap to replay instead of synthetic frames"
    )
    p.add_argument(
        "--bases",
        default=",".join(DEFAULT_BASES),
        help=f"comma-separated base rules, each timed with its _memix variant (default "
        f"{','.join(DEFAULT_BASES)}; also ttsa3r)",
    )
    p.add_argument("--growth-policy", default="ttt3r_memix", help="policy of the memory run")
    p.add_argument("--skip-table", action="store_true", help="only the memory-vs-length run")
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    add_spec_arguments(p)  # the spec's backbone and stream; bench chooses its own policies
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is also off when stderr is not a terminal)",
    )
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=bench_main)


def _frames(size: str, stream: str | None, n: int) -> Any:
    import numpy as np

    if stream is not None:
        from memix.evaluation.runner import iter_stream

        count = 0
        while count < n:  # loop the file if it is shorter than n
            got = 0
            for fr in iter_stream(stream, max_frames=n - count):
                got += 1
                count += 1
                yield fr.image
            if got == 0:
                raise InputError(f"--stream {stream}: no frames")
        return
    w, h = _size(size)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    for i in range(n):
        yield np.roll(base, i, axis=1)


def _size(text: str) -> tuple[int, int]:
    """``"64x48"`` → (64, 48); :class:`InputError` for anything else."""
    from memix.sizes import parse_wxh

    return parse_wxh(text, "--size")


def _check_args(args: argparse.Namespace) -> None:
    """Refuse bad options before any child process starts (one clear message, no traceback)."""
    import memix
    from memix.evaluation.runner import (
        check_device,
        check_out_file,
        check_stream_file,
        parse_options,
    )

    for flag in ("fps_frames", "repeats", "frames"):
        if getattr(args, flag) < 1:
            raise InputError(f"--{flag.replace('_', '-')} must be ≥ 1, got {getattr(args, flag)}")
    if args.warmup < 0:
        raise InputError(f"--warmup must be ≥ 0, got {args.warmup}")
    if args.frames < CHECKPOINTS[0]:  # before the table: it was refused only after measuring
        raise InputError(
            f"--frames must be ≥ {CHECKPOINTS[0]} for the growth ratio; got {args.frames}"
        )
    _size(args.size)
    check_device(args.device)
    if args.stream is not None:
        check_stream_file(args.stream)
    parse_options(args.streamer_opt)
    if args.json is not None:  # --json '' must not silently skip the JSON file
        check_out_file(args.json, "--json")
    memix.get_registries().backbones.get(args.backbone)
    policies = [args.growth_policy]
    if not args.skip_table:
        bases = [b for b in args.bases.split(",") if b]
        if not bases:
            raise InputError("--bases: give at least one base rule, e.g. cut3r,ttt3r")
        policies += [p for b in bases for p in (b, f"{b}_memix")]
    for policy in policies:
        memix.load_policy(policy)


def measure(
    backbone: str,
    policy: str,
    *,
    config: str | None,
    weights: str | None,
    device: str,
    frames: int,
    warmup: int,
    size: str,
    stream: str | None,
    checkpoints: tuple[int, ...] = (),
    threads: int | None = None,
    streamer_options: dict[str, Any] | None = None,
    backbone_options: dict[str, Any] | None = None,
    adapter_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Stream ``warmup + frames`` frames with ``policy``; fps and peak memory (this process)."""
    import torch

    from memix.evaluation.runner import PolicyRun

    run = PolicyRun(
        backbone,
        policy,
        config=config,
        weights=weights,
        device=device,
        threads=threads,
        streamer_options=streamer_options,
        backbone_options=backbone_options,
        adapter_options=adapter_options,
    )
    cuda = device.startswith("cuda")
    run.reset()
    source = _frames(size, stream, warmup + frames)
    for _ in range(warmup):
        run.step(next(source))
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    rss_reset = reset_peak_rss()

    def peak() -> int:
        return int(torch.cuda.max_memory_allocated()) if cuda else peak_rss_bytes()

    marks: dict[int, int] = {}
    t0 = time.perf_counter()
    for i, image in enumerate(source, 1):
        run.step(image)
        if i in checkpoints:
            marks[i] = peak()
    if cuda:
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - t0
    out = {
        "policy": policy,
        "frames": frames,
        "fps": frames / elapsed,
        "peak_bytes": peak(),
        "memory_kind": "cuda_max_allocated" if cuda else "process_peak_rss",
        "peak_reset": cuda or rss_reset,
        "checkpoints": {str(k): v for k, v in marks.items()},
    }
    run.close()
    return out


def _child(
    args: argparse.Namespace, policy: str, frames: int, checkpoints: tuple[int, ...]
) -> dict[str, Any]:
    from memix.evaluation.runner import parse_options

    spec = {
        "backbone": args.backbone,
        "policy": policy,
        "config": args.config,
        "weights": args.weights,
        "device": args.device,
        "frames": frames,
        "warmup": args.warmup,
        "size": args.size,
        "stream": args.stream,
        "checkpoints": list(checkpoints),
        "threads": args.threads,
        "streamer_options": parse_options(args.streamer_opt),
        "backbone_options": args.backbone_options,
        "adapter_options": args.adapter_options,
    }
    cmd = [sys.executable, "-m", "memix.cli", "bench", "--child", json.dumps(spec)]
    env = dict(os.environ)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode == 2 and "memix: error: " in proc.stderr:  # a user error, no traceback
        text = proc.stderr.rsplit("memix: error: ", 1)[1].strip()
        raise InputError(f"bench run of {policy!r}: {text}")
    if proc.returncode != 0:
        raise RuntimeError(f"bench child for {policy!r} failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median fps over repeated runs; peak memory is the largest seen."""
    import statistics

    out = dict(runs[0])
    out["fps"] = statistics.median(r["fps"] for r in runs)
    out["fps_runs"] = [r["fps"] for r in runs]
    out["peak_bytes"] = max(r["peak_bytes"] for r in runs)
    return out


def _model_words(config: str | None, given: str | None, weights: str | None) -> str:
    """The header's model description: ``config X, weights Y`` without a ``None``."""
    cfg = (
        f"config {config}"
        if config
        else ("config from the weights" if weights else "default config")
    )
    w = f"weights {given or Path(weights).stem}" if weights else "seeded random weights"
    return f"{cfg}, {w}"


def _mb(b: int) -> str:
    return f"{b / 2**20:.1f}"


def bench_main(args: argparse.Namespace) -> int:
    if args.child is not None:
        spec = json.loads(args.child)
        spec["checkpoints"] = tuple(spec["checkpoints"])
        res = measure(spec.pop("backbone"), spec.pop("policy"), **spec)
        print(json.dumps(res))
        return 0
    resolve_spec_arguments(args)
    from memix.evaluation.runner import resolve_backbone_weights

    _check_args(args)
    given = args.weights
    args.weights, note = resolve_backbone_weights(args.backbone, args.config, args.weights)
    if note:
        print(note, file=sys.stderr)
    results: dict[str, Any] = {
        "backbone": args.backbone,
        "config": args.config,
        "weights": args.weights,
        "device": args.device,
        "threads": args.threads,
    }
    model = _model_words(args.config, given, args.weights)
    from memix.progress import progress_bar

    bases = [] if args.skip_table else [b for b in args.bases.split(",") if b]
    bar = progress_bar(
        len(bases) * 2 * max(1, args.repeats) + 1,
        desc="bench",
        unit="run",
        enabled=not args.no_progress,
    )
    try:
        return _bench(args, results, model, bases, bar)
    finally:
        bar.close()


def _bench(
    args: argparse.Namespace, results: dict[str, Any], model: str, bases: list[str], bar: Any
) -> int:
    """The table and the memory run (``bar`` advances once per child process)."""

    def child(policy: str, frames: int, checkpoints: tuple[int, ...]) -> dict[str, Any]:
        bar.set_postfix_str(policy)
        out = _child(args, policy, frames, checkpoints)
        bar.update(1)
        return out

    if not args.skip_table:
        rows = []
        print(
            f"# memix bench: backbone {args.backbone}, {model}, device {args.device}, "
            f"{args.threads} thread{'s' if args.threads != 1 else ''}"
        )
        print(
            f"# speed/memory over {args.fps_frames} frames after {args.warmup} warm-up frames; "
            f"median fps of {args.repeats} interleaved fresh-process runs"
        )
        print("| Method | FPS | Peak mem (MB) | +MeMix FPS | +MeMix peak (MB) | ΔFPS | Δmem |")
        print("|---|---|---|---|---|---|---|")
        for base in bases:
            runs_a, runs_m = [], []
            for _ in range(max(1, args.repeats)):
                runs_a.append(child(base, args.fps_frames, ()))
                runs_m.append(child(f"{base}_memix", args.fps_frames, ()))
            a, m = _median_run(runs_a), _median_run(runs_m)
            d_fps = (m["fps"] - a["fps"]) / a["fps"] * 100
            d_mem = (m["peak_bytes"] - a["peak_bytes"]) / a["peak_bytes"] * 100
            print(
                f"| {base} | {a['fps']:.1f} | {_mb(a['peak_bytes'])} | {m['fps']:.1f} | "
                f"{_mb(m['peak_bytes'])} | {d_fps:+.1f}% | {d_mem:+.1f}% |",
                flush=True,
            )
            rows.append({"base": a, "memix": m})
        results["table"] = rows
    checks = tuple(c for c in CHECKPOINTS if c <= args.frames)
    if args.frames not in checks:
        checks = (*checks, args.frames)
    g = child(args.growth_policy, args.frames, checks)
    results["growth"] = g
    print(f"# memory vs stream length ({args.growth_policy}, {g['memory_kind']}):")
    for k, v in g["checkpoints"].items():
        print(f"frame {int(k):>6}: peak {_mb(v)} MB")
    p100 = g["checkpoints"]["100"]
    last = g["checkpoints"][str(checks[-1])]
    ratio = last / p100
    results["memory_growth"] = ratio
    print(f"fps ({args.growth_policy}, {args.frames} frames): {g['fps']:.1f}")
    if args.json:
        from memix.atomic import write_json

        write_json(Path(args.json), results)
    print(f"memory_growth: {ratio:.4f}")
    return 0
