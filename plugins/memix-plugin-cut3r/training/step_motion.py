"""A scale-free loss on the direction of each frame-to-frame step (``--step-direction-weight``).

Not in CUT3R (issue #28). CUT3R's pose loss compares each frame's translation relative to
the window's first frame, ``‖t̂_t / z_pr − t_t / z_gt‖``: the far frames of a window, whose
translations are largest, weigh most, and a step of a few centimetres between consecutive
frames, at 64 × 48 pixels hard to tell from a small turn, weighs almost nothing. This term
asks for the *direction* of every step, whatever its length.

For consecutive frames ``t − 1, t`` of a window, the step is the camera's motion seen from
camera ``t − 1``: ``d_t = R_{t−1}ᵀ (c_t − c_{t−1})`` (c2w rotations R, centres c; OpenCV
camera axes), the predicted one with the predicted rotation (detached: the term trains
translations only) and the true one with the true rotation. The loss is

    Σ_t w_t · (1 − cos(d̂_t, d_t)) / Σ_t w_t,   w_t = ‖d_t‖ / z_gt,

over all steps of the batch: 0 when every predicted step points the right way, 1 when
they are all perpendicular, 2 when all reversed. Weighting by the true step length
(divided by the sequence's scale ``z_gt``, so weights are comparable across scenes) keeps
near-standstill steps, whose direction is ill-defined, from dominating. It is invariant to
the scale of the predicted translations, so it adds no scale constraint of its own.
"""

from __future__ import annotations

import torch

_EPS = 1e-8


def camera_steps(pose: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """Per-step motions ``[B, T − 1, 3]`` in the earlier camera's axes.

    ``pose`` ``[B, T, 7]`` is ``(tx, ty, tz, qw, qx, qy, qz)`` camera-to-first-camera; only
    its translations are read. ``rot`` ``[B, T, 3, 3]`` holds the matching rotations.
    """
    delta = pose[:, 1:, :3] - pose[:, :-1, :3]
    return torch.einsum("btji,btj->bti", rot[:, :-1], delta)


def step_direction_loss(
    pred_pose: torch.Tensor,
    pred_rot: torch.Tensor,
    gt_pose: torch.Tensor,
    gt_rot: torch.Tensor,
    z_gt: torch.Tensor,
) -> torch.Tensor:
    """The module docstring's loss, a scalar tensor (0 for windows of one frame, and when
    no true step moves). Poses ``[B, T, 7]``, rotations ``[B, T, 3, 3]``, ``z_gt`` ``[B]``
    (the sequences' GT scale factors, ``objective.norm_factors``). ``pred_rot`` is
    detached here, so gradients reach the predicted translations only."""
    if pred_pose.shape[1] < 2:
        return pred_pose.new_zeros(())
    d_hat = camera_steps(pred_pose, pred_rot.detach())
    d = camera_steps(gt_pose, gt_rot)
    length = d.norm(dim=-1)
    w = (length / z_gt[:, None]).detach()
    # all weights are 0 when no step moves: the clamped divisor then gives 0, with no host
    # round trip (a sync per step on a GPU) to test for it
    total_w = w.sum().clamp_min(torch.finfo(w.dtype).tiny)
    cos = (d_hat * d).sum(-1) / (d_hat.norm(dim=-1) * length).clamp_min(_EPS)
    return (w * (1 - cos)).sum() / total_w
