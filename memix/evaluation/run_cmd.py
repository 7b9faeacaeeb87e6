"""``memix run``: one backbone with one policy over one stream, with viewable outputs.

Outputs in ``--out DIR`` (each written atomically: temp file + ``os.replace``):

* ``predictions.mcap``: per-frame image, depth, confidence, world points, predicted (and GT)
  poses, per-token write counts and masks (:mod:`memix.evaluation.prediction_mcap`); opens in
  Foxglove, and ``memix_stream.open`` reads it back as a stream.
* ``points.ply``: binary PLY of the world points with confidence above the per-frame
  ``--conf-quantile`` quantile, at most ``--points-per-frame`` per frame and ``--max-points``
  in all (deterministic subsampling), coloured by the image.
* ``trajectory.tum``: predicted camera-to-world poses, TUM format (stream timestamps in s).
* ``run.json``: settings, frame count, fps, final per-token write counts.

Resume: every ``--snapshot-every`` frames the run stores, under ``DIR/.work``, the frames since the
last snapshot (a segment ``seg_<first frame>.npz``), then the recurrent state
(``snapshot.safetensors``: the streamer's and the update session's tensors) and ``progress.json``.
``--resume`` continues after the last snapshot and produces the same outputs as an uninterrupted
run; the final files are assembled from the segments once the stream is done. A run without
``--resume`` into a folder holding a resumable partial run is refused (it would throw that work
away); ``--restart`` discards it and starts over.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from memix.atomic import atomic_path, write_json
from memix.errors import InputError
from memix.evaluation.jobs import file_fingerprint, json_fingerprint, weights_fingerprint
from memix.evaluation.run_outputs import Segment, assemble, k_at_prediction, select_points
from memix.evaluation.runner import (
    check_out_dir,
    check_stream_file,
    check_stride_frames,
    random_weights_note,
)
from memix.evaluation.spec_args import add_spec_arguments, resolve_spec_arguments
from memix.output_paths import check_given

__all__ = ["add_run_parser", "run_main", "run_stream"]


def add_run_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a backbone with a policy over a stream (MCAP, PLY, TUM outputs)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--backbone", default=None, help="registered backbone name (toy, cut3r, …; or --spec)"
    )
    p.add_argument("--config", default=None, help="backbone configuration name")
    p.add_argument("--weights", default=None, help="weights file")
    p.add_argument("--policy", default=None, help="preset name or policy YAML file (or --spec)")
    p.add_argument("--stream", default=None, help="input stream .mcap (or --spec)")
    add_spec_arguments(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=None, help="process at most N frames")
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame")
    p.add_argument("--resume", action="store_true", help="continue from the last snapshot in --out")
    p.add_argument(
        "--restart",
        action="store_true",
        help="discard a partial run in --out and start over (without it, such a run is refused)",
    )
    p.add_argument("--snapshot-every", type=int, default=50, help="frames between snapshots")
    p.add_argument("--device", default="cpu", help="torch device")
    p.add_argument(
        "--streamer-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="option for the backbone's streamer (repeat), e.g. crop=false",
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--points-per-frame", type=int, default=2000, help="PLY/MCAP points per frame")
    p.add_argument("--max-points", type=int, default=1_000_000, help="PLY points in all")
    p.add_argument(
        "--conf-quantile", type=float, default=0.2, help="drop points below this conf quantile"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_main)


def _read_json(path: Path, run: Any, instead: str) -> dict[str, Any]:
    """A JSON object written by an earlier run, or :class:`InputError` (the run is closed)
    saying what to rerun ``instead``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
    except (OSError, ValueError) as exc:
        run.close()
        raise InputError(
            f"{path}: unreadable ({exc}); {instead} (discards the earlier run) or use another --out"
        ) from exc
    return data


def _frames_done(prog_path: Path) -> str:
    """`` (N frames done)`` from a partial run's ``progress.json``, or "" if unreadable."""
    try:
        done = int(json.loads(prog_path.read_text(encoding="utf-8"))["frames_done"])
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    return f" ({done} frames done)"


def run_stream(
    *,
    backbone: str,
    policy: str,
    stream: str,
    out: str | Path,
    config: str | None = None,
    weights: str | None = None,
    frames: int | None = None,
    stride: int = 1,
    resume: bool = False,
    restart: bool = False,
    snapshot_every: int = 50,
    device: str = "cpu",
    threads: int | None = None,
    streamer_options: dict[str, Any] | None = None,
    backbone_options: dict[str, Any] | None = None,
    adapter_options: dict[str, Any] | None = None,
    points_per_frame: int = 2000,
    max_points: int = 1_000_000,
    conf_quantile: float = 0.2,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Python entry point of ``memix run`` (see module docstring).

    ``stop_after`` (tests) stops after that many frames of *this call* as if interrupted, leaving
    the last snapshot in place. Returns the ``run.json`` summary (or a partial one if stopped).
    """
    from safetensors.torch import load_file, save_file

    from memix.evaluation.runner import PolicyRun, iter_stream, stream_length
    from memix.evaluation.scoring import detect_preprocessing
    from memix.snapshots import restore_snapshot

    check_given(out, "--out", "an output folder ('.' for the current one)")
    if resume and restart:
        raise InputError(
            "--resume and --restart are alternatives: --resume continues the partial run in "
            "--out, --restart discards it; give one of them"
        )
    out = Path(out)
    work = out / ".work"
    check_stream_file(stream)
    check_stride_frames(stride, frames)
    if snapshot_every < 1:
        raise InputError(f"--snapshot-every must be ≥ 1, got {snapshot_every}")
    for flag, value in (("--points-per-frame", points_per_frame), ("--max-points", max_points)):
        if value < 0:
            raise InputError(f"{flag} must be ≥ 0, got {value}")
    if not 0.0 <= conf_quantile <= 1.0:  # also refuses NaN (it silently dropped every point)
        raise InputError(f"--conf-quantile must be in [0, 1], got {conf_quantile}")
    _precheck_out(out)
    # Everything that can refuse the arguments (device, threads, policy, backbone, config,
    # weights, streamer options, the stream's content) runs before the folder is created.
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
    try:
        total = stream_length(stream, stride=stride, max_frames=frames)
        if total == 0:
            raise InputError(f"--stream {stream}: no frames (stride {stride}, --frames {frames})")
        created = not out.exists()
        check_out_dir(out)
    except BaseException:
        run.close()
        raise
    note = random_weights_note(backbone, config, weights)
    if progress and note:  # after every check, so a refusal stays one message
        print(note, file=sys.stderr)
    try:
        settings = {
            "backbone": backbone,
            "config": config,
            "weights": weights,
            "weights_content": weights_fingerprint(weights),
            "policy": run.policy.to_yaml(),
            "stream": str(Path(stream).resolve()),
            "stream_content": file_fingerprint(stream),
            "frames": frames,
            "stride": stride,
            "streamer_options": dict(streamer_options or {}),
            "points_per_frame": points_per_frame,
            "conf_quantile": conf_quantile,
        }
        # only when set, so runs without options keep their fingerprints (and resume)
        if backbone_options:
            settings["backbone_options"] = dict(backbone_options)
        if adapter_options:
            settings["adapter_options"] = dict(adapter_options)
        fp = json_fingerprint(settings)
        done_path = out / "run.json"
        if resume and done_path.exists() and not (work / "progress.json").exists():
            prev = _read_json(done_path, run, "rerun without --resume")
            if prev.get("fingerprint") == fp:
                run.close()
                print(f"{out}: run already complete ({prev.get('frames')} frames)", file=sys.stderr)
                return prev
            run.close()
            raise InputError(
                f"{done_path}: the finished run in {out} used other settings; rerun without "
                "--resume (replaces its outputs) or use another --out"
            )
        if not resume and done_path.exists() and progress:
            print(
                f"{out}: holds a finished run; this run replaces its outputs when it completes "
                "(until then they are kept; use another --out to keep both)",
                file=sys.stderr,
            )
        start = 0
        segments: list[str] = []
        run.reset()
        prog_path = work / "progress.json"
        if resume and prog_path.exists():
            prog = _read_json(prog_path, run, "rerun with --restart instead of --resume")
            if prog.get("fingerprint") != fp:
                run.close()
                raise InputError(
                    f"{prog_path}: the partial run in {out} used other settings; "
                    "rerun with --restart instead of --resume (discards it) or use another --out"
                )
            try:
                start = int(prog["frames_done"])
                segments = [str(name) for name in prog["segments"]]
                missing = [n for n in segments if not (work / n).is_file()]
                if missing:
                    raise ValueError(f"segment file(s) {', '.join(missing)} missing")
                if not 0 < start <= total:
                    raise ValueError(f"frames_done {start} is not in 1..{total}")
                snapshot = load_file(str(work / "snapshot.safetensors"))
                restore_snapshot(run, snapshot, work / "snapshot.safetensors")  # checks first
            except Exception as exc:
                run.close()
                raise InputError(
                    f"{work}: the partial run cannot be resumed ({type(exc).__name__}: {exc}); "
                    "rerun with --restart instead of --resume (discards it) or use another --out"
                ) from exc
        elif work.exists():
            if prog_path.exists() and not restart:  # never throw resumable work away unasked
                run.close()
                raise InputError(
                    f"{out}: holds a partial run{_frames_done(prog_path)}; pass --resume to "
                    "continue it, --restart to discard it and start over, or use another --out"
                )
            if prog_path.exists():
                print(f"{work}: discarding a partial run (--restart)", file=sys.stderr)
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        if start:
            print(f"resuming {out} at frame {start}/{total}", file=sys.stderr)

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=start, unit="frame", desc=run.label, dynamic_ncols=True)
        seg = Segment(start)
        preprocessing: str | None = None
        t0 = time.perf_counter()
        done_here = 0
        stopped = False
        last = start
        try:
            for fr in iter_stream(stream, stride=stride, max_frames=frames, start=start):
                pred = run.step(fr.image)
                if preprocessing is None:
                    preprocessing = detect_preprocessing(fr.image, np.asarray(pred.rgb))
                pts, cols = select_points(
                    np.asarray(pred.pts3d_world),
                    np.asarray(pred.conf),
                    np.asarray(pred.rgb),
                    conf_quantile,
                    points_per_frame,
                    seed=fr.index,
                )
                mask = run.last_mask()
                seg.add(
                    t=np.int64(fr.timestamp_ns if fr.timestamp_ns is not None else fr.index),
                    rgb=np.asarray(pred.rgb, np.uint8),
                    depth=np.asarray(pred.depth, np.float32),
                    conf=np.asarray(pred.conf, np.float32),
                    pose=np.asarray(pred.camera_pose, np.float64),
                    gt_pose=np.full((4, 4), np.nan) if fr.pose is None else fr.pose,
                    intrinsics=k_at_prediction(
                        fr.intrinsics,
                        fr.image.shape[:2],
                        np.asarray(pred.depth).shape,
                        preprocessing,
                    ),
                    counts=run.write_counts(),
                    mask=np.zeros(0, bool) if mask is None else mask,
                    points=pts,
                    colors=cols,
                    npoints=np.int64(pts.shape[0]),
                )
                last = fr.index + 1
                done_here += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(fps=f"{done_here / max(time.perf_counter() - t0, 1e-9):.1f}")
                if len(seg) >= snapshot_every or last == total:
                    name = f"seg_{seg.first:08d}.npz"
                    seg.save(work / name)
                    if name not in segments:
                        segments.append(name)
                    with atomic_path(work / "snapshot.safetensors") as tmp:
                        save_file(run.snapshot_tensors(), str(tmp))
                    write_json(
                        prog_path, {"fingerprint": fp, "frames_done": last, "segments": segments}
                    )
                    seg = Segment(last)
                if stop_after is not None and done_here >= stop_after:
                    stopped = True
                    break
        finally:
            if bar is not None:
                bar.close()
            counts = run.write_counts()
            run.close()
        elapsed = time.perf_counter() - t0
        summary: dict[str, Any] = {
            "fingerprint": fp,
            "settings": settings,
            "policy": run.label,
            "frames": last,
            "total_frames": total,
            "fps_this_session": done_here / max(elapsed, 1e-9),
            "write_counts": counts.tolist(),
        }
        if stopped and last < total:
            summary["interrupted"] = True
            return summary
        assemble(out, work, segments, max_points)
        write_json(out / "run.json", summary)
        shutil.rmtree(work)
        return summary
    except BaseException as exc:
        _remove_debris(out, created)
        if isinstance(exc, KeyboardInterrupt) and (work / "progress.json").exists():
            print(
                f"{work}: the frames up to the last snapshot are kept; rerun the same command "
                "with --resume to continue",
                file=sys.stderr,
            )
        raise


def _precheck_out(out: Path) -> None:
    """The side-effect-free part of ``check_out_dir``: refuse a non-folder ``--out``, or one
    whose nearest existing ancestor cannot be written, before any model is built."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder; give a folder path")
    probe = out
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(f"--out {out}: cannot create the folder: {probe} is not a folder")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        what = "the output folder" if probe == out else f"its parent {probe}"
        raise InputError(f"--out {out}: {what} is not writable")


def _remove_debris(out: Path, created: bool) -> None:
    """After a failed run: drop a ``.work`` that cannot be resumed (no ``progress.json``), and
    ``out`` itself if this run created it and it is left empty. A resumable snapshot stays."""
    work = out / ".work"
    if work.is_dir() and not (work / "progress.json").exists():
        shutil.rmtree(work, ignore_errors=True)
    if created:
        with contextlib.suppress(OSError):
            out.rmdir()  # only succeeds when empty


def run_main(args: argparse.Namespace) -> int:
    from memix.evaluation.runner import parse_options

    resolve_spec_arguments(args, default_backbone=None)
    for flag in ("policy", "stream"):
        if getattr(args, flag) is None:
            raise InputError(f"--{flag} is required (or give --spec SPEC with a {flag})")
    summary = run_stream(
        backbone=args.backbone,
        policy=args.policy,
        stream=args.stream,
        out=args.out,
        config=args.config,
        weights=args.weights,
        frames=args.frames,
        stride=args.stride,
        resume=args.resume,
        restart=args.restart,
        snapshot_every=args.snapshot_every,
        device=args.device,
        threads=args.threads,
        streamer_options=parse_options(args.streamer_opt),
        backbone_options=args.backbone_options,
        adapter_options=args.adapter_options,
        points_per_frame=args.points_per_frame,
        max_points=args.max_points,
        conf_quantile=args.conf_quantile,
        progress=not args.no_progress,
    )
    c = np.asarray(summary["write_counts"])
    print(
        f"{summary['policy']}: {summary['frames']} frame{'' if summary['frames'] == 1 else 's'}, "
        f"write counts min/mean/max {c.min()}/{c.mean():.1f}/{c.max()} → {args.out}"
    )
    return 0
