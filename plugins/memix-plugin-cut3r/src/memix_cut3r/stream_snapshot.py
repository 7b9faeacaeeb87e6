"""Checks of a CUT3R stream state (:meth:`Cut3rStreamer.snapshot_state
<memix_cut3r.streaming.Cut3rStreamer.snapshot_state>`, the ``model`` namespace of a snapshot)
against the model that is to continue it.

:func:`check_stream_snapshot` refuses, with one :class:`~memix_cut3r.errors.CheckpointError`
listing every problem, entries that are not a CUT3R stream state (e.g. the toy backbone's),
lack an entry, or hold a recurrent-state tensor of another shape or dtype, NaN / inf values,
or a frame counter that is not an integer ≥ 0. Nothing is restored until it passes, so a
refused snapshot leaves the streamer as it was.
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
"""The :class:`~memix_cut3r.model.Cut3rState` tensors, saved as ``model.<field>`` of a snapshot."""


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
    s = tensors["state_feat"]
    want = (model.config.state_size, model.config.dec_embed_dim)
    if s.dim() != 3 or tuple(s.shape[1:]) != want:
        raise CheckpointError(
            f"snapshot state is {tuple(s.shape)}, this model's is [B, {want[0]}, {want[1]}]"
        )
    shapes = _want_shapes(model, int(s.shape[0]))
    bad = [
        f"{f}: snapshot {tuple(tensors[f].shape)} vs this model {shape}"
        for f, shape in shapes.items()
        if tuple(tensors[f].shape) != shape
    ]
    if bad:
        raise CheckpointError(
            "the snapshot was taken with another CUT3R configuration: " + "; ".join(bad)
        )
    dtype = model.pose_token.dtype
    problems: list[str | None] = [
        float_problem(f, tensors[f], dtype)
        for f in ("state_feat", "mem", "init_state_feat", "init_mem")
    ]
    pos = tensors["state_pos"]
    ref = model.state_positions(int(s.shape[0]), torch.device("cpu"))
    if pos.dtype != ref.dtype:
        problems.append(f"state_pos is {pos.dtype}; expected {ref.dtype}".replace("torch.", ""))
    elif not torch.equal(pos.cpu(), ref):
        problems.append("state_pos differs from this model's state positions")
    problems += [bool_problem(f, tensors[f], None) for f in ("use_pose_token", "after_reset")]
    problems.append(count_problem("frames", tensors["frames"], scalar=True))
    return problems


def check_stream_snapshot(model: Cut3rModel, tensors: dict[str, torch.Tensor]) -> bool:
    """Raise :class:`CheckpointError` unless ``tensors`` (the ``model`` entries of a snapshot)
    are a CUT3R stream state ``model`` can continue; returns whether the stream had started."""
    if "started" not in tensors:
        found = ", ".join(sorted(tensors)[:8]) or "no entries"
        raise CheckpointError(
            f"not a CUT3R stream state: 'started' is missing (found {found}); snapshots come "
            "from Cut3rStreamer.snapshot_state / save_state"
        )
    problems: list[str | None] = [bool_problem("started", tensors["started"])]
    started = problems[0] is None and bool(tensors["started"].item())
    needed = [*STATE_FIELDS, "frames"] if started else []
    allowed = {"started", *needed}
    missing = [k for k in needed if k not in tensors]
    if missing:
        raise CheckpointError(f"the snapshot lacks {', '.join(missing)}")
    extra = sorted(set(tensors) - allowed)
    if extra:
        raise CheckpointError(f"unknown CUT3R stream state entries {extra}")
    if started:
        problems += _started_problems(model, tensors)
    found = [p for p in problems if p]
    if found:
        raise CheckpointError("the snapshot does not fit this streamer: " + "; ".join(found))
    return started
