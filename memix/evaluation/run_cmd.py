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

``DIR`` is a memix run folder (:mod:`memix.run_folder`): the manifest ``.memix-run.json``
marks it, the run holds an exclusive lock on it until it ends (a second run into it is
refused, naming the pid), a folder memix did not make is never written into if it holds one
of these names, and an output folder that is or contains an input is refused. A finished run
is replaced only with ``--restart``.

Resume: every ``--snapshot-every`` frames the run commits, under ``DIR/.work``, the frames since
the last commit (a segment ``seg_<first frame>.npz``), the recurrent state
(``snapshot_<frames done>.safetensors``) and the manifest ``progress.json`` naming both with
their checksums; replacing that one file is the commit (:mod:`memix.evaluation.resume_state`).
``--resume`` checks that manifest, segments and snapshot agree, continues after the last
commit and produces the same outputs as an uninterrupted run; the final files are assembled
from the segments once the stream is done. A run without ``--resume`` into a folder holding a
resumable partial run is refused (it would throw that work away); ``--restart`` discards it
and starts over. A full disk or a read-only folder stops the run with a message saying what
is kept and how to continue.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from memix.atomic import write_json
from memix.cli_text import plain_doc
from memix.errors import FrameSizeError, InputError, InputFileNotFoundError
from memix.evaluation.jobs import file_fingerprint, json_fingerprint, weights_fingerprint
from memix.evaluation.resume_state import (
    PROGRESS,
    ResumeState,
    RunWriteError,
    kept_text,
    open_partial,
)
from memix.evaluation.run_outputs import Segment, assemble, k_at_prediction, select_points
from memix.evaluation.runner import (
    add_backbone_arguments,
    check_out_dir,
    check_stream_file,
    check_stride_frames,
    resolve_backbone_weights,
)
from memix.evaluation.spec_args import add_spec_arguments, resolve_spec_arguments
from memix.frame_checks import at_frame
from memix.output_paths import check_given
from memix.progress import rate_text
from memix.run_folder import RunFolder

__all__ = ["add_run_parser", "run_main", "run_stream"]


def add_run_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a backbone with a policy over a stream (MCAP, PLY, TUM outputs)",
        description=plain_doc(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_backbone_arguments(p)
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
        help="discard a partial or finished run in --out and start over (without it, such a "
        "run is refused)",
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
    p.add_argument("--points-per-frame", type=int, default=2000, help="PLY/MCAP points per frame")
    p.add_argument("--max-points", type=int, default=1_000_000, help="PLY points in all")
    p.add_argument(
        "--conf-quantile", type=float, default=0.2, help="drop points below this conf quantile"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_main)


RUN_OUTPUTS = (
    "predictions.mcap",
    "points.ply",
    "trajectory.tum",
    "run.json",
    ".work",
)


def _inputs(stream: str, weights: str | None, policy: str) -> dict[str, str | None]:
    """The input files of a run, by flag (a policy preset name is not a file)."""
    return {
        "--stream": stream,
        "--weights": weights,
        "--policy": policy if Path(policy).is_file() else None,
    }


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
    from memix.evaluation.runner import PolicyRun, stream_length

    check_given(out, "--out", "an output folder ('.' for the current one)")
    if resume and restart:
        raise InputError(
            "--resume and --restart are alternatives: --resume continues the partial run in "
            "--out, --restart discards it; give one of them"
        )
    out = Path(out)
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
    weights, note = resolve_backbone_weights(backbone, config, weights)
    folder = RunFolder(out, "run", outputs=RUN_OUTPUTS)
    inputs = _inputs(stream, weights, policy)
    folder.check_inputs(inputs)
    folder.check_owned()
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
    try:
        with folder.lock():
            try:
                folder.check_owned()  # again under the lock: another run may have just begun
                state, finished = open_partial(run, out, fp, total, resume=resume, restart=restart)
                if finished is not None:
                    run.close()
                    folder.claim({k: v for k, v in inputs.items() if v}, state="complete")
                    print(f"{out}: run already complete ({finished.get('frames')} frames)",
                          file=sys.stderr)  # fmt: skip
                    return finished
                if not state.frames_done:
                    run.reset()
                folder.claim({k: v for k, v in inputs.items() if v}, state="running")
            except BaseException:
                run.close()
                raise
            if progress and note:  # after every check, so a refusal stays one message
                print(note, file=sys.stderr)
            if state.frames_done:
                print(f"resuming {out} at frame {state.frames_done}/{total}", file=sys.stderr)
            summary = _stream(
                run, state, stream, stride, frames, total, snapshot_every, progress,
                stop_after, points_per_frame, conf_quantile,
            )  # fmt: skip
            summary = {"fingerprint": fp, "settings": settings, **summary}
            if summary["frames"] < total:
                summary["interrupted"] = True
                folder.set_state("partial", frames_done=state.frames_done)
                return summary
            try:
                assemble(out, state.segment_paths(), max_points)
                write_json(out / "run.json", summary)
            except OSError as exc:
                raise RunWriteError(
                    f"{out}: cannot write the outputs ({exc.strerror or exc}); every frame is "
                    f"kept in {state.work}; fix the cause (free disk space, make the folder "
                    "writable) and rerun the same command with --resume"
                ) from None
            (state.work / PROGRESS).unlink()  # first: a .work without it is debris
            shutil.rmtree(state.work)
            folder.set_state("complete", frames=summary["frames"])
            return summary
    except BaseException as exc:
        _remove_debris(out, created, folder)
        if isinstance(exc, OSError) and not isinstance(exc, InputError | InputFileNotFoundError):
            raise RunWriteError(
                f"{out}: cannot write ({exc.strerror or exc}); {kept_text(out / '.work')}"
            ) from None
        if isinstance(exc, KeyboardInterrupt) and (out / ".work" / PROGRESS).exists():
            print(
                f"{out / '.work'}: the frames up to the last snapshot are kept; rerun the same "
                "command with --resume to continue",
                file=sys.stderr,
            )
        raise


def _stream(
    run: Any,
    state: ResumeState,
    stream: str,
    stride: int,
    frames: int | None,
    total: int,
    snapshot_every: int,
    progress: bool,
    stop_after: int | None,
    points_per_frame: int,
    conf_quantile: float,
) -> dict[str, Any]:
    """Step ``run`` over the frames after ``state.frames_done``, committing every
    ``snapshot_every`` frames and at the end; closes ``run``. Returns the summary's frame
    counts, fps and write counts."""
    from memix.evaluation.runner import iter_stream
    from memix.evaluation.scoring import detect_preprocessing

    start = state.frames_done
    state.work.mkdir(parents=True, exist_ok=True)
    bar = None
    if progress:
        from memix.progress import progress_bar

        bar = progress_bar(total, initial=start, desc=run.label)
    seg = Segment(start)
    preprocessing: str | None = None
    t0 = time.perf_counter()
    done_here = 0
    last = start
    try:
        for fr in iter_stream(stream, stride=stride, max_frames=frames, start=start):
            try:
                pred = run.step(fr.image)
            except FrameSizeError as exc:
                raise at_frame(exc, fr.index) from None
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
                    fr.intrinsics, fr.image.shape[:2], np.asarray(pred.depth).shape, preprocessing
                ),
                counts=run.write_counts(),
                mask=np.zeros(0, bool) if mask is None else mask,
                points=pts,
                colors=cols,
            )
            last = fr.index + 1
            done_here += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(rate_text(done_here, time.perf_counter() - t0))
            if len(seg) >= snapshot_every or last == total:
                try:
                    state.commit(seg, run.snapshot_tensors())
                except OSError as exc:
                    raise RunWriteError(
                        f"{state.work}: cannot store the resume state at frame {last} "
                        f"({exc.strerror or exc}); {kept_text(state.work)}"
                    ) from None
                seg = Segment(last)
            if stop_after is not None and done_here >= stop_after:
                break
    finally:
        if bar is not None:
            bar.close()
        counts = run.write_counts()
        run.close()
    elapsed = time.perf_counter() - t0
    return {
        "policy": run.label,
        "frames": state.frames_done if last < total else last,
        "total_frames": total,
        "fps_this_session": done_here / max(elapsed, 1e-9),
        "write_counts": counts.tolist(),
    }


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


def _remove_debris(out: Path, created: bool, folder: RunFolder) -> None:
    """After a failed run: drop a ``.work`` that cannot be resumed (no ``progress.json``), and
    ``out`` itself if this run created it and it is left empty. A resumable snapshot stays."""
    work = out / ".work"
    if work.is_dir() and not (work / PROGRESS).exists():
        shutil.rmtree(work, ignore_errors=True)
    if created:
        folder.remove_if_only_manifest()
        with contextlib.suppress(OSError):
            out.rmdir()  # only succeeds when empty


def run_main(args: argparse.Namespace) -> int:
    from memix.extras import require

    require("eval", "memix run")  # poses in predictions.mcap, trajectory output
    from memix.evaluation.runner import parse_options

    resolve_spec_arguments(args)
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
