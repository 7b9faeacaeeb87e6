"""How much do a model's outputs depend on its state? ``cut3r`` against the never-write control.

Usage::

    python plugins/memix-plugin-cut3r/training/state_dependence.py [--weights W] \
        [--seeds 101 202 ...] [--frames 200] [--prefixes 32 64 100 ...]

Each held-out stream (``memix stream synth`` scenes, seeds < 10 000) runs twice through
the plugin: with the ``cut3r`` policy (the state is written in full every frame) and with
``ttt3r_memix_no_update`` (k = 0: the state is never written after its initialisation;
the pose retriever's memory is written as usual). Both are scored like the long-stream
experiment (``memix_cut3r.demo.score``: ATE after one Sim(3) per sequence, Abs Rel with
one L1 depth scale per sequence). The figure is the control's mean over the scenes
relative to ``cut3r``'s, minus one, for ATE and for Abs Rel: +0.15 means the control is
15 % worse. The table also gives the trivial predictors (identity poses, constant depth)
and each policy's ratio to them. Issue #28's bar: at least +0.15 on either, at 200 frames,
on the held-out scenes :data:`HELD_OUT_SEEDS` (fixed before any state-dependent model was
trained).

``--prefixes N …`` also scores the first N frames of each stream on their own (ATE with
its own Sim(3) over those N poses, and the identity baseline of the same N): where along the
stream the state starts to matter (run ``L96``, trained on 48–96-frame windows, opened the
gap only over about that many frames).

A line also gives each policy's mean rotation error relative to the first frame
(:func:`rotation_errors_deg`): ATE scores camera centres only, and ``cut3r-synth-tiny``
scores 0.25× identity at 32 frames while predicting almost no rotation.

The last line is the headline, ``state_dependence: X`` with X the larger of the two.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pair_registration import rotation_angle_deg

HELD_OUT_SEEDS = (101, 202, 303, 404, 505, 606, 707)
"""Held-out scenes of issue #28's bar and experiment, fixed on 2026-12-24 before training
(the first three are the long-stream experiment's earlier scenes)."""
BAR = 0.15
"""The control must be at least this much worse (relative) on ATE or on Abs Rel."""
STREAMED = "cut3r"
NEVER_WRITE = "ttt3r_memix_no_update"
BASELINE = "baseline"
"""Row key of the trivial predictors: identity poses (ATE) and constant depth (Abs Rel)."""


@dataclass(frozen=True)
class Dependence:
    """Means over the scenes and the control's relative worsening (``never / streamed - 1``)."""

    ate: tuple[float, float]  # (streamed, never-write) mean ATE, metres
    abs_rel: tuple[float, float]  # (streamed, never-write) mean Abs Rel

    @property
    def ate_worse(self) -> float:
        return self.ate[1] / self.ate[0] - 1.0

    @property
    def abs_rel_worse(self) -> float:
        return self.abs_rel[1] / self.abs_rel[0] - 1.0

    @property
    def figure(self) -> float:
        """The larger relative worsening: the number the bar applies to."""
        return max(self.ate_worse, self.abs_rel_worse)

    def meets_bar(self, bar: float = BAR) -> bool:
        return self.figure >= bar


def mean_over(rows: list[dict[str, dict[str, float]]], row_key: str, metric: str) -> float:
    """Mean of ``rows[i][row_key][metric]`` over the scenes."""
    return float(np.mean([r[row_key][metric] for r in rows]))


def dependence(rows: list[dict[str, dict[str, float]]]) -> Dependence:
    """Means over ``rows`` (one per scene: ``{policy: {"ate": …, "abs_rel": …}}``)."""
    if not rows:
        raise ValueError("no scenes to average")
    return Dependence(
        ate=(mean_over(rows, STREAMED, "ate"), mean_over(rows, NEVER_WRITE, "ate")),
        abs_rel=(mean_over(rows, STREAMED, "abs_rel"), mean_over(rows, NEVER_WRITE, "abs_rel")),
    )


def prefix_key(n: int) -> str:
    """Row metric name of the ATE over a stream's first ``n`` frames."""
    return f"ate@{n}"


def prefix_ates(est: np.ndarray, ref: np.ndarray, lengths: Sequence[int]) -> dict[str, float]:
    """ATE (m) of the first n poses, Sim(3)-aligned on those n alone, for each n in
    ``lengths`` (3 ≤ n ≤ T); ``est`` and ``ref`` [T, 4, 4] camera-to-world."""
    from memix.metrics import evaluate_poses

    for n in lengths:
        if not 3 <= n <= len(ref):
            raise ValueError(f"prefix of {n} frames: must be in [3, {len(ref)}]")
    return {prefix_key(n): evaluate_poses(est[:n], ref[:n]).ate for n in lengths}


ROT = "rot"
"""Row metric name of the mean rotation error relative to the first frame (degrees)."""


def rotation_errors_deg(est: np.ndarray, ref: np.ndarray) -> float:
    """Mean over frames of the angle (degrees) between the estimated and the true rotation
    relative to the first frame, ``est`` and ``ref`` [T, 4, 4] camera-to-world. ATE aligns
    and scores camera centres only, so a model that predicts no rotation at all can still
    score well on it; this is the check that it does not (identity poses score the mean
    true rotation)."""
    r_est = np.swapaxes(est[:1, :3, :3], -1, -2) @ est[:, :3, :3]
    r_ref = np.swapaxes(ref[:1, :3, :3], -1, -2) @ ref[:, :3, :3]
    diff = np.swapaxes(r_est, -1, -2) @ r_ref
    return float(np.mean([rotation_angle_deg(d) for d in diff]))


def measure(
    adapter, model, seeds, frames: int, prefixes: Sequence[int] = ()
) -> list[dict[str, dict[str, float]]]:
    """One row per seed: ``{policy: score}`` for the streamed and the never-write policy,
    plus ``BASELINE: {"ate": identity poses, "abs_rel": constant depth}`` (the trivial
    predictors of ``memix_cut3r.demo.baselines``, to read both policies against). With
    ``prefixes``, each entry also holds ``prefix_key(n)``: the ATE over the first n frames
    (:func:`prefix_ates`; for the baseline, identity poses over those n)."""
    from memix_cut3r.demo import baselines, held_out_stream, identity_pose_ate, run_policy, score

    rows = []
    for seed in seeds:
        stream = held_out_stream(frames, seed)
        row = {}
        for pol in (STREAMED, NEVER_WRITE):
            out = run_policy(adapter, model, pol, stream.rgb)
            row[pol] = {**score(out, stream), **prefix_ates(out.poses, stream.poses, prefixes)}
            row[pol][ROT] = rotation_errors_deg(out.poses, stream.poses)
        b = baselines(stream)
        row[BASELINE] = {"ate": b["ate_identity_poses"], "abs_rel": b["abs_rel_constant_depth"]}
        identity = np.repeat(np.eye(4)[None], len(stream.poses), 0)
        row[BASELINE][ROT] = rotation_errors_deg(identity, stream.poses)
        row[BASELINE].update({prefix_key(n): identity_pose_ate(stream.poses[:n]) for n in prefixes})
        rows.append(row)
    return rows


def prefix_table(rows: list[dict[str, dict[str, float]]], prefixes: Sequence[int]) -> str:
    """Markdown table: per prefix, the mean ATE of both policies and of identity poses, their
    ratios to identity, and the control's relative worsening."""
    lines = [
        f"| first N frames | ATE {STREAMED} | ATE never-write | ATE identity | "
        f"{STREAMED} / identity | never-write / identity | never-write vs {STREAMED} |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in prefixes:
        k = prefix_key(n)
        s, c, b = (mean_over(rows, key, k) for key in (STREAMED, NEVER_WRITE, BASELINE))
        lines.append(
            f"| {n} | {s:.4f} | {c:.4f} | {b:.4f} | {s / b:.3f} | {c / b:.3f} | {c / s - 1:+.1%} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(HELD_OUT_SEEDS))
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--prefixes",
        type=int,
        nargs="+",
        default=[],
        metavar="N",
        help="also score each stream's first N frames alone (3 <= N <= --frames)",
    )
    a = ap.parse_args(argv)
    if a.frames < 2:
        ap.error(f"--frames must be at least 2, got {a.frames}")
    if any(not 3 <= n <= a.frames for n in a.prefixes):
        ap.error(f"--prefixes must lie in [3, --frames = {a.frames}], got {a.prefixes}")
    if any(seed >= 10_000 or seed < 0 for seed in a.seeds):
        ap.error(f"--seeds must be held-out scene seeds in [0, 10000), got {a.seeds}")
    import torch

    from memix_cut3r.checkpoint import CheckpointError
    from memix_cut3r.demo import load_model

    torch.set_num_threads(a.threads)
    try:
        adapter, model = load_model(a.weights)
    except CheckpointError as exc:
        raise SystemExit(f"--weights: {exc}") from None
    rows = measure(adapter, model, a.seeds, a.frames, a.prefixes)
    print(
        f"| seed | ATE {STREAMED} | ATE never-write | ATE identity | Abs Rel {STREAMED} | "
        "Abs Rel never-write | Abs Rel constant |"
    )
    print("|---|---|---|---|---|---|---|")
    for seed, r in zip(a.seeds, rows, strict=True):
        s, n, b = r[STREAMED], r[NEVER_WRITE], r[BASELINE]
        print(
            f"| {seed} | {s['ate']:.4f} | {n['ate']:.4f} | {b['ate']:.4f} | {s['abs_rel']:.4f} | "
            f"{n['abs_rel']:.4f} | {b['abs_rel']:.4f} |"
        )
    d = dependence(rows)
    ate_b, rel_b = mean_over(rows, BASELINE, "ate"), mean_over(rows, BASELINE, "abs_rel")
    print(
        f"| mean | {d.ate[0]:.4f} | {d.ate[1]:.4f} | {ate_b:.4f} | {d.abs_rel[0]:.4f} | "
        f"{d.abs_rel[1]:.4f} | {rel_b:.4f} |"
    )
    print(
        f"against the baselines: ATE {STREAMED} {d.ate[0] / ate_b:.2f}x identity, never-write "
        f"{d.ate[1] / ate_b:.2f}x; Abs Rel {STREAMED} {d.abs_rel[0] / rel_b:.2f}x constant, "
        f"never-write {d.abs_rel[1] / rel_b:.2f}x"
    )
    print(f"never-write vs {STREAMED}: ATE {d.ate_worse:+.1%}, Abs Rel {d.abs_rel_worse:+.1%}")
    rot = {k: mean_over(rows, k, ROT) for k in (STREAMED, NEVER_WRITE, BASELINE)}

    def vs_identity(v: float) -> str:
        return f"{v / rot[BASELINE]:.2f}x identity" if rot[BASELINE] > 0 else "camera never turns"

    print(
        f"rotation error relative to frame 0 (mean over frames; not part of the bar): "
        f"{STREAMED} {rot[STREAMED]:.2f} deg ({vs_identity(rot[STREAMED])}), "
        f"never-write {rot[NEVER_WRITE]:.2f} deg ({vs_identity(rot[NEVER_WRITE])}), "
        f"identity {rot[BASELINE]:.2f} deg"
    )
    if a.prefixes:
        print(prefix_table(rows, a.prefixes))
    print(f"bar (>= {BAR:+.0%} on either): {'met' if d.meets_bar() else 'not met'}")
    print(f"state_dependence: {d.figure:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
