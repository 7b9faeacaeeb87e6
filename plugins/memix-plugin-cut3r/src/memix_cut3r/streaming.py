"""Frame-by-frame CUT3R inference with O(1) memory in the stream length, and state
snapshots (safetensors) that resume bit-identically.

>>> from memix_cut3r.adapter import Cut3rAdapter
>>> ad = Cut3rAdapter()
>>> model = ad.build("cut3r-512-dpt", weights="cut3r_512_dpt.safetensors")
>>> stream = ad.streamer(model, policy="ttt3r_memix")
>>> for frame in frames:                       # uint8 [H, W, 3] RGB numpy arrays
...     pred = stream.step(frame)              # memix.adapter.FramePrediction
>>> for pred in stream.run(video_frames): ...  # or as a generator
>>> stream.save_state("state.safetensors"); stream.load_state("state.safetensors")

The streamer is the ``model`` piece of a snapshot (:mod:`memix.snapshots`): its
``snapshot_state()`` holds the recurrent state only; ``save_state`` / ``load_state`` compose it
with the attached policy's pieces when the streamer attached one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from numbers import Integral
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from memix.adapter import FramePrediction

from .errors import CheckpointError, CheckpointNotFoundError
from .model import Cut3rModel, Cut3rState
from .model.config import preprocess_size_for
from .preprocess import preprocess
from .stream_snapshot import STATE_FIELDS, check_stream_snapshot


class Cut3rStreamer:
    """A :class:`memix.adapter.StreamingBackbone` over a :class:`Cut3rModel`.

    Args:
        model: the model (its own ``forward_step`` does the work).
        policy: None → the model as is; else a memix policy (preset name, path, YAML, or
            ``UpdatePolicy``), attached through ``adapter`` for the streamer's lifetime
            (:meth:`close` detaches it).
        adapter: the :class:`~memix_cut3r.adapter.Cut3rAdapter` to attach with (default: the
            backbone registered as ``cut3r``).
        size: preprocessing size (224 or 512 rule; default from the model's head).
        crop: centre-crop (True, official demo / pose eval) or resize (False, depth eval).
        world_points: ``"cross"`` → ``pts3d_world`` is the cross head's
            ``pts3d_in_other_view`` (with ``conf``); ``"pose"`` → the self points moved by
            the predicted camera-to-world pose (with ``conf_self``), as the demo shows.
        device: where frames are sent (default: the model's device).
    """

    def __init__(
        self,
        model: Cut3rModel,
        policy: Any = None,
        adapter: Any = None,
        *,
        size: int | None = None,
        crop: bool = True,
        world_points: Literal["cross", "pose"] = "cross",
        device: str | torch.device | None = None,
        record: bool = False,
    ) -> None:
        if world_points not in ("cross", "pose"):
            raise ValueError(f"world_points must be 'cross' or 'pose', got {world_points!r}")
        for name, flag in (("crop", crop), ("record", record)):
            if not isinstance(flag, (bool, np.bool_)):  # 1 / "yes" are refused, not read as true
                raise ValueError(f"{name} must be true or false, got {flag!r}")
        crop, record = bool(crop), bool(record)
        if size is not None and (
            isinstance(size, bool) or not isinstance(size, Integral) or size < 16
        ):
            raise ValueError(f"size must be an integer ≥ 16 (224 or 512 rule), got {size!r}")
        self.model = model
        self.size = int(size) if size is not None else preprocess_size_for(model.config)
        self.crop = crop
        self.world_points = world_points
        try:
            self.device = torch.device(device) if device is not None else model.pose_token.device
        except (RuntimeError, TypeError) as e:
            raise ValueError(f"device {device!r} is not a torch device ({e})") from None
        self.handle = None
        if policy is not None:
            import memix

            # the hook file is found by its registered name: the streamer sits below the
            # adapter (which imports it) and never imports it back
            self.handle = memix.attach(model, policy, adapter=adapter or "cut3r", record=record)
        self._rs: Cut3rState | None = None

    # ------------------------------------------------------------------ StreamingBackbone
    @property
    def session(self) -> Any:
        """The memix UpdateSession (None without a policy)."""
        return None if self.handle is None else self.handle.session

    @property
    def frames(self) -> int:
        """Frames processed since the stream started."""
        return 0 if self._rs is None else self._rs.frames

    def reset(self) -> None:
        """Forget the stream: the next frame is a first frame.

        The state and the policy's per-stream memory are reset before this returns (not at the
        next frame), so an override queued now (``session.override_next_frame``, what an RL
        environment's first action does) applies to the stream's first frame."""
        self._start()

    def _start(self) -> None:
        with torch.no_grad():
            self._rs = self.model.initial_state(1, self.device)  # resets the session (seam)

    def step(
        self, image: Any, *, update: bool = True, reset_after: bool = False
    ) -> FramePrediction:
        """Run one frame (uint8 [H, W, 3] RGB); returns its :class:`FramePrediction`.

        ``update=False`` predicts without writing the state; ``reset_after=True`` resets the
        state after this frame (the official ``reset`` flag).
        """
        x, rgb = preprocess(image, size=self.size, crop=self.crop)
        view = {
            "img": x.to(self.device),
            "img_mask": torch.tensor([True], device=self.device),
            "ray_mask": torch.tensor([False], device=self.device),
            "update": torch.tensor([bool(update)], device=self.device),
            "reset": torch.tensor([bool(reset_after)], device=self.device),
        }
        with torch.no_grad():
            if self._rs is None:
                self._start()
            res, self._rs = self.model.forward_step(view, self._rs)
        return self._prediction(res, rgb)

    def run(self, frames: Iterable[Any]) -> Iterator[FramePrediction]:
        """Yield one :class:`FramePrediction` per frame of ``frames`` (any iterable, e.g. a
        video reader); nothing is kept between frames except the recurrent state."""
        for frame in frames:
            yield self.step(frame)

    def _prediction(self, res: dict[str, torch.Tensor], rgb: np.ndarray) -> FramePrediction:
        pts_self = res["pts3d_in_self_view"][0].float()
        c2w = res["camera_to_world"][0].double()
        if self.world_points == "cross":
            world, conf = res["pts3d_in_other_view"][0].float(), res["conf"][0]
        else:
            world = (pts_self.double() @ c2w[:3, :3].T + c2w[:3, 3]).float()
            conf = res["conf_self"][0]
        return FramePrediction(
            depth=pts_self[..., 2].cpu().numpy(),
            pts3d_self=pts_self.cpu().numpy(),
            pts3d_world=world.cpu().numpy(),
            conf=conf.float().cpu().numpy(),
            camera_pose=c2w.cpu().numpy(),
            rgb=rgb,
        )

    # ------------------------------------------------------------------ snapshots
    def snapshot_state(self) -> dict[str, torch.Tensor]:
        """The backbone's recurrent stream state (the ``model`` namespace of a snapshot,
        :mod:`memix.snapshots`) as CPU tensors: ``started`` and, once the stream started, the
        :class:`~memix_cut3r.model.Cut3rState` fields and ``frames``. The attached policy's
        state is not the streamer's: it is the attachment's (``session``, ``adapter``)."""
        out: dict[str, torch.Tensor] = {"started": torch.tensor(self._rs is not None)}
        if self._rs is not None:
            for f in STATE_FIELDS:
                out[f] = getattr(self._rs, f).detach().cpu().contiguous().clone()
            out["frames"] = torch.tensor(self._rs.frames, dtype=torch.int64)
        return out

    def restore_state(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`snapshot_state`; the stream then continues bit-identically.

        Raises :class:`CheckpointError` (a ``ValueError``) listing what does not fit — not a
        CUT3R stream state, a missing entry, a state tensor of another shape or dtype, NaN /
        inf, a bad frame counter — before anything is restored: a refused snapshot leaves the
        streamer as it was."""
        started = check_stream_snapshot(self.model, tensors)
        rs = None
        if started:
            vals = {f: tensors[f].to(self.device).clone() for f in STATE_FIELDS}
            rs = Cut3rState(**vals, frames=int(tensors["frames"].item()))
        self._rs = rs

    def snapshot_pieces(self) -> dict[str, Any]:
        """This stream's stateful pieces by snapshot namespace: ``model`` (the streamer) and,
        with a policy, the attachment's (:meth:`memix.attach.AttachHandle.snapshot_pieces`)."""
        pieces: dict[str, Any] = {"model": self}
        if self.handle is not None:
            pieces.update(self.handle.snapshot_pieces())
        return pieces

    def save_state(self, path: str | os.PathLike) -> None:
        """Write the snapshot of :meth:`snapshot_pieces` (the one layout of
        :mod:`memix.snapshots`) to a safetensors file (atomically)."""
        from memix.atomic import atomic_path
        from memix.snapshots import take
        from safetensors.torch import save_file

        path = Path(path)
        meta = {
            "format": "memix-snapshot",
            "cut3r_config": json.dumps(self.model.config.to_dict()),
            "policy": ""
            if self.handle is None
            else str(getattr(self.handle.policy, "name", "") or ""),
        }
        with atomic_path(path) as tmp:  # temp file + os.replace, the usual file mode
            save_file(take(self.snapshot_pieces()), str(tmp), metadata=meta)

    def load_state(self, path: str | os.PathLike) -> None:
        """Restore a snapshot written by :meth:`save_state` (:func:`memix.snapshots.restore`:
        nothing changes unless every piece accepts its entries).

        Raises :class:`~memix_cut3r.errors.CheckpointNotFoundError` (a ``FileNotFoundError``)
        for a missing file, :class:`CheckpointError` naming the file for one that is unreadable,
        of another snapshot format, or does not fit this streamer (see :meth:`restore_state`)
        or its policy."""
        from memix.errors import InputError
        from memix.snapshots import restore
        from safetensors.torch import load_file

        path = Path(path)
        if not path.is_file():
            raise CheckpointNotFoundError(f"{path}: no such stream snapshot file")
        try:
            tensors = load_file(str(path))
        except Exception as e:
            raise CheckpointError(f"{path}: not a readable stream snapshot: {e}") from None
        try:
            restore(self.snapshot_pieces(), tensors, path)
        except InputError as e:
            raise CheckpointError(str(e)) from None

    def close(self) -> None:
        """Detach the policy (if any); the model is left exactly as it was."""
        if self.handle is not None:
            self.handle.detach()
            self.handle = None

    def __enter__(self) -> Cut3rStreamer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
