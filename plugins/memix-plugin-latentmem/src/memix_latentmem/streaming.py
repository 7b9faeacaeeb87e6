"""Building LatentMem models and streaming frames through them for memix tools."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from memix.adapter import FramePrediction
from memix.frame_checks import check_frame_size
from memix.weights_io import read_state_dict
from torch import nn


def build_model(config: str | None = None, weights: str | None = None, **options: Any) -> nn.Module:
    """Construct a LatentMem in eval mode.

    Args:
        config: a name from :data:`latentmem.CONFIGS` (default ``"latentmem-tiny"``).
        weights: optional path of a safetensors file holding the model's state dict.
        **options: ``device`` (where to put the model, default CPU), or fields overriding the
            named configuration (e.g. ``seed=3``).

    Raises:
        InputError: (a ``ValueError``) unknown configuration name or option, or weights that
            are missing, not safetensors, or not this configuration's state dict; the message
            names the file and lists what is valid.
    """
    import dataclasses

    from latentmem import CONFIGS, LatentMem
    from memix.errors import InputError

    name = config or "latentmem-tiny"
    if name not in CONFIGS:
        raise InputError(f"unknown latentmem config {name!r}; valid: {', '.join(CONFIGS)}")
    device = options.pop("device", "cpu")
    fields = sorted(f.name for f in dataclasses.fields(CONFIGS[name]))
    unknown = sorted(set(options) - set(fields))
    if unknown:
        raise InputError(
            f"latentmem backbone: unknown build options {unknown}; "
            f"valid: device, {', '.join(fields)}"
        )
    model = LatentMem(dataclasses.replace(CONFIGS[name], **options))
    if weights is not None:
        model.load_state_dict(read_state_dict(weights, model, f"latentmem config {name!r}"))
    return model.to(device).eval()


class LatentMemStreamer:
    """Frame-by-frame inference that carries LatentMem's memory (a ``StreamingBackbone``, B = 1).

    The model is functional, so the memory lives here: ``None`` until the first frame. ``step``
    runs under the caller's grad mode and detaches the carried memory after each frame.
    ``snapshot_state`` / ``restore_state`` are the ``model`` namespace of a snapshot
    (:mod:`memix.snapshots`): the memory only; an attached policy's state is the attachment's,
    and its session is reset by whoever drives the stream (e.g. ``PolicyRun.reset``).
    """

    def __init__(self, model: nn.Module) -> None:
        self.model = model
        self.memory: torch.Tensor | None = None

    def reset(self) -> None:
        """Forget the stream: the next frame starts from the initial latents."""
        self.memory = None

    def step(self, image: np.ndarray) -> FramePrediction:
        """Run one [H, W, 3] uint8 RGB frame; poses are camera-to-world (first camera = world)."""
        from latentmem import intrinsics, preprocess, unproject

        cfg = self.model.config
        param = next(self.model.parameters())
        shape = np.shape(image)
        if len(shape) >= 2:  # below one patch there is nothing to encode, only to upsample
            check_frame_size(shape[0], shape[1], cfg.patch_size, cfg.patch_size, "latentmem")
        x, rgb = preprocess(image, cfg)
        out, memory = self.model(x.to(device=param.device, dtype=param.dtype), self.memory)
        self.memory = memory.detach()
        depth = out.depth[0].detach().float().cpu()
        pts_self = unproject(depth, intrinsics(cfg))
        pose = out.cam_to_world[0].detach().double().cpu()
        rot, trans = pose[:3, :3].float(), pose[:3, 3].float()
        pts_world = pts_self @ rot.T + trans
        return FramePrediction(
            depth=depth.numpy(),
            pts3d_self=pts_self.numpy(),
            pts3d_world=pts_world.numpy(),
            conf=out.conf[0].detach().float().cpu().numpy(),
            camera_pose=pose.numpy(),
            rgb=rgb,
        )

    def snapshot_state(self) -> dict[str, torch.Tensor]:
        """``{"memory": [1, S, D]}`` as a CPU copy (``{}`` before the first frame)."""
        if self.memory is None:
            return {}
        return {"memory": self.memory.detach().cpu().clone().contiguous()}

    def restore_state(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`snapshot_state`; the run continues bit-identically. An unknown
        entry, or a memory of another shape or dtype or holding NaN / inf, is an
        :class:`~memix.errors.InputError` raised before anything changes."""
        from memix.errors import InputError
        from memix.snapshots import float_problem

        extra = sorted(set(tensors) - {"memory"})
        if extra:
            raise InputError(f"latentmem streamer: unknown stream state entries {extra}")
        param = next(self.model.parameters())
        memory = tensors.get("memory")
        if memory is not None:
            cfg = self.model.config
            want = (1, cfg.num_latents, cfg.width)
            problem = (
                f"memory: snapshot {tuple(memory.shape)} vs this model {want}"
                if tuple(memory.shape) != want
                else float_problem("memory", memory, param.dtype)
            )
            if problem:
                raise InputError(f"latentmem streamer: {problem}")
        self.memory = None if memory is None else memory.to(param.device).clone()
