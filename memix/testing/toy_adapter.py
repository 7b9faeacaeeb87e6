"""The hook file for :class:`~memix.testing.toy.ToyRecurrentModel` (registered backbone ``toy``).

It is also the worked example of an adapter built only from :mod:`memix.patching` seams:

* method seam on ``step``: reads ``stream.frame == 0`` to know whether the frame is a first frame;
* method seam on ``_recurrent_rollout``: ``begin_frame`` before the decoder, ``commit`` on its
  returned candidate (the heads never read the state, so committing here is the same as at the
  model's own commit, which then applies ``img_mask & update`` and ``reset`` on top);
* SDPA capture on every ``dec_blocks_state[l].cross_attn`` (only if ``engine.needs_attention``);
* layer seams (only when ``engine.needs_layers``): :func:`memix.patching.install_layer_seams`
  on ``dec_blocks_state`` and ``dec_norm_state``, so the last layer is blended after the final
  state norm.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from memix.adapter import (
    BackboneAdapter,
    FramePrediction,
    FrameTokens,
    Removable,
    StateSpec,
    UpdateEngine,
)
from memix.errors import InputError
from memix.frame_checks import check_frame_size
from memix.patching import capture_sdpa, install_layer_seams, patch_method
from memix.snapshots import count_problem, float_problem
from memix.testing.toy import CONFIGS, ToyRecurrentModel, ToyStreamState
from memix.weights_io import read_state_dict

__all__ = ["ToyAdapter", "ToyStreamer"]


class _Seat:
    """Per-install scratch space shared by the seams (nothing survives a frame)."""

    def __init__(self) -> None:
        self.first_frame: bool | None = None
        self.dec: tuple[Tensor, ...] | None = None


class ToyAdapter(BackboneAdapter):
    """Adapter for :class:`ToyRecurrentModel` (``name = "toy"``)."""

    name = "toy"

    def matches(self, model: nn.Module) -> bool:
        return isinstance(model, ToyRecurrentModel)

    def state_spec(self, model: nn.Module) -> StateSpec:
        cfg = model.config
        return StateSpec(
            num_tokens=cfg.num_state_tokens,
            dim=cfg.dec_dim,
            num_layers=cfg.dec_depth,
            grid=cfg.state_grid,
            num_prefix_keys=1,
        )

    def install(self, model: nn.Module, engine: UpdateEngine) -> Sequence[Removable]:
        seat = _Seat()
        handles: list[Any] = []
        step_sig = inspect.signature(model.step)

        def step_seam(original: Any, *args: Any, **kwargs: Any) -> Any:
            stream = step_sig.bind(*args, **kwargs).arguments["stream"]
            seat.first_frame = stream.frame == 0
            try:
                return original(*args, **kwargs)
            finally:
                seat.first_frame = None

        def rollout_seam(
            original: Any, state_feat: Tensor, current_feat: Tensor, pose_feat: Tensor
        ) -> Any:
            seat.dec = None

            def decoded() -> Tensor:
                if seat.dec is None:
                    raise RuntimeError(
                        "toy adapter: decoded tokens are only available after the decoder ran "
                        "(single writer)"
                    )
                return seat.dec[-1][:, 1:]

            first = True if seat.first_frame is None else seat.first_frame
            engine.begin_frame(
                FrameTokens(
                    first_frame=first,
                    prev_state=state_feat,
                    image_tokens=lambda: model.decoder_embed(current_feat),
                    decoded_tokens=decoded,
                    encoder_tokens=lambda: current_feat,
                )
            )
            candidate, dec = original(state_feat, current_feat, pose_feat)
            seat.dec = dec
            try:
                return engine.commit(state_feat, candidate), dec
            finally:
                seat.dec = None

        try:
            handles.append(patch_method(model, "step", step_seam))
            handles.append(patch_method(model, "_recurrent_rollout", rollout_seam))
            blocks = list(model.dec_blocks_state)
            if engine.needs_attention:
                handles.append(
                    capture_sdpa(
                        [b.cross_attn for b in blocks],
                        lambda i, q, k, scale: engine.attention(i, q, k, scale),
                    )
                )
            if engine.needs_layers:
                handles.append(install_layer_seams(engine, blocks, model.dec_norm_state))
        except Exception:
            for h in reversed(handles):
                h.remove()
            raise
        return handles

    # ---- construction and streaming ---------------------------------------------------
    def configs(self) -> Sequence[str]:
        return tuple(CONFIGS)

    def build(
        self, config: str | None = None, weights: str | None = None, **options: Any
    ) -> nn.Module:
        """A toy model (``config`` from :data:`~memix.testing.toy.CONFIGS`, default
        ``toy-tiny``); ``weights`` is a safetensors file of its ``state_dict``. Options:
        ``device`` (where to put the model, default CPU)."""
        unknown = sorted(set(options) - {"device"})
        if unknown:
            raise InputError(f"toy backbone: unknown build options {unknown}; valid: ['device']")
        name = config or "toy-tiny"
        if name not in CONFIGS:
            raise InputError(f"toy backbone: unknown config {name!r}; valid: {sorted(CONFIGS)}")
        model = ToyRecurrentModel(name)
        if weights is not None:
            model.load_state_dict(read_state_dict(weights, model, f"toy config {name!r}"))
        return model.to(options.get("device", "cpu")).eval()

    def streamer(self, model: nn.Module) -> ToyStreamer:
        return ToyStreamer(model)


class ToyStreamer:
    """:class:`memix.adapter.StreamingBackbone` over a :class:`ToyRecurrentModel` (B = 1).

    ``step`` takes an [H, W, 3] uint8 RGB image, resizes it (bilinear) to the model's input size
    and maps it to [−1, 1]. It runs under whatever grad mode the caller set and detaches the
    carried state after each frame. ``snapshot_state`` / ``restore_state`` are the ``model``
    namespace of a snapshot (:mod:`memix.snapshots`): the carried state only; the attached
    policy's state is the attachment's.
    """

    def __init__(self, model: ToyRecurrentModel) -> None:
        self.model = model
        self.stream: ToyStreamState | None = None

    def reset(self) -> None:
        """Forget the stream: the next frame is a first frame (the attachment's session is
        reset by whoever drives the stream, e.g. ``PolicyRun.reset``)."""
        self.stream = None

    def preprocess(self, image: Any) -> tuple[Tensor, np.ndarray]:
        """uint8 [H, W, 3] → ([1, 3, h, w] float32 in [−1, 1], resized uint8 [h, w, 3])."""
        arr = np.asarray(image)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3 or arr.size == 0:
            raise ValueError(
                f"toy streamer: expected uint8 [H, W, 3] with H, W ≥ 1, got {arr.dtype} {arr.shape}"
            )
        patch = self.model.config.patch  # below one patch there is only upsampling
        check_frame_size(arr.shape[0], arr.shape[1], patch, patch, "toy")
        x = torch.from_numpy(arr.copy()).permute(2, 0, 1)[None].to(torch.float32)
        h, w = self.model.config.img_size
        if tuple(x.shape[-2:]) != (h, w):
            x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)
        rgb = x[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()
        return x / 127.5 - 1.0, rgb

    def step(self, image: Any) -> FramePrediction:
        x, rgb = self.preprocess(image)
        param = next(self.model.parameters())
        x = x.to(device=param.device, dtype=param.dtype)
        if self.stream is None:
            self.stream = self.model.init_stream(1)
        preds, stream = self.model.step(x, self.stream)
        # keep no autograd history across frames (O(1) memory in stream length)
        stream.state_feat = stream.state_feat.detach()
        stream.mem = stream.mem.detach()
        stream.init_state_feat = stream.init_state_feat.detach()
        stream.init_mem = stream.init_mem.detach()
        self.stream = stream

        def np32(t: Tensor) -> np.ndarray:
            return t[0].detach().to(torch.float32).cpu().numpy()

        return FramePrediction(
            depth=np32(preds["depth"]),
            pts3d_self=np32(preds["pts3d_self"]),
            pts3d_world=np32(preds["pts3d_world"]),
            conf=np32(preds["conf"]),
            camera_pose=preds["camera_pose"][0].detach().cpu().to(torch.float64).numpy(),
            rgb=rgb,
        )

    def snapshot_state(self) -> dict[str, Tensor]:
        """The carried state as CPU tensors (``{}`` before the first frame)."""
        out: dict[str, Tensor] = {}
        if self.stream is not None:
            s = self.stream
            out.update(
                {
                    "state_feat": s.state_feat,
                    "mem": s.mem,
                    "init_state_feat": s.init_state_feat,
                    "init_mem": s.init_mem,
                    "frame": torch.tensor(s.frame, dtype=torch.int64),
                }
            )
        return {k: v.detach().cpu().clone().contiguous() for k, v in out.items()}

    def _check_snapshot(self, tensors: dict[str, Tensor]) -> None:
        """Every recurrent-state tensor must be there with this model's shape and dtype and
        finite values; ``frame`` must be an integer ≥ 0 (checked before anything changes)."""
        ref = self.model.init_stream(1)
        needed = ("state_feat", "mem", "init_state_feat", "init_mem", "frame")
        problems = [f"missing {k}" for k in needed if k not in tensors]
        for k in ("state_feat", "mem", "init_state_feat", "init_mem"):
            want = getattr(ref, k)
            if k not in tensors:
                continue
            if tuple(tensors[k].shape) != tuple(want.shape):
                problems.append(
                    f"{k}: snapshot {tuple(tensors[k].shape)} vs this model {tuple(want.shape)}"
                )
            else:
                problems.append(float_problem(k, tensors[k], want.dtype))
        if "frame" in tensors:
            problems.append(count_problem("frame", tensors["frame"], scalar=True))
        found = [p for p in problems if p]
        if found:
            raise InputError(
                "toy streamer: the snapshot does not fit this model (" + "; ".join(found) + ")"
            )

    def restore_state(self, tensors: dict[str, Tensor]) -> None:
        """Restore :meth:`snapshot_state`; an unfit snapshot is an :class:`InputError` listing
        every problem (an unknown entry, shape, dtype, NaN / inf, a bad frame counter), raised
        before anything changes."""
        device = next(self.model.parameters()).device
        extra = sorted(set(tensors) - {"state_feat", "mem", "init_state_feat", "init_mem", "frame"})
        if extra:
            raise InputError(f"toy streamer: unknown stream state entries {extra}")
        if tensors:
            self._check_snapshot(tensors)
            self.stream = ToyStreamState(
                state_feat=tensors["state_feat"].to(device).clone(),
                mem=tensors["mem"].to(device).clone(),
                init_state_feat=tensors["init_state_feat"].to(device).clone(),
                init_mem=tensors["init_mem"].to(device).clone(),
                frame=int(tensors["frame"].item()),
            )
        else:
            self.stream = None
