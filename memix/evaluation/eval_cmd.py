"""``memix eval {pose,depth,recon,all}``: every policy on every stream, then a report.

Steps: build the task list (policy × stream; each task scores every ``--frames`` prefix), skip the
jobs already stored under ``<out>/jobs`` with the same settings fingerprint, run the rest
(serially, ``--workers N`` processes, or ``--ray ADDRESS``: one of the two), store each job
result atomically as it arrives, then write ``report.md``, ``table.csv``, ``table.json`` and the
plots from every stored result. An interrupted eval therefore resumes without recomputing
finished jobs. Each ``--policy`` and ``--stream`` is given once.

``--out`` is a memix run folder (:mod:`memix.run_folder`): marked by ``.memix-run.json``,
locked for the whole eval (a second eval into it is refused, naming the pid), refused if it
is, or contains, an input, or if memix did not make it and it holds one of these outputs.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from memix.cli_text import plain_doc
from memix.errors import InputError, MemixError
from memix.evaluation.jobs import (
    EvalSettings,
    JobStore,
    Task,
    file_fingerprint,
    policy_fingerprint,
    safe_name,
    weights_fingerprint,
)
from memix.evaluation.spec_args import add_spec_arguments, resolve_spec_arguments
from memix.run_folder import RunFolder

__all__ = ["add_eval_parser", "eval_main", "run_eval"]

TASKS = ("pose", "depth", "recon")


EVAL_OUTPUTS = (
    "settings.json",
    "jobs",
    "report.md",
    "table.csv",
    "table.json",
    "ate_vs_frames.png",
    "trajectories.png",
    "depth_vs_horizon.png",
    "write_counts.png",
)


def _frames(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(sorted({int(x) for x in text.split(",") if x.strip()}))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--frames: expected comma-separated positive integers like 100,300,500; got {text!r}"
        ) from None
    if not vals or vals[0] < 2:
        raise argparse.ArgumentTypeError(
            f"--frames: every N must be ≥ 2 (Sim(3) alignment); got {text!r}"
        )
    return vals


def _align_modes(text: str) -> str:
    from memix.metrics.depth import ALIGN_MODES

    modes = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in modes if m not in ALIGN_MODES]
    if not modes or bad:
        raise argparse.ArgumentTypeError(
            f"--depth-align: {', '.join(bad) or 'nothing'} is not a mode; valid: "
            f"{', '.join(ALIGN_MODES)} (comma-separated)"
        )
    return ",".join(dict.fromkeys(modes))


def _recon_crop(text: str) -> int | None:
    """``--recon-crop``: a window side in pixels; ``0`` or ``none`` is the whole frame (None)."""
    if text.strip().lower() in ("0", "none"):
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--recon-crop: expected a window side in pixels like 224, or 0 / none for the "
            f"whole frame; got {text!r}"
        ) from None


def add_eval_parser(subparsers: Any) -> None:
    from memix.evaluation.runner import add_backbone_arguments

    p = subparsers.add_parser(
        "eval",
        help="evaluate policies on streams (pose / depth / recon) and write a report",
        description=plain_doc(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("task", choices=[*TASKS, "all"], help="which protocol(s) to score")
    add_backbone_arguments(p)
    p.add_argument(
        "--policy",
        action="append",
        default=None,
        help="preset name or YAML file (repeat for more; each once; default: --spec's)",
    )
    p.add_argument(
        "--stream",
        action="append",
        default=None,
        help="stream .mcap file (repeat for more; each once; default: --spec's)",
    )
    add_spec_arguments(p)
    p.add_argument(
        "--frames",
        type=_frames,
        default=None,
        help="horizons N, e.g. 100,300,500: each task scores the first N frames of its stream "
        "(default: the whole of the shortest stream)",
    )
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame (default 1)")
    p.add_argument("--out", required=True, help="output folder (jobs/, report, plots)")
    p.add_argument(
        "--workers", type=int, default=1, help="parallel worker processes (or --ray, not both)"
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run jobs on Ray (extra 'ray'): 'local' starts a local instance, anything else goes "
        "to ray.init(address=...), e.g. auto or ray://head:10001; streams must be readable at "
        "the same paths on every node, results come back to this process",
    )
    p.add_argument(
        "--depth-align",
        default="scale",
        type=_align_modes,
        help="per-sequence depth alignment: metric, median, scale (default, the official L1 "
        "IRLS) or 'scale&shift'; a comma-separated list scores each (first = primary)",
    )
    p.add_argument("--max-depth", type=float, default=70.0, help="GT depth cap in m (≤ 0: none)")
    p.add_argument(
        "--post-clip-max", type=float, default=None, help="clip aligned depth (Sintel: 70)"
    )
    p.add_argument("--recon-max-points", type=int, default=20000, help="points per cloud for recon")
    p.add_argument(
        "--recon-crop",
        type=_recon_crop,
        default=224,
        metavar="SIDE",
        help="recon scores only the points of the central SIDE x SIDE window of the backbone's "
        "input grid, after aligning over the whole frame (default 224: the official mv_recon "
        "window of 512x384 inputs; a side beyond the grid is clamped; 0 or none: whole frame)",
    )
    p.add_argument(
        "--icp",
        default="none",
        choices=["none", "numpy", "open3d"],
        help="ICP before recon metrics",
    )
    p.add_argument(
        "--streamer-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="option for the backbone's streamer (repeat), e.g. crop=false for CUT3R depth",
    )
    p.add_argument("--device", default="cpu", help="torch device for every job")
    p.add_argument(
        "--gt-crop",
        default="auto",
        choices=["auto", "center", "resize", "none"],
        help="when the prediction's aspect ratio differs from the GT's: detect whether the "
        "backbone centre-crops or stretches (auto, default), centre-crop the GT (center), "
        "compare whole frames (resize), or skip depth/recon (none)",
    )
    p.add_argument("--title", default="memix evaluation", help="report title")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bars (they are also off when stderr is not a terminal)",
    )
    p.set_defaults(func=eval_main)


def run_eval(
    *,
    tasks: tuple[str, ...],
    policies: list[str],
    streams: list[str],
    frames: tuple[int, ...] | None = None,
    out: str | Path,
    backbone: str = "toy",
    config: str | None = None,
    weights: str | None = None,
    stride: int = 1,
    workers: int = 1,
    ray_address: str | None = None,
    scoring: dict[str, Any] | None = None,
    title: str = "memix evaluation",
    plots: bool = True,
    device: str = "cpu",
    threads: int | None = 1,
    streamer_options: dict[str, Any] | None = None,
    backbone_options: dict[str, Any] | None = None,
    adapter_options: dict[str, Any] | None = None,
    log: Any = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Python entry point of ``memix eval`` (see module docstring); returns the table."""
    import memix
    from memix.evaluation.scoring import ScoringSettings

    say = log or (lambda msg: print(msg, file=sys.stderr))
    from memix.evaluation.runner import (
        check_device,
        check_out_dir,
        check_stream_file,
        check_stride_frames,
        resolve_backbone_weights,
        stream_length,
    )

    _refuse_repeats(policies, "--policy", "policy")  # option errors first
    _refuse_repeats(streams, "--stream", "stream")
    if workers < 1:
        raise InputError(f"--workers must be ≥ 1, got {workers}")
    if ray_address is not None and workers > 1:
        raise InputError(
            f"--ray and --workers are alternatives: --ray {ray_address} runs the jobs on Ray, "
            f"--workers {workers} in {workers} local processes; give one of them"
        )
    score = ScoringSettings(**(scoring or {})).to_dict()
    check_stride_frames(stride, None)
    check_device(device)
    lengths = []
    for s in streams:
        check_stream_file(s)
        lengths.append(stream_length(s, stride=stride))
    if frames is None:  # the default horizon: the whole of the shortest stream
        frames = (min(lengths),)
        if frames[0] < 2:
            raise InputError(
                f"--stream {streams[lengths.index(frames[0])]}: {frames[0]} frame(s) at stride "
                f"{stride}; pose scoring needs ≥ 2 (Sim(3) alignment)"
            )
    for s, have in zip(streams, lengths):
        if have < frames[-1]:
            raise InputError(
                f"--stream {s}: {have} frames at stride {stride}, but --frames asks for "
                f"{frames[-1]}; pass smaller --frames or a longer stream"
            )
    weights, note = resolve_backbone_weights(backbone, config, weights)
    labels = _policy_labels(policies)
    policy_fps = [policy_fingerprint(memix.load_policy(p)) for p in policies]
    folder = RunFolder(out, "eval", outputs=EVAL_OUTPUTS)
    inputs = {f"--stream {s}": s for s in streams}
    inputs.update({f"--policy {p}": p for p in policies if Path(p).is_file()})
    inputs["--weights"] = weights
    folder.check_inputs(inputs)
    folder.check_owned()
    build = {"backbone_options": backbone_options, "adapter_options": adapter_options}
    _check_backbone(backbone, policies, config, weights, device, threads, streamer_options, build)
    check_out_dir(out)
    with folder.lock(), _write_errors_said(out):
        folder.claim(inputs)
        table = _evaluate(
            out, tasks, policies, streams, frames, labels, policy_fps, backbone, config,
            weights, stride, workers, ray_address, score, title, plots, device, threads,
            streamer_options, say, note, progress, build,
        )  # fmt: skip
        folder.set_state("complete")
    return table


@contextlib.contextmanager
def _write_errors_said(out: str | Path) -> Iterator[None]:
    """Turn an ``OSError`` while writing (full disk, read-only folder) into one message: the
    job results stored so far are kept and the same command continues from them."""
    try:
        yield
    except OSError as exc:
        if isinstance(exc, MemixError):
            raise
        raise InputError(
            f"--out {out}: cannot write ({exc.strerror or exc}); the job results stored so far "
            f"are kept in {Path(out) / 'jobs'}; fix the cause (free disk space, make the folder "
            "writable) and rerun the same command to continue"
        ) from None


def _evaluate(
    out: str | Path,
    tasks: tuple[str, ...],
    policies: list[str],
    streams: list[str],
    frames: tuple[int, ...],
    labels: list[str],
    policy_fps: list[str],
    backbone: str,
    config: str | None,
    weights: str | None,
    stride: int,
    workers: int,
    ray_address: str | None,
    score: dict[str, Any],
    title: str,
    plots: bool,
    device: str,
    threads: int | None,
    streamer_options: dict[str, Any] | None,
    say: Any,
    note: str | None,
    progress: bool,
    build: dict[str, Any],
) -> dict[str, Any]:
    """The jobs, report and plots of :func:`run_eval`, run while ``--out`` is locked."""
    from memix.evaluation.report import write_report
    from memix.evaluation.worker import execute

    stream_labels = _unique([safe_name(s) for s in streams], "stream")
    settings = EvalSettings(
        backbone,
        config,
        weights,
        tuple(tasks),
        stride,
        score,
        dict(streamer_options or {}),
        weights_content=weights_fingerprint(weights),
        backbone_options=dict(build["backbone_options"] or {}),
        adapter_options=dict(build["adapter_options"] or {}),
    )
    store = JobStore(out, settings)
    store.bind()
    if note:  # after every check, so a refusal stays one message
        say(note)
    task_list = [
        Task(
            policy=p,
            policy_label=lab,
            stream=s,
            stream_label=sl,
            frames=frames,
            settings=settings,
            extra={"device": device, "threads": threads},
            policy_fingerprint=fp,
            stream_fingerprint=file_fingerprint(s),
        )
        for s, sl in zip(streams, stream_labels)
        for p, lab, fp in zip(policies, labels, policy_fps)
    ]
    n_run = execute(
        task_list,
        missing=store.missing,
        on_result=store.save,
        workers=workers,
        ray_address=ray_address,
        progress=say,
        bars=progress,
    )
    say(f"{n_run} task(s) run, {len(task_list) - n_run} already complete")
    wanted = {
        (sl, lab, n) for s, sl in zip(streams, stream_labels) for lab in labels for n in frames
    }
    results = [r for r in store.all_results() if (r["stream"], r["policy"], r["frames"]) in wanted]
    table = write_report(out, results, labels, settings.to_dict(), title=title)
    if plots:
        from memix.evaluation.plots import write_plots

        write_plots(out, results, labels)
    say(f"report: {Path(out) / 'report.md'}")
    return table


def _check_backbone(
    backbone: str,
    policies: list[str],
    config: str | None,
    weights: str | None,
    device: str,
    threads: int | None,
    streamer_options: dict[str, Any] | None,
    build: dict[str, Any] | None = None,
) -> None:
    """Build the backbone once and attach every policy, before ``--out`` is bound to these
    settings: a bad --backbone, --config, --weights, --streamer-opt or --threads (or a policy
    the backbone's state cannot take) used to fail in the first job, after ``settings.json``
    was written, and that file then refused the corrected command."""
    import memix
    from memix.evaluation.runner import PolicyRun

    probe = PolicyRun(
        backbone,
        policies[0],
        config=config,
        weights=weights,
        device=device,
        threads=threads,
        streamer_options=streamer_options,
        **(build or {}),
    )
    probe.close()
    for p in policies[1:]:
        memix.attach(probe.model, p, adapter=probe.adapter).detach()


def _refuse_repeats(values: list[str], flag: str, what: str) -> None:
    """Refuse a ``--policy`` or ``--stream`` given twice (also as two spellings of one file's
    path): it would be computed twice, under labels ``x`` and ``x_1``."""
    import os

    seen: dict[str, str] = {}
    for value in values:
        key = os.path.realpath(value) if os.path.isfile(value) else value
        if key in seen:
            first = seen[key]
            twice = (
                f"{flag} {value} is given twice"
                if first == value
                else f"{flag} {first} and {flag} {value} are the same file"
            )
            raise InputError(f"{twice}; give each {what} once")
        seen[key] = value


def _unique(labels: list[str], what: str) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for lab in labels:
        if lab in seen:
            seen[lab] += 1
            lab = f"{lab}_{seen[lab]}"
        else:
            seen[lab] = 0
        out.append(lab)
    return out


def _policy_labels(policies: list[str]) -> list[str]:
    """Labels from each policy's ``name`` (else preset / file stem); validates them early."""
    import memix
    from memix.evaluation.runner import policy_label

    return _unique([policy_label(memix.load_policy(p), p) for p in policies], "policy")


def eval_main(args: argparse.Namespace) -> int:
    from memix.extras import require

    require("eval", "memix eval")
    from memix.evaluation.runner import parse_options

    resolve_spec_arguments(args, policy_list=True, stream_list=True)
    for flag in ("policy", "stream"):
        if not getattr(args, flag):
            raise InputError(f"--{flag} is required (or give --spec SPEC with a {flag})")
    tasks = TASKS if args.task == "all" else (args.task,)
    scoring = {
        "depth_align": args.depth_align,
        # ≤ 0 means no cap; NaN is passed on (and refused) rather than read as "no cap"
        "max_depth": None if args.max_depth <= 0 else args.max_depth,
        "post_clip_max": args.post_clip_max,
        "recon_max_points": args.recon_max_points,
        "recon_crop": args.recon_crop,
        "icp": args.icp,
        "gt_crop": args.gt_crop,
    }
    table = run_eval(
        tasks=tasks,
        policies=args.policy,
        streams=args.stream,
        frames=args.frames,
        out=args.out,
        backbone=args.backbone,
        config=args.config,
        weights=args.weights,
        stride=args.stride,
        workers=args.workers,
        ray_address=args.ray,
        scoring=scoring,
        title=args.title,
        plots=not args.no_plots,
        device=args.device,
        threads=args.threads,
        streamer_options=parse_options(args.streamer_opt),
        backbone_options=args.backbone_options,
        adapter_options=args.adapter_options,
        progress=not args.no_progress,
    )
    return 0 if table else 1
