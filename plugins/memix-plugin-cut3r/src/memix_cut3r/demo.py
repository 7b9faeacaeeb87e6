"""``memix demo``: the shipped tiny CUT3R on a held-out synthetic stream, four update rules.

The plugin ships ``weights/cut3r-synth-tiny.safetensors``: a tiny CUT3R-architecture
network (5.2 M parameters, 64×48 input, patch 8, S = 64 state tokens) trained on
``memix stream synth`` scenes by ``plugins/memix-plugin-cut3r/training/train.py``. Training
used scene seeds ≥ 10 000; the demo and the tests use seeds below that, so every stream
here is unseen.

:func:`run_demo` renders one stream, runs each policy (default ``cut3r``, ``ttt3r``,
``cut3r_memix``, ``ttt3r_memix`` and the never-write control ``ttt3r_memix_no_update``) over
it frame by frame, prints the comparison table (ATE and RPE after Sim(3) alignment, Abs Rel
and δ<1.25 with one scale per sequence, frames per second), and writes into ``out_dir``:
``results.json``, ``table.md``, the plots of :mod:`memix_cut3r.demo_plots`
(``trajectories.png``, ``errors_per_frame.png``, ``write_counts.png``,
``writes_over_time.png``), one ``recon_<policy>.ply`` per policy and ``recon_gt.ply`` (points
in the first camera's frame, metres; predictions scaled by their per-sequence depth scale).

The per-sequence depth scale is CUT3R's video-depth protocol (``--align scale``, also
``memix eval``'s default): the IRLS L1 fit of ``memix.metrics.fit_l1_scale``. The
constant-depth baseline is scaled by the ratio of medians, which for a constant map is the
exact optimum of that L1 fit (the 10 official iterations stop short of it), so the
baseline is never weakened by the fit.

Conventions: poses are camera-to-world [4, 4] float64; depth [H, W] float32 metres.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from memix.atomic import write_text
from memix.errors import InputError

from .named_weights import shipped_weights

WEIGHTS_NAME = "cut3r-synth-tiny.safetensors"
NEVER_WRITE = "ttt3r_memix_no_update"
"""The never-write control: selector ``none``, so the state stays at its initial value; its row
shows how much the stream's memory matters at all."""
DEFAULT_POLICIES = ("cut3r", "ttt3r", "cut3r_memix", "ttt3r_memix", NEVER_WRITE)
DEMO_SEED = 7
"""Scene seed of the demo stream (held out: training used seeds ≥ 10 000)."""
DEMO_FRAMES = 32
"""Default demo length: the weights' test length, twice their longest training window. Longer
streams show their poses drifting (docs/experiments.md §4; the summary line says so)."""
INPUT_SIZE = 64
"""Preprocessing size for the shipped weights: 64×48 frames pass through unchanged."""
DEPTH_ALIGN = "scale"
"""Per-sequence depth alignment of every prediction here: CUT3R's ``--align scale``."""


@dataclass
class Stream:
    """A rendered stream: rgb [T, H, W, 3] uint8, depth [T, H, W] float32 m,
    poses [T, 4, 4] float64 camera-to-world, K [3, 3] float64."""

    rgb: np.ndarray
    depth: np.ndarray
    poses: np.ndarray
    K: np.ndarray
    seed: int


def held_out_stream(frames: int, seed: int = DEMO_SEED, revisits: bool = False) -> Stream:
    """``memix_stream.synth.generate(frames, seed=seed)`` at 64×48, collected into arrays."""
    if seed >= 10_000:
        raise ValueError(f"seed {seed} is a training seed (≥ 10 000); held-out seeds are lower")
    from memix_stream import synth

    fr = list(synth.generate(frames, seed=seed, revisits=revisits))
    return Stream(
        rgb=np.stack([f.image for f in fr]),
        depth=np.stack([f.depth for f in fr]).astype(np.float32),
        poses=np.stack([f.pose for f in fr]),
        K=fr[0].intrinsics,
        seed=seed,
    )


@dataclass
class PolicyOutput:
    """Per-frame predictions of one run: depth [T, H, W], poses [T, 4, 4] (camera-to-world,
    world = first camera), world points [T, H, W, 3], confidence [T, H, W], seconds; and what
    the rule wrote: gates [T, S] (G = M ⊙ β per frame and state token) and write_counts [S]
    (frames in which each token's mask was set)."""

    policy: str
    depth: np.ndarray
    poses: np.ndarray
    world: np.ndarray
    conf: np.ndarray
    seconds: float
    gates: np.ndarray | None = None
    write_counts: np.ndarray | None = None

    @property
    def fps(self) -> float:
        return len(self.depth) / max(self.seconds, 1e-9)


def load_model(weights: str | Path | None = None) -> tuple[Any, Any]:
    """(adapter, model) for ``weights`` (default: the shipped file), eval mode on CPU."""
    from .adapter import Cut3rAdapter

    adapter = Cut3rAdapter()
    model = adapter.build(None, weights=str(weights or shipped_weights()))
    return adapter, model


def run_policy(
    adapter: Any, model: Any, policy: str, rgb: np.ndarray, progress: bool = False
) -> PolicyOutput:
    """Stream ``rgb`` [T, H, W, 3] through ``model`` with ``policy`` attached (then detached);
    ``progress``: a frame bar for this policy (on a terminal only)."""
    import torch
    from memix.progress import progress_bar

    depth, poses, world, conf, gates = [], [], [], [], []
    bar = progress_bar(len(rgb), desc=policy, enabled=progress, leave=False)
    with adapter.streamer(model, policy, size=INPUT_SIZE) as st, torch.inference_mode():
        t0 = time.perf_counter()
        for img in rgb:
            p = st.step(img)
            depth.append(p.depth)
            poses.append(p.camera_pose)
            world.append(p.pts3d_world)
            conf.append(p.conf)
            gates.append(st.session.last_step.gate.reshape(-1, st.session.spec.num_tokens)[0])
            bar.update(1)
        dt = time.perf_counter() - t0
        counts = st.session.diagnostics.write_counts.detach().cpu().numpy().astype(np.int64)
    bar.close()
    return PolicyOutput(
        policy,
        np.stack(depth),
        np.stack(poses),
        np.stack(world),
        np.stack(conf),
        dt,
        gates=torch.stack(gates).float().cpu().numpy(),
        write_counts=counts.reshape(-1),
    )


def score(out: PolicyOutput, stream: Stream) -> dict[str, float]:
    """ATE / RPE (Sim(3), evo definitions), Abs Rel / δ<1.25 (:data:`DEPTH_ALIGN`), fps."""
    from memix.metrics import evaluate_depth, evaluate_poses

    pm = evaluate_poses(out.poses, stream.poses)
    dm = evaluate_depth(out.depth, stream.depth, DEPTH_ALIGN)
    return {
        "ate": pm.ate,
        "rpe_trans": pm.rpe_trans,
        "rpe_rot_deg": pm.rpe_rot_deg,
        "abs_rel": dm.abs_rel,
        "delta_1": dm.delta_1,
        "depth_scale": dm.scale,
        "fps": out.fps,
    }


def baselines(stream: Stream) -> dict[str, float]:
    """Trivial predictors: constant depth (Abs Rel) and identity poses (ATE).

    The constant map is scaled by ``median(gt)``: the exact minimiser of the L1 fit behind
    :data:`DEPTH_ALIGN` for a constant prediction, so this is the best that fit can make of
    it.

    The identity trajectory is degenerate for Umeyama; its best Sim(3) alignment (scale → 0)
    puts every position at the GT centroid, so its ATE is the RMS distance of the GT
    camera centres from their centroid.
    """
    from memix.metrics import evaluate_depth

    return {
        "abs_rel_constant_depth": evaluate_depth(
            np.ones_like(stream.depth), stream.depth, "median"
        ).abs_rel,
        "ate_identity_poses": identity_pose_ate(stream.poses),
    }


def identity_pose_ate(poses: np.ndarray) -> float:
    """ATE (m) of identity poses against ``poses`` [T, 4, 4] camera-to-world: the RMS
    distance of the camera centres from their centroid (see :func:`baselines`)."""
    c = poses[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum((c - c.mean(0)) ** 2, axis=1))))


def format_table(rows: dict[str, dict[str, float]], base: dict[str, float] | None = None) -> str:
    """A Markdown table of :func:`score` rows (one per policy)."""
    head = "| policy | ATE (m) | RPE trans (m) | RPE rot (°) | Abs Rel | δ<1.25 | fps |"
    lines = [head, "|" + "---|" * 7]
    for name, r in rows.items():
        shown = f"{name} (control: never writes the state)" if name == NEVER_WRITE else name
        lines.append(
            f"| {shown} | {r['ate']:.4f} | {r['rpe_trans']:.4f} | {r['rpe_rot_deg']:.3f} | "
            f"{r['abs_rel']:.4f} | {r['delta_1']:.4f} | {r['fps']:.1f} |"
        )
    if base:
        lines.append(
            f"| *constant depth / identity pose* | {base['ate_identity_poses']:.4f} | – | – | "
            f"{base['abs_rel_constant_depth']:.4f} | – | – |"
        )
    return "\n".join(lines)


TRAINED_WINDOW = 16
"""Longest training window of the shipped weights, in frames (docs/experiments.md §2)."""


def summary_lines(
    rows: dict[str, dict[str, float]], base: dict[str, float], frames: int, shipped: bool
) -> list[str]:
    """How to read the table: each rule against the trivial predictors, in words.

    One line with the range over rules of Abs Rel / constant-depth Abs Rel and ATE /
    identity-pose ATE (lower is better, 1 = no better than the trivial predictor). For the
    shipped weights on a stream more than twice as long as their longest training window,
    a second line says that their poses drift there.
    """
    if not rows:
        return []

    def span(key: str, ref: float) -> str:
        r = [v[key] / ref for v in rows.values()] if ref > 0 else []
        if not r:
            return "–"
        lo, hi = min(r), max(r)
        return f"{lo:.2f}×" if f"{lo:.2f}" == f"{hi:.2f}" else f"{lo:.2f}–{hi:.2f}×"

    depth = span("abs_rel", base["abs_rel_constant_depth"])
    pose = span("ate", base["ate_identity_poses"])
    out = [f"vs trivial predictors: Abs Rel {depth} constant depth, ATE {pose} identity poses"]
    if shipped and frames > 2 * TRAINED_WINDOW:
        out.append(
            f"note: the shipped tiny model was trained on windows of at most {TRAINED_WINDOW} "
            f"frames; on this {frames}-frame stream its poses drift (docs/experiments.md §4). "
            "--frames 32 is the length its test uses."
        )
    return out


def _gt_world_points(stream: Stream) -> np.ndarray:
    """GT points of every frame in the first camera's frame, [T, H, W, 3]."""
    h, w = stream.depth.shape[1:]
    jj, ii = np.mgrid[0:h, 0:w]
    K = stream.K
    rays = np.stack([(ii - K[0, 2]) / K[0, 0], (jj - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    cam = rays[None] * stream.depth[..., None]
    rel = np.linalg.inv(stream.poses[0])[None] @ stream.poses
    return np.einsum("tij,thwj->thwi", rel[:, :3, :3], cam) + rel[:, None, None, :3, 3]


def write_outputs(
    out_dir: Path, stream: Stream, outs: Sequence[PolicyOutput], max_points: int = 60_000
) -> list[Path]:
    """Plots (:mod:`memix_cut3r.demo_plots`) and PLY reconstructions (see module docstring);
    returns the written paths."""
    from memix.evaluation.ply import subsample_points, write_ply
    from memix.metrics import align_depth, align_trajectory

    from .demo_plots import write_plots

    rel = np.linalg.inv(stream.poses[0])[None] @ stream.poses
    gt_c = rel[:, :3, 3]
    centres, depth_err = [], []
    for o in outs:
        aligned, _ = align_trajectory(o.poses, rel)
        centres.append(aligned[:, :3, 3])
        s, _ = align_depth(o.depth, stream.depth, DEPTH_ALIGN)
        err = np.abs(s * o.depth - stream.depth) / stream.depth
        depth_err.append(err.reshape(len(err), -1).mean(1))
    s_tokens = next((o.gates.shape[1] for o in outs if o.gates is not None), 0)
    written = write_plots(
        out_dir,
        [o.policy for o in outs],
        centres,
        gt_c,
        depth_err,
        [o.gates if o.gates is not None else np.zeros((len(gt_c), s_tokens)) for o in outs],
        [o.write_counts if o.write_counts is not None else np.zeros(s_tokens) for o in outs],
    )
    colors = stream.rgb.reshape(-1, 3)
    n = colors.shape[0]
    idx = subsample_points(n, max_points, seed=0)
    gt = _gt_world_points(stream).reshape(-1, 3)
    write_ply(out_dir / "recon_gt.ply", gt[idx], colors[idx])
    written.append(out_dir / "recon_gt.ply")
    for o in outs:
        s, _ = align_depth(o.depth, stream.depth, DEPTH_ALIGN)
        keep = o.conf.reshape(-1) >= np.quantile(o.conf, 0.2)
        sel = idx[keep[idx]]
        p = out_dir / f"recon_{o.policy}.ply"
        write_ply(p, s * o.world.reshape(-1, 3)[sel], colors[sel])
        written.append(p)
    return written


def run_demo(
    out_dir: str | Path = "memix-demo",
    *,
    frames: int = DEMO_FRAMES,
    seed: int = DEMO_SEED,
    policies: Sequence[str] = DEFAULT_POLICIES,
    weights: str | Path | None = None,
    threads: int | None = 1,
    echo: Callable[[str], Any] = print,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the demo (module docstring); returns ``{"scores", "baselines", "files"}``.

    ``threads``: torch intra-op threads (process-wide; None leaves torch's default). One
    thread is as fast for this tiny model and far faster on a busy machine. ``progress``: a
    frame bar per policy on stderr (on a terminal only).
    """
    import torch

    if frames < 3:
        # an InputError (a ValueError): `memix demo --frames 2` is one message, not a traceback
        raise InputError(
            f"memix demo cut3r: --frames must be at least 3 (Sim(3) alignment), got {frames}"
        )
    if threads is not None:
        torch.set_num_threads(int(threads))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    echo(f"rendering held-out synthetic stream: {frames} frames, 64x48, scene seed {seed}")
    stream = held_out_stream(frames, seed)
    adapter, model = load_model(weights)
    outs, rows = [], {}
    for pol in policies:
        o = run_policy(adapter, model, pol, stream.rgb, progress=progress)
        outs.append(o)
        rows[pol] = score(o, stream)
        echo(f"  {pol}: {o.fps:.1f} fps")
    base = baselines(stream)
    table = format_table(rows, base)
    echo(table)
    for line in summary_lines(rows, base, frames, shipped=weights is None):
        echo(line)
    files = write_outputs(out, stream, outs)
    result = {
        "frames": frames,
        "seed": seed,
        "scores": rows,
        "baselines": base,
        "files": [str(f) for f in files],
    }
    write_text(out / "table.md", table + "\n")
    write_text(out / "results.json", json.dumps(result, indent=1))
    echo(
        f"wrote {out}/ (results.json, table.md, trajectories.png, errors_per_frame.png, "
        "write_counts.png, writes_over_time.png, recon_*.ply)"
    )
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m memix_cut3r.demo [OUT_DIR] [--frames N] [--seed S] [--threads T]``."""
    import argparse

    ap = argparse.ArgumentParser(description="the shipped tiny CUT3R with four update rules")
    ap.add_argument("out_dir", nargs="?", default="memix-demo")
    ap.add_argument("--frames", type=int, default=DEMO_FRAMES)
    ap.add_argument("--seed", type=int, default=DEMO_SEED)
    ap.add_argument("--policies", nargs="+", default=list(DEFAULT_POLICIES))
    ap.add_argument("--weights", default=None)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    run_demo(a.out_dir, frames=a.frames, seed=a.seed, policies=a.policies, weights=a.weights,
             threads=a.threads)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
