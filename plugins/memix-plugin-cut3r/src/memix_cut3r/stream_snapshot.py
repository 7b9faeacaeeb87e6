"""Checks of a CUT3R stream snapshot (:meth:`Cut3rStreamer.state_tensors
<memix_cut3r.streaming.Cut3rStreamer.state_tensors>`) against the model that is to continue it.

:func:`check_stream_snapshot` refuses, with one :class:`~memix_cut3r.errors.CheckpointError`
listing every problem, a snapshot that is not a CUT3R stream snapshot (e.g. the toy
backbone's), disagrees with the streamer on having a policy, lacks an entry, or holds a
recurrent-state tensor of another shape or dtype, NaN / inf values, or a frame counter that is
not an integer ≥ 0. Nothing is restored until it passes, so a refused snapshot leaves the
streamer as it was.
"""

from __future__ import annotations

import torch
from memix.snapshots import bool_problem, count_problem, float_problem

from .errors import CheckpointError
from .model import Cut3rModel

__all__ = ["STATE_FIELDS", "check_stream_snapshot"]

STATE_FIELDS = (
    "state_feat",
    "mem",
    "state_pos",
    "init_state_feat",
    "init_mem",
    "use_pose_token",
    "after_reset",
)
"""The :class:`~memix_cut3r.model.Cut3rState` tensors, saved as ``model.<field>``."""


def _want_shapes(model: Cut3rModel, batch: int) -> dict[str, tuple[int, ...]]:
    c = model.config
    mem = tuple(model.pose_retriever.mem.shape[1:])
    return {
        "state_feat": (batch, c.state_size, c.dec_embed_dim),
        "init_state_feat": (batch, c.state_size, c.dec_embed_dim),
        "state_pos": (batch, c.state_size, 2),
        "mem": (batch, *mem),
        "init_mem": (batch, *mem),
        "use_pose_token": (batch,),
        "after_reset": (batch,),
    }


def _started_problems(model: Cut3rModel, tensors: dict[str, torch.Tensor]) -> list[str | None]:
    """Problems of the recurrent state of a started stream (all entries present)."""
    s = tensors["model.state_feat"]
    want = (model.config.state_size, model.config.dec_embed_dim)
    if s.dim() != 3 or tuple(s.shape[1:]) != want:
        raise CheckpointError(
            f"snapshot state is {tuple(s.shape)}, this model's is [B, {want[0]}, {want[1]}]"
        )
    shapes = _want_shapes(model, int(s.shape[0]))
    bad = [
        f"model.{f}: snapshot {tuple(tensors[f'model.{f}'].shape)} vs this model {shape}"
        for f, shape in shapes.items()
        if tuple(tensors[f"model.{f}"].shape) != shape
    ]
    if bad:
        raise CheckpointError(
            "the snapshot was taken with another CUT3R configuration: " + "; ".join(bad)
        )
    dtype = model.pose_token.dtype
    problems: list[str | None] = [
        float_problem(f"model.{f}", tensors[f"model.{f}"], dtype)
        for f in ("state_feat", "mem", "init_state_feat", "init_mem")
    ]
    pos = tensors["model.state_pos"]
    ref = model.state_positions(int(s.shape[0]), torch.device("cpu"))
    if pos.dtype != ref.dtype:
        problems.append(
            f"model.state_pos is {pos.dtype}; expected {ref.dtype}".replace("torch.", "")
        )
    elif not torch.equal(pos.cpu(), ref):
        problems.append("model.state_pos differs from this model's state positions")
    problems += [
        bool_problem(f"model.{f}", tensors[f"model.{f}"], None)
        for f in ("use_pose_token", "after_reset")
    ]
    problems.append(count_problem("model.frames", tensors["model.frames"], scalar=True))
    return problems


def check_stream_snapshot(
    model: Cut3rModel,
    tensors: dict[str, torch.Tensor],
    *,
    has_policy: bool,
    clock: dict[str, torch.Tensor],
) -> bool:
    """Raise :class:`CheckpointError` unless ``tensors`` is a stream snapshot ``model`` (with
    a policy attached iff ``has_policy``) can continue; returns whether the stream had started.

    ``clock`` is the live attachment's stream clock (bool flags, from
    ``AttachHandle.snapshot_state()["adapter"]``): the snapshot must hold each as a bool scalar
    ``adapter.<name>``. The policy entries
    (``policy.*``) are checked by the update session when restored."""
    if "stream.started" not in tensors:
        found = ", ".join(sorted(tensors)[:8]) or "no entries"
        raise CheckpointError(
            f"not a CUT3R stream snapshot: 'stream.started' is missing (found {found}); "
            "snapshots come from Cut3rStreamer.save_state / state_tensors"
        )
    snap_policy = any(k.startswith("policy.") for k in tensors)
    if snap_policy != has_policy:
        raise CheckpointError(
            "snapshot and streamer disagree on the policy: the snapshot "
            f"{'has' if snap_policy else 'has no'} policy state, the streamer "
            f"{'has' if has_policy else 'has no'} policy"
        )
    problems: list[str | None] = [bool_problem("stream.started", tensors["stream.started"])]
    started = problems[0] is None and bool(tensors["stream.started"].item())
    needed = [f"model.{f}" for f in (*STATE_FIELDS, "frames")] if started else []
    missing = [k for k in needed if k not in tensors]
    clock_keys = [f"adapter.{k}" for k in clock]
    missing += [k for k in clock_keys if k not in tensors]
    if missing:
        raise CheckpointError(f"the snapshot lacks {', '.join(missing)}")
    if started:
        problems += _started_problems(model, tensors)
    problems += [bool_problem(k, tensors[k]) for k in clock_keys]
    found = [p for p in problems if p]
    if found:
        raise CheckpointError("the snapshot does not fit this streamer: " + "; ".join(found))
    return started
