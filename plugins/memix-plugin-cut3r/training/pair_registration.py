"""Can a model register one frame against the previous one through its state? Two-frame streams.

Usage::

    python plugins/memix-plugin-cut3r/training/pair_registration.py --weights W \
        [--seeds 9000 9001] [--gaps 1 2 4 8] [--pairs 12]

For each validation stream (``memix stream synth`` scenes, seeds < 10 000) and each gap g,
``--pairs`` frame pairs (s, s + g) run as two-frame streams, once with ``cut3r`` (frame 0
written into the state) and once with the never-write control (the state stays at its
initialisation). The second frame's predicted pose relative to the first (camera-to-world,
world = first camera) is compared with the ground truth's, scale-free:

* rotation error, degrees: the angle of R̂ᵀR; identity poses score the true angle;
* translation residual: ‖s·t̂ − t‖ / ‖t‖ at the best scale s ≥ 0 (0 is perfect, identity
  poses and any direction at 90° or more from the truth score 1).

This isolates the base case of tracking (the pose of a frame one step after the reference)
from everything that makes long streams hard. The two runs differ only in whether frame 0
is written into the state (the pose retriever's memory is written in both, unless the
weights ablate it), so any gap between the two columns is the state's doing. The last
line is ``pair_rotation_ratio: X``, ``cut3r``'s mean rotation error over the identity
baseline's at the largest gap.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

STREAMED = "cut3r"
NEVER_WRITE = "ttt3r_memix_no_update"


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle of a 3×3 rotation matrix, degrees in [0, 180]."""
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_residual(t_pred: np.ndarray, t_true: np.ndarray) -> float:
    """‖s·t_pred − t_true‖ / ‖t_true‖ at the best s ≥ 0, in [0, 1]; needs ‖t_true‖ > 0."""
    n_true = float(np.linalg.norm(t_true))
    if n_true <= 0.0:
        raise ValueError("the true translation is zero: the residual is undefined")
    denom = float(t_pred @ t_pred)
    s = max(0.0, float(t_pred @ t_true) / denom) if denom > 0.0 else 0.0
    return float(np.linalg.norm(s * t_pred - t_true)) / n_true


def relative_pose(c2w_a: np.ndarray, c2w_b: np.ndarray) -> np.ndarray:
    """Pose of camera b in camera a's frame: inv(c2w_a) @ c2w_b (4×4)."""
    return np.linalg.inv(c2w_a) @ c2w_b


@dataclass(frozen=True)
class PairErrors:
    """Errors of one pair: rotation (deg) and translation residual, per policy and identity."""

    rot_true: float
    rot: dict[str, float]
    trans: dict[str, float]


def pair_errors(pred_rel: dict[str, np.ndarray], true_rel: np.ndarray) -> PairErrors:
    """Score each policy's predicted relative pose (4×4) against ``true_rel`` (4×4)."""
    rot, trans = {}, {}
    for name, p in pred_rel.items():
        rot[name] = rotation_angle_deg(p[:3, :3].T @ true_rel[:3, :3])
        trans[name] = translation_residual(p[:3, 3], true_rel[:3, 3])
    return PairErrors(rotation_angle_deg(true_rel[:3, :3]), rot, trans)


def pair_starts(frames: int, gap: int, pairs: int) -> list[int]:
    """``pairs`` start frames spread evenly over ``[0, frames - 1 - gap]``."""
    last = frames - 1 - gap
    if last < 0:
        raise ValueError(f"a gap of {gap} needs at least {gap + 1} frames, got {frames}")
    return sorted({round(float(x)) for x in np.linspace(0, last, pairs)})


def measure(weights: str | None, seeds: Sequence[int], gaps: Sequence[int], pairs: int):
    """{gap: [PairErrors, ...]} over all seeds and pairs."""
    from memix_cut3r import demo

    adapter, model = demo.load_model(weights)
    frames = max(gaps) + pairs + 1
    out: dict[int, list[PairErrors]] = {g: [] for g in gaps}
    for seed in seeds:
        stream = demo.held_out_stream(max(frames, 2 * max(gaps) + 2), seed=seed)
        n = len(stream.rgb)
        for g in gaps:
            for s in pair_starts(n, g, pairs):
                rgb = stream.rgb[[s, s + g]]
                pred = {
                    name: relative_pose(*demo.run_policy(adapter, model, name, rgb).poses)
                    for name in (STREAMED, NEVER_WRITE)
                }
                true = relative_pose(stream.poses[s], stream.poses[s + g])
                out[g].append(pair_errors(pred, true))
    return out


def table(results: dict[int, list[PairErrors]]) -> str:
    """Markdown table of the mean errors per gap."""
    lines = [
        "| gap | rotation (identity) | rot. cut3r | rot. never-write "
        "| trans. cut3r | trans. never-write |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for g, errs in results.items():
        rot_true = np.mean([e.rot_true for e in errs])
        rot = {k: np.mean([e.rot[k] for e in errs]) for k in (STREAMED, NEVER_WRITE)}
        trans = {k: np.mean([e.trans[k] for e in errs]) for k in (STREAMED, NEVER_WRITE)}
        lines.append(
            f"| {g} | {rot_true:.2f}° | {rot[STREAMED]:.2f}° | {rot[NEVER_WRITE]:.2f}° "
            f"| {trans[STREAMED]:.3f} | {trans[NEVER_WRITE]:.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None, help="weights file or name (default: shipped)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[9000, 9001])
    ap.add_argument("--gaps", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--pairs", type=int, default=12, help="pairs per gap and stream")
    args = ap.parse_args(argv)
    if min(args.gaps) < 1:
        ap.error(f"--gaps must be frame gaps >= 1, got {args.gaps}")
    if args.pairs < 1:
        ap.error(f"--pairs must be >= 1, got {args.pairs}")
    if any(s >= 10_000 for s in args.seeds):
        ap.error("--seeds must be held-out or validation seeds (< 10 000)")
    results = measure(args.weights, args.seeds, args.gaps, args.pairs)
    print(table(results))
    top = results[max(args.gaps)]
    ratio = np.mean([e.rot[STREAMED] for e in top]) / np.mean([e.rot_true for e in top])
    print(f"pair_rotation_ratio: {ratio:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
