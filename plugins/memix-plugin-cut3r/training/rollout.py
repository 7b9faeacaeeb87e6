"""Differentiable recurrent rollout of a CUT3R-structured network over a sequence (§3.4).

Training uses the CUT3R rule (full state write each frame) with backpropagation through
the whole sequence, or, with ``detach_every=K``, truncated back-propagation through time:
the state and the pose memory are detached after every K-th frame, so no gradient crosses
those boundaries while the loss still covers (and normalises over) the whole window.

The encoder runs once over all B·T frames (like CUT3R's batched ``_encode_views``) and the
heads run once over all frames after the recurrent loop, which is equivalent to running them
per frame because a frame's head output depends only on that frame's decoder output.

Shapes: imgs ``[B, T, 3, H, W]`` in [-1, 1]; outputs ``[B, T, H, W, 3]`` points,
``[B, T, H, W]`` confidences, ``[B, T, 7]`` poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from objective import postprocess_map, postprocess_pose


@dataclass
class Rollout:
    pts_self: torch.Tensor
    conf_self: torch.Tensor
    pts_world: torch.Tensor
    conf_world: torch.Tensor
    pose: torch.Tensor


def rollout(model, imgs: torch.Tensor, detach_every: int | None = None) -> Rollout:
    """Run ``model`` (a :class:`tiny_cut3r.TinyCUT3R`-like module) over ``imgs``; with
    ``detach_every`` = K ≥ 1, cut the gradient through the state and memory after frames
    K−1, 2K−1, … (K ≥ T is full back-propagation, bit for bit)."""
    b, t, c, h, w = imgs.shape
    feat, pos = model.encode(imgs.reshape(b * t, c, h, w))
    n, e = feat.shape[1:]
    feat = feat.reshape(b, t, n, e)
    pos = pos.reshape(b, t, n, 2)
    state, mem = model.init_state(b)
    outs = []
    for i in range(t):
        f_i, p_i = feat[:, i], pos[:, i]
        g = f_i.mean(1, keepdim=True)
        if i == 0:
            pose_q = model.pose_token.expand(b, -1, -1)
        else:
            pose_q = model.pose_retriever.inquire(g, mem)
        new_state, x_out = model.decode(state, f_i, p_i, pose_q)
        mem = model.pose_retriever.update_mem(mem, g, x_out[:, :1])
        state = new_state
        if detach_every is not None and (i + 1) % detach_every == 0:
            state, mem = state.detach(), mem.detach()
        outs.append(x_out)
    x_all = torch.stack(outs, 1).reshape(b * t, n + 1, -1)
    raw_self, raw_cross, raw_pose = model.downstream_head(x_all, (h, w), pos.reshape(b * t, n, 2))
    ps, cs = postprocess_map(raw_self, pos_z=True)
    pw, cw = postprocess_map(raw_cross, pos_z=False)
    pose = postprocess_pose(raw_pose)
    return Rollout(
        ps.reshape(b, t, h, w, 3),
        cs.reshape(b, t, h, w),
        pw.reshape(b, t, h, w, 3),
        cw.reshape(b, t, h, w),
        pose.reshape(b, t, 7),
    )
