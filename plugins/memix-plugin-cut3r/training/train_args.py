"""Command-line options of ``train.py`` and their checks (one job: argv → a checked Namespace)."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch
from objective import NORM_MODES
from validation import MAX_VAL_STREAMS

RESUME_MUST_MATCH = (
    "config",
    "lr",
    "warmup",
    "weight_decay",
    "seed",
    "min_frames",
    "max_frames",
    "frames_per_batch",
    "max_stride",
    "data",
    "num_seqs",
    "seq_len",
    "fresh_scenes",
    "pose_weight",
    "alpha",
    "loss_in_log",
    "log_depth_weight",
    "step_direction_weight",
    "norm",
    "mask_patches",
    "blank_frames",
    "ablate_pose_memory",
    "freeze_encoder",
    "rescale_quat",
    "tbptt",
)
"""Options a ``--resume`` must repeat: each changes the batches, the loss, the network or
the optimiser of the steps still to run. Not in it: paths (a packed checkpoint may move),
``--steps`` (a run may be extended), cadences of logs, validation and checkpoints, the
process and thread counts (float rounding only), and the options that act only at a run's
start (``--init``, ``--init-only``, ``--pose-query-scale``)."""


def resume_mismatches(saved: dict, args: argparse.Namespace) -> list[str]:
    """``"--flag: checkpoint X, now Y"`` for each :data:`RESUME_MUST_MATCH` option whose
    value in ``args`` differs from ``saved`` (a checkpoint's recorded arguments). An option
    missing from an older checkpoint is compared at its default, which that run used."""
    parser = _parser("")
    out = []
    for key in RESUME_MUST_MATCH:
        was, now = saved.get(key, parser.get_default(key)), getattr(args, key)
        if was != now:
            out.append(f"--{key.replace('_', '-')}: checkpoint {was!r}, now {now!r}")
    return out


def parse_args(argv: list[str] | None, description: str) -> argparse.Namespace:
    """``train.py``'s options, checked (``SystemExit(2)`` with the argparse message on a bad
    value). Sets ``started_at`` (``time.time()`` now), the start of ``--max-minutes``."""
    ap = _parser(description)
    args = ap.parse_args(argv)
    _check(ap, args)
    return args


def _parser(description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument(
        "--out", type=Path, required=True, help="run folder: logs, checkpoints, weights, curves"
    )
    ap.add_argument(
        "--steps", type=int, default=4000, help="optimiser steps; the cosine schedule ends here"
    )
    ap.add_argument("--lr", type=float, default=5e-4, help="peak AdamW learning rate")
    ap.add_argument("--warmup", type=int, default=200, help="linear warm-up steps")
    ap.add_argument("--weight-decay", type=float, default=0.05, help="AdamW weight decay")
    ap.add_argument(
        "--seed", type=int, default=0, help="initialisation and batch seed (batch = f(seed, step))"
    )
    ap.add_argument("--threads", type=int, default=2, help="CPU threads per process")
    ap.add_argument(
        "--device",
        default="cpu",
        help="torch device to train on: cpu (default), cuda or cuda:N (one process; batches "
        "are drawn on the CPU, so a run sees the same batches on either; on cuda, --resume "
        "continues the run but float results may differ in the last bits)",
    )
    ap.add_argument(
        "--procs",
        type=int,
        default=1,
        help="data-parallel worker processes, each taking a share of every batch's windows "
        "(parallel.py); the same run as one process up to float rounding. On a 2-core CPU, "
        "--procs 2 --threads 1 trains the most frames per second",
    )
    ap.add_argument("--min-frames", type=int, default=4, help="shortest training window (frames)")
    ap.add_argument("--max-frames", type=int, default=16, help="longest training window (frames)")
    ap.add_argument(
        "--frames-per-batch",
        type=int,
        default=32,
        help="frames per batch: B = this // T windows of T ~ U[min, max] frames",
    )
    ap.add_argument(
        "--max-stride", type=int, default=3, help="largest frame stride inside a window"
    )
    ap.add_argument(
        "--data",
        choices=["synth", "rooms"],
        default="synth",
        help="scene renderer: memix stream synth (every shipped run) or synthrooms.py",
    )
    ap.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="training-sequence cache (default OUT/train_cache.npz)",
    )
    ap.add_argument(
        "--num-seqs", type=int, default=360, help="training scenes in the cache (seeds ≥ 10 000)"
    )
    ap.add_argument(
        "--fresh-scenes",
        action="store_true",
        help="render a new scene for every window (fresh.py, on a second process) instead "
        "of sampling the cache; --cache and --num-seqs are then unused",
    )
    ap.add_argument(
        "--seq-len", type=int, default=48, help="frames rendered per cached training scene"
    )
    ap.add_argument(
        "--pose-weight", type=float, default=1.0, help="weight of the pose loss against the points"
    )
    ap.add_argument(
        "--alpha", type=float, default=0.2, help="confidence regulariser α of the pointmap loss"
    )
    ap.add_argument(
        "--loss-in-log",
        action="store_true",
        help="compare points after x/|x|·log(1+|x|) (MASt3R's option; CUT3R does not)",
    )
    ap.add_argument(
        "--log-depth-weight",
        type=float,
        default=0.0,
        help="weight of an extra mean |log ẑ − log z| self-view depth term (not in CUT3R)",
    )
    ap.add_argument(
        "--step-direction-weight",
        type=float,
        default=0.0,
        help="weight of a scale-free term on the direction of each frame-to-frame step "
        "(step_motion.py; not in CUT3R; issue #28)",
    )
    ap.add_argument(
        "--norm",
        choices=NORM_MODES,
        default="world-mean",
        help="scale normalisation of the objective (objective.py): world-mean (every "
        "shipped run), cut3r (CUT3R's avg_dis) or cut3r-metric (its '?avg_dis' on metric data)",
    )
    ap.add_argument(
        "--mask-patches",
        type=float,
        default=0.0,
        help="blank this fraction of the patches of every frame after a window's first "
        "(input augmentation that rewards reading the state; not in CUT3R)",
    )
    ap.add_argument(
        "--blank-frames",
        type=float,
        default=0.0,
        help="blank (mid grey) this fraction of whole frames after a window's first: a "
        "blocked view whose depth and pose must come from the state (not in CUT3R)",
    )
    ap.add_argument(
        "--ablate-pose-memory",
        action="store_true",
        help="make the pose retriever's memory writes the identity and freeze them "
        "(pose_memory.py), so poses must come from the state (not in CUT3R)",
    )
    ap.add_argument(
        "--freeze-encoder",
        action="store_true",
        help="freeze the image encoder (patch_embed, enc_blocks, enc_norm; encoder_freeze.py) "
        "on every call, --resume included: no gradient, no update, no decay; about 1.7x "
        "faster steps on a CPU (CUT3R's later stages freeze it too; issue #28)",
    )
    ap.add_argument(
        "--pose-query-scale",
        type=float,
        default=None,
        metavar="C",
        help="at the start of a run (not on --resume), multiply the pose retriever's read "
        "blocks' residual outputs by C in (0, 1] (pose_memory.scale_pose_query): a smaller, "
        "less constant pose token for the decoder (issue #28; not in CUT3R)",
    )
    ap.add_argument(
        "--rescale-quat",
        action="store_true",
        help="before the first step, divide the pose head's quaternion outputs by their "
        "mean norm on the first validation frames, and hold their weights' norm fixed "
        "after every step (quat_scale.py): the same function, with the rotation's step "
        "size restored (issue #28; not in CUT3R)",
    )
    ap.add_argument(
        "--tbptt",
        type=int,
        default=None,
        metavar="K",
        help="truncated back-propagation through time: detach the state and pose memory "
        "after every K-th frame of a window (the loss still covers the whole window), so "
        "windows far longer than K frames train the state without a gradient through all "
        "of them (issue #28; not in CUT3R)",
    )
    ap.add_argument(
        "--init-only",
        type=lambda s: [p for p in s.split(",") if p],
        default=None,
        metavar="PREFIX[,PREFIX…]",
        help="with --init, load only the weights whose names start with one of these "
        "prefixes (e.g. 'enc_blocks.,enc_norm.,patch_embed.'); the rest start fresh",
    )
    ap.add_argument("--config", default="tiny", help="architecture preset (see model_io.CONFIGS)")
    ap.add_argument("--log-every", type=int, default=20, help="steps between log.csv rows")
    ap.add_argument(
        "--val-every", type=int, default=250, help="steps between validations (val.csv)"
    )
    ap.add_argument(
        "--ckpt-every", type=int, default=200, help="steps between resumable checkpoints"
    )
    ap.add_argument(
        "--resume", action="store_true", help="continue OUT/ckpt.pt (same batches as unbroken)"
    )
    ap.add_argument(
        "--init",
        type=Path,
        default=None,
        help="start a new run (step 0, fresh optimiser and schedule) from these weights "
        "(a weights .safetensors or a ckpt.pt); the architecture must match --config",
    )
    ap.add_argument(
        "--val-frames", type=int, default=16, help="frames per held-out validation stream"
    )
    ap.add_argument(
        "--val-streams",
        type=int,
        default=4,
        help="number of held-out validation streams (seeds 9000, 9001, …)",
    )
    ap.add_argument(
        "--keep-val-weights",
        action="store_true",
        help="also write weights_stepN.safetensors at every validation, for checkpoint choice",
    )
    ap.add_argument(
        "--stop-after", type=int, default=None, help="checkpoint and exit after this step"
    )
    ap.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget of this call, counted from its start (cache rendering "
        "included): at the first logged step past it, checkpoint and exit; --resume continues "
        "with the same batches (the schedule still ends at --steps)",
    )
    return ap


def _check(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    args.started_at = time.time()
    if args.max_minutes is not None and not (
        math.isfinite(args.max_minutes) and args.max_minutes > 0
    ):
        ap.error(f"--max-minutes must be a number of minutes > 0, got {args.max_minutes}")
    if not 0.0 <= args.mask_patches < 1.0:
        ap.error(f"--mask-patches must be in [0, 1), got {args.mask_patches}")
    if not 0.0 <= args.blank_frames < 1.0:
        ap.error(f"--blank-frames must be in [0, 1), got {args.blank_frames}")
    if not 1 <= args.min_frames <= args.max_frames <= args.seq_len:
        ap.error(
            "need 1 <= --min-frames <= --max-frames <= --seq-len, got "
            f"{args.min_frames}, {args.max_frames}, {args.seq_len}"
        )
    if args.pose_query_scale is not None and not 0 < args.pose_query_scale <= 1:
        ap.error(f"--pose-query-scale must be in (0, 1], got {args.pose_query_scale}")
    if args.tbptt is not None and args.tbptt < 1:
        ap.error(f"--tbptt must be a number of frames >= 1, got {args.tbptt}")
    if not 1 <= args.val_streams <= MAX_VAL_STREAMS:
        ap.error(f"--val-streams must be in 1..{MAX_VAL_STREAMS}, got {args.val_streams}")

    if args.procs < 1 or args.threads < 1:
        ap.error(f"--procs and --threads must be >= 1, got {args.procs} and {args.threads}")
    _check_device(ap, args)
    if args.procs > 1 and args.fresh_scenes:
        ap.error("--fresh-scenes renders on a second process of its own; use it with --procs 1")


def _check_device(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse a ``--device`` torch cannot name, one that is not a CPU or CUDA device, more
    than one process on a GPU (the workers of parallel.py share gradients over CPU memory),
    and a CUDA device that this machine does not have."""
    try:
        dev = torch.device(args.device)
    except (RuntimeError, ValueError):
        ap.error(f"--device: {args.device!r} is not a torch device; use cpu, cuda or cuda:N")
    if dev.type not in ("cpu", "cuda"):
        ap.error(f"--device: {args.device!r} is a {dev.type} device; use cpu, cuda or cuda:N")
    if dev.type == "cpu":
        return
    if args.procs > 1:
        ap.error(f"--device {args.device} trains in one process; drop --procs {args.procs}")
    if not torch.cuda.is_available():
        ap.error(
            f"--device {args.device}: torch sees no CUDA device here "
            f"(torch {torch.__version__}, torch.cuda.is_available() is False); use --device cpu"
        )
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        ap.error(
            f"--device {args.device}: this machine has {torch.cuda.device_count()} CUDA "
            f"device(s), cuda:0 to cuda:{torch.cuda.device_count() - 1}"
        )
