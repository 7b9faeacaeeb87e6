"""Train a tiny CUT3R-architecture model on procedural room sequences.

Run (from anywhere)::

    python plugins/memix-plugin-cut3r/training/train.py --out runs/tiny --steps 4000
    python plugins/memix-plugin-cut3r/training/train.py --out runs/tiny --steps 4000 --resume

Writes into ``--out``: ``train_cache.npz`` (rendered training sequences, unless
``--fresh-scenes`` renders a new scene per window instead: fresh.py), ``log.csv``
(one row per logged step), ``val.csv`` (held-out metrics), ``curves.png``,
``ckpt.pt`` (latest checkpoint: model, optimiser, step), and at the end
``weights.safetensors`` (model weights, float32, with the architecture config as JSON in
the ``config`` metadata field).

Determinism: parameters are initialised from ``torch.manual_seed(seed)`` and batch k is
drawn from ``default_rng((seed, k))``, so a resumed run sees the same batches as an
uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch
from data import blank_frames, build_cache, mask_patches, sample_batch, to_batch
from encoder_freeze import freeze_encoder
from fresh import FreshBatches
from model_io import build_model, save_weights
from objective import LossTerms, cut3r_loss, make_targets
from parallel import Replicas, cpu_count, launch
from pose_memory import ablate_pose_memory, scale_pose_query
from quat_scale import (
    hold_quaternion_block_norm,
    normalise_quaternion_output,
    quaternion_block_norm,
)
from rollout import rollout
from run_log import append_csv, drop_rows_after
from train_args import parse_args, resume_mismatches
from validation import VAL_FIELDS, val_streams, validate

LOG_FIELDS = [
    "step",
    "elapsed_s",
    "lr",
    "frames",
    "loss",
    "self_pts",
    "world_pts",
    "pose_t",
    "pose_q",
    "self_err",
    "world_err",
    "it_per_s",
    "pose_dir",
]


def quat_probe_images(source: str, frames: int = 8) -> torch.Tensor:
    """The first validation stream's first ``frames`` frames as a [1, T, 3, H, W] batch: the
    same input in every worker process, whatever the training data mode."""
    s = val_streams(source, 1, frames)[0]
    return to_batch(s.rgb[None], s.depth[None], s.c2w[None], s.K).imgs


def quat_block_target(model: torch.nn.Module) -> float:
    """The norm ``--rescale-quat`` holds the quaternion rows at: their norm to three
    significant digits. A run sets them to it exactly at its start, so a resumed run, whose
    rows are within rounding of it, recomputes the same target: ``--resume`` stays
    bit-identical."""
    return float(f"{quaternion_block_norm(model):.3g}")


def lr_at(step: int, base: float, total: int, warmup: int) -> float:
    if step < warmup:
        return base * (step + 1) / warmup
    p = (step - warmup) / max(1, total - warmup)
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, p))))


def _read_init(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise SystemExit(f"--init: no file at {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    return torch.load(path, map_location="cpu", weights_only=False)["model"]


def select_init(state: dict[str, torch.Tensor], prefixes: list[str] | None, path) -> dict:
    """The entries of an ``--init`` file that ``--init-only`` keeps (all when ``prefixes`` is
    None). A prefix that selects nothing is refused, naming it and the file's top-level names."""
    if prefixes is None:
        return state
    if not prefixes:
        raise SystemExit("--init-only: no prefix given (e.g. 'enc_blocks.,enc_norm.')")
    kept = {k: v for k, v in state.items() if any(k.startswith(p) for p in prefixes)}
    for p in prefixes:
        if not any(k.startswith(p) for k in state):
            tops = sorted({k.split(".")[0] for k in state})
            raise SystemExit(
                f"--init-only {p!r} selects no weight of {path}; its names start {tops}"
            )
    return kept


def _check_init_fits(
    own: dict[str, torch.Tensor], state: dict[str, torch.Tensor], path, partial: bool = False
) -> None:
    missing = [] if partial else sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    resized = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or resized:
        raise SystemExit(
            f"--init {path}: weights do not fit --config (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, other shapes {resized[:3]})"
        )


def check_init(path: Path, config: str, only: list[str] | None = None) -> None:
    """Refuse (SystemExit naming the file) weights that do not fit ``config``, without
    computing anything (the network is built on the meta device): run before workers fork."""
    with torch.device("meta"):
        model, _ = build_model(config)
    state = select_init(_read_init(path), only, path)
    _check_init_fits(model.state_dict(), state, path, partial=only is not None)


def load_init(model: torch.nn.Module, path: Path, only: list[str] | None = None) -> None:
    """Load model weights only from a ``.safetensors`` weights file or a ``ckpt.pt``; with
    ``only`` (name prefixes), just those weights, the rest keeping their seeded initialisation."""
    state = select_init(_read_init(path), only, path)
    _check_init_fits(model.state_dict(), state, path, partial=only is not None)
    model.load_state_dict(state, strict=only is None)


def save_ckpt(path: Path, model, opt, step: int, args) -> None:
    """Write the resumable checkpoint atomically. Paths in ``args`` are stored as the
    strings given (relative stays relative), so the file holds nothing tied to one machine."""
    tmp = path.with_suffix(".tmp")
    run_args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    torch.save(
        {"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "args": run_args},
        tmp,
    )
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv, description=__doc__.split("\n")[0])
    if args.procs * args.threads > cpu_count():
        print(
            f"note: --procs {args.procs} x --threads {args.threads} is more than the "
            f"{cpu_count()} CPUs available; the workers will compete for them",
            file=sys.stderr,
        )
    ckpt_path = args.out / "ckpt.pt"
    if args.resume and not ckpt_path.exists():
        print(f"--resume: no checkpoint at {ckpt_path}", file=sys.stderr)
        return 2
    if args.resume:
        try:
            # mmap: only the recorded arguments are read here; the workers load the tensors
            ck = torch.load(ckpt_path, map_location="cpu", weights_only=False, mmap=True)
            saved = ck["args"]
        except Exception as exc:  # a torn or foreign file: say which, not a pickle traceback
            msg = f"--resume: cannot read {ckpt_path} as a train.py checkpoint ({exc})"
            print(msg, file=sys.stderr)
            return 2
        if differ := resume_mismatches(saved, args):
            print(
                f"--resume: {ckpt_path} was trained with other options; a resumed run "
                "continues the unbroken one only with the same: "
                + "; ".join(differ)
                + " (to change them, start a new run from it with --init)",
                file=sys.stderr,
            )
            return 2
    if args.init_only is not None and args.init is None:
        print("--init-only needs --init (the file whose weights it selects)", file=sys.stderr)
        return 2
    if args.init is not None and not args.resume:
        check_init(args.init, args.config, args.init_only)  # here, not in a forked worker
    args.out.mkdir(parents=True, exist_ok=True)
    cache = None
    if not args.fresh_scenes:  # loaded once, before the workers fork, so they share it
        cache_path = args.cache or args.out / "train_cache.npz"
        cache = build_cache(cache_path, args.num_seqs, args.seq_len, args.data, procs=args.procs)
    return launch(args.procs, _run, args, cache)


def _run(rep: Replicas, args, cache) -> int:
    """One worker: build (or restore) the model and optimiser, then train."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model, cfg = build_model(args.config)
    model.to(torch.device(args.device))  # before the optimiser: its state follows the params
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    start = 0
    ckpt_path = args.out / "ckpt.pt"
    if args.resume:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        start = int(ck["step"])
        if rep.is_main:
            for p in (args.out / "log.csv", args.out / "val.csv"):
                drop_rows_after(p, start)
            print(f"resumed at step {start}", flush=True)
    else:
        if args.init is not None:
            load_init(model, args.init, args.init_only)
            if rep.is_main:
                which = f" ({', '.join(args.init_only)} only)" if args.init_only else ""
                print(f"initialised from {args.init}{which}", flush=True)
        if rep.is_main:
            for p in (args.out / "log.csv", args.out / "val.csv"):
                p.unlink(missing_ok=True)
    if args.ablate_pose_memory:
        n = ablate_pose_memory(model)
        if rep.is_main:
            print(f"pose memory ablated: {n} write-block parameters zeroed/frozen", flush=True)
    if args.freeze_encoder:
        n = freeze_encoder(model)
        if rep.is_main:
            print(f"encoder frozen: {n} parameters (encoder_freeze.py)", flush=True)
    if args.pose_query_scale is not None and not args.resume:
        scale_pose_query(model, args.pose_query_scale)
        if rep.is_main:
            print(f"pose query scaled by {args.pose_query_scale:g} (pose_memory.py)", flush=True)
    if args.rescale_quat and not args.resume:
        probe = quat_probe_images(args.data).to(args.device)
        factor = normalise_quaternion_output(model, probe)
        hold_quaternion_block_norm(model, quat_block_target(model))
        if rep.is_main:
            print(f"quaternion outputs divided by {factor:g} (quat_scale.py)", flush=True)
    rep.barrier()  # no worker starts before rank 0 has reset the logs

    window_args = dict(
        min_frames=args.min_frames,
        max_frames=args.max_frames,
        frames_per_batch=args.frames_per_batch,
        max_stride=args.max_stride,
    )
    if args.fresh_scenes:
        fresh = FreshBatches(
            args.seed, start, args.steps, seq_len=args.seq_len, source=args.data, **window_args
        )
        next_batch = fresh.get
    else:
        fresh = None

        def next_batch(step: int):
            return sample_batch(cache, args.seed, step, **window_args)

    try:
        return _train(args, model, cfg, opt, start, next_batch, rep)
    finally:
        if fresh is not None:
            fresh.close()


def _train(args, model, cfg, opt, start: int, next_batch, rep: Replicas | None = None) -> int:
    """The training loop from step ``start``; ``next_batch(step)`` gives batch ``step``.

    With ``rep`` a worker of an N-process run (parallel.py), this worker trains on its
    share of each batch's windows; rank 0 alone logs, validates and checkpoints.
    """
    rep = rep or Replicas()
    ckpt_path = args.out / "ckpt.pt"
    val_seqs = val_streams(args.data, args.val_streams, args.val_frames) if rep.is_main else []
    n_params = sum(p.numel() for p in model.parameters())
    params = list(model.parameters())

    def say(msg: str) -> None:
        if rep.is_main:
            print(msg, flush=True)

    procs = f" on {rep.world} processes" if rep.world > 1 else ""
    say(f"config {args.config}: {n_params / 1e6:.2f} M params{procs}; {json.dumps(cfg)}")

    quat_norm = quat_block_target(model) if args.rescale_quat else None
    model.train()
    t_last, n_last, t0 = time.time(), 0, time.time()
    for step in range(start, args.steps):
        lr = lr_at(step, args.lr, args.steps, args.warmup)
        for g in opt.param_groups:
            g["lr"] = lr
        b = next_batch(step)
        imgs = mask_patches(b.imgs, args.mask_patches, cfg["patch_size"], args.seed, step)
        imgs = blank_frames(imgs, args.blank_frames, args.seed, step)
        own, share = rep.share(imgs.shape[0])
        terms = None
        if share > 0:
            terms = window_terms(args, model, b, imgs, own)
        stats = _batch_stats(terms, share, rep)
        opt.zero_grad(set_to_none=True)
        if not math.isfinite(stats["loss"]):
            say(f"non-finite loss at step {step}; skipping batch")
            continue
        if terms is not None:
            (terms.total * share if rep.world > 1 else terms.total).backward()
        rep.sum_grads_(params)
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        if quat_norm is not None:
            hold_quaternion_block_norm(model, quat_norm)
        n_last += 1
        done = step + 1
        out_of_time = done % args.log_every == 0 and _budget_spent(args, rep)
        if not rep.is_main:  # rank 0 alone logs, validates and checkpoints
            if out_of_time or (args.stop_after is not None and done >= args.stop_after):
                return 0
            continue
        if done % args.log_every == 0 or done == args.steps:
            now = time.time()
            ips = n_last / max(now - t_last, 1e-9)
            t_last, n_last = now, 0
            row = {
                "step": done,
                "elapsed_s": round(now - t0, 1),
                "lr": f"{lr:.3e}",
                "frames": int(b.imgs.shape[0] * b.imgs.shape[1]),
                "it_per_s": round(ips, 3),
            }
            row.update({k: round(v, 5) for k, v in stats.items()})
            append_csv(args.out / "log.csv", LOG_FIELDS, row)
            print(
                f"step {done}/{args.steps} loss {row['loss']:.4f} self {row['self_err']:.4f} "
                f"world {row['world_err']:.4f} t {row['pose_t']:.4f} q {row['pose_q']:.4f} "
                f"lr {lr:.2e} {ips:.2f} it/s",
                flush=True,
            )
        if done % args.val_every == 0 or done == args.steps:
            v = validate(model, val_seqs)
            append_csv(args.out / "val.csv", VAL_FIELDS, {"step": done, **v})
            print(f"val {done}: {json.dumps(v)}", flush=True)
            if args.keep_val_weights:
                extra = {"steps": str(done), "seed": str(args.seed)}
                save_weights(model, cfg, args.out / f"weights_step{done}.safetensors", extra)
        stop = out_of_time or (args.stop_after is not None and done >= args.stop_after)
        if done % args.ckpt_every == 0 or done == args.steps or stop:
            save_ckpt(ckpt_path, model, opt, done, args)
            try:
                from plot_curves import plot

                plot(args.out, val_label=f"{args.val_streams} streams × {args.val_frames} frames")
            except Exception as exc:  # plotting must never kill a run
                print(f"plot failed: {exc}", flush=True)
        if stop:
            why = (
                f"--max-minutes {args.max_minutes:g} spent"
                if out_of_time
                else f"--stop-after {args.stop_after}"
            )
            print(f"stopped after step {done} ({why}); continue with --resume", flush=True)
            return 0
    if not rep.is_main:
        return 0
    save_weights(
        model,
        cfg,
        args.out / "weights.safetensors",
        {"steps": str(args.steps), "seed": str(args.seed)},
    )
    print(f"wrote {args.out / 'weights.safetensors'}", flush=True)
    return 0


def window_terms(args, model: torch.nn.Module, b, imgs: torch.Tensor, own: slice) -> LossTerms:
    """The loss terms of windows ``own`` of batch ``b`` (``imgs``: its images after any
    masking), computed on the model's device: the batch, drawn on the CPU, is moved there."""
    device = next(model.parameters()).device
    gt = make_targets(b.depth[own].to(device), b.c2w[own].to(device), b.K.to(device))
    r = rollout(model, imgs[own].to(device), detach_every=args.tbptt)
    return cut3r_loss(
        r.pts_self,
        r.conf_self,
        r.pts_world,
        r.conf_world,
        r.pose,
        gt,
        alpha=args.alpha,
        pose_weight=args.pose_weight,
        loss_in_log=args.loss_in_log,
        log_depth_weight=args.log_depth_weight,
        norm=args.norm,
        step_direction_weight=args.step_direction_weight,
    )


def _budget_spent(args, rep: Replicas) -> bool:
    """Whether this call's ``--max-minutes`` is spent, by rank 0's clock, agreed by every
    worker (called by all of them at the same steps, so they stop at the same one)."""
    if args.max_minutes is None:
        return False
    spent = rep.is_main and time.time() - args.started_at >= 60.0 * args.max_minutes
    return bool(rep.sum_(torch.tensor([float(spent)])).item() > 0)


_STAT_TERMS = (
    "total",
    "self_pts",
    "world_pts",
    "pose_t",
    "pose_q",
    "self_err",
    "world_err",
    "pose_dir",
)


def _batch_stats(terms, share: float, rep: Replicas) -> dict[str, float]:
    """The batch's loss terms for the log (LOG_FIELDS names), as floats.

    Each worker's terms are means over its windows; weighted by its share of the batch
    and summed over workers they are the means over the whole batch.
    """
    if rep.world == 1:
        vals = [float(getattr(terms, k).detach()) for k in _STAT_TERMS]
    else:
        t = torch.zeros(len(_STAT_TERMS), dtype=torch.float64)
        if terms is not None:
            t += torch.tensor([float(getattr(terms, k).detach()) for k in _STAT_TERMS]) * share
        vals = rep.sum_(t).tolist()
    return dict(zip(("loss", *_STAT_TERMS[1:]), vals, strict=True))


if __name__ == "__main__":
    raise SystemExit(main())
