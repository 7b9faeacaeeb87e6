"""The hook file: the only place memix meets CUT3R.

:class:`Cut3rAdapter` attaches a memix :class:`~memix.adapter.UpdateEngine` to a CUT3R model
instance — our :class:`~memix_cut3r.model.Cut3rModel` or the official ``ARCroco3DStereo``
(CUT3R/CUT3R code, and its TTT3R / TTSA3R / MeMix forks) — without editing its class or
source. Seams, all on the instance and all removable:

* **step seam** on ``_recurrent_rollout`` (the method producing the candidate state Ŝ_t from
  S_{t−1}, the image tokens and the pose query): ``engine.begin_frame`` before the decoder,
  ``engine.commit(S_{t−1}, Ŝ_t)`` after it; the model then applies its own
  ``img_mask & update`` and ``reset`` to what the engine returned.
* **stream seam** on ``_init_state`` (called once when a stream starts): the next frame is a
  first frame and the engine's per-stream memory is reset.
* **attention capture** (only if ``engine.needs_attention``): every
  ``scaled_dot_product_attention`` call inside ``dec_blocks_state[i].cross_attn`` reports its
  post-RoPE q [B, H, S, d_h], k [B, H, 1+N, d_h] (pose key first) and scale.
* **layer seams** (only if ``engine.needs_layers``, i.e. the writer blends inside the
  decoder): :func:`memix.patching.install_layer_seams` on ``dec_blocks_state`` — each layer's
  output goes through ``engine.layer`` with its input; for the last layer the output of
  ``dec_norm_state`` (the candidate) does, against the last layer's input.

First frames: frame 0 of a stream, and (``reset_starts_stream=True``, the TTT3R/TTSA3R rule)
the frame after a frame whose ``reset`` flag was set. MeMix's code ignores resets in its
gates: use ``Cut3rAdapter(reset_starts_stream=False)`` to reproduce it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from memix.adapter import BackboneAdapter, FrameTokens, Removable, StateSpec, UpdateEngine
from memix.slots import StateSlot, token_state_slot
from torch import nn

_MODEL_CLASSES = ("Cut3rModel", "ARCroco3DStereo")


class _StreamClock:
    """Per-attachment stream bookkeeping used to flag first frames: ``pending_first`` (the
    next frame starts a stream: set by the ``_init_state`` seam) and ``prev_reset`` (the last
    frame carried the official ``reset`` flag). It is the ``adapter`` namespace of a snapshot
    (:class:`memix.snapshots.Snapshottable`, through the attachment's seams), never keyed by
    the model."""

    KEYS = ("pending_first", "prev_reset")

    def __init__(self) -> None:
        self.pending_first = True
        self.prev_reset = False

    def snapshot_state(self) -> dict[str, torch.Tensor]:
        return {
            "pending_first": torch.tensor(self.pending_first),
            "prev_reset": torch.tensor(self.prev_reset),
        }

    def restore_state(self, tensors: dict[str, torch.Tensor]) -> None:
        """Both flags as bool scalars; anything else is an :class:`~memix.errors.InputError`
        (a missing one a ``KeyError``) before either changes."""
        from memix.errors import InputError
        from memix.snapshots import bool_problem

        missing = [k for k in self.KEYS if k not in tensors]
        if missing:
            raise KeyError(f"the CUT3R stream clock lacks {', '.join(missing)}")
        found = [p for p in (bool_problem(k, tensors[k]) for k in self.KEYS) if p]
        if found:
            raise InputError("CUT3R stream clock: " + "; ".join(found))
        self.pending_first = bool(tensors["pending_first"].item())
        self.prev_reset = bool(tensors["prev_reset"].item())


class _ClockSeam:
    """Owns the stream clock of one attachment; its snapshot travels with the attachment
    (:meth:`memix.attach.AttachHandle.snapshot_pieces`, namespace ``adapter``)."""

    def __init__(self, clock: _StreamClock) -> None:
        self.clock = clock

    def snapshot_state(self) -> dict[str, torch.Tensor]:
        return self.clock.snapshot_state()

    def restore_state(self, tensors: dict[str, torch.Tensor]) -> None:
        self.clock.restore_state(tensors)

    def remove(self) -> None:
        pass  # the clock lives in the seam closures; nothing global to undo


def _state_layout(model: nn.Module) -> tuple[int, str]:
    cfg = getattr(model, "config", None)
    size = getattr(model, "state_size", None) or getattr(cfg, "state_size", None)
    pe = getattr(model, "state_pe", None) or getattr(cfg, "state_pe", "2d")
    if size is None:
        size = model.register_tokens.num_embeddings
    return int(size), str(pe)


def _install_v2_seams(model: nn.Module, engine: UpdateEngine, prefix: int) -> list[Removable]:
    """The adapter API v2 seams (:mod:`memix_cut3r.adapter_v2`): the pose memory slot (a model
    with a pose retriever) and the prefix read (``engine.prefix_read == "selected"``)."""
    from .adapter_v2 import install_pose_memory_seam, install_prefix_read_seam

    out: list[Removable] = []
    if hasattr(model, "pose_retriever"):
        out.append(install_pose_memory_seam(model, engine))
    if engine.prefix_read == "selected":
        if not prefix:
            raise TypeError("prefix_read: selected needs a model with a pose token")
        out.append(install_prefix_read_seam(list(model.dec_blocks), engine, prefix))
    return out


class Cut3rAdapter(BackboneAdapter):
    """memix hook file for CUT3R (adapter API v2: slots ``state`` and ``pose_memory``).

    Args:
        reset_starts_stream: treat the frame after a ``reset`` as a first frame
            (TTT3R / TTSA3R behaviour; default). False reproduces the MeMix code.
    """

    name = "cut3r"
    api_version = 2

    def __init__(self, reset_starts_stream: bool = True) -> None:
        self.reset_starts_stream = bool(reset_starts_stream)

    # ------------------------------------------------------------------ identification
    def matches(self, model: nn.Module) -> bool:
        return (
            type(model).__name__ in _MODEL_CLASSES
            and hasattr(model, "dec_blocks_state")
            and hasattr(model, "_recurrent_rollout")
            and hasattr(model, "_init_state")
        )

    def state_spec(self, model: nn.Module) -> StateSpec:
        size, pe = _state_layout(model)
        grid = None
        if pe == "2d":
            w = int(size**0.5)
            w = w + 1 if w % 2 == 1 else w
            grid = (math.ceil(size / w), w)
        return StateSpec(
            num_tokens=size,
            dim=int(model.decoder_embed_state.out_features),
            num_layers=len(model.dec_blocks_state),
            grid=grid,
            num_prefix_keys=1 if hasattr(model, "pose_token") else 0,
        )

    def state_slots(self, model: nn.Module) -> Sequence[StateSlot]:
        """``state`` (S, D) and, with a pose head, ``pose_memory`` (M, 2D) (adapter_v2)."""
        from .adapter_v2 import pose_memory_slot

        state = token_state_slot(self.state_spec(model))
        mem = pose_memory_slot(model)
        return (state,) if mem is None else (state, mem)

    # ------------------------------------------------------------------ seams
    def install(self, model: nn.Module, engine: UpdateEngine) -> Sequence[Removable]:
        from memix.patching import capture_sdpa, install_layer_seams, patch_method

        if not self.matches(model):
            raise TypeError(f"Cut3rAdapter cannot attach to a {type(model).__name__}")
        spec = self.state_spec(model)
        prefix = spec.num_prefix_keys
        clock = _StreamClock()
        reset_starts = self.reset_starts_stream
        removables: list[Removable] = [_ClockSeam(clock)]

        def init_state_seam(original: Any, *args: Any, **kwargs: Any) -> Any:
            clock.pending_first = True
            clock.prev_reset = False
            engine.reset()
            return original(*args, **kwargs)

        def rollout_seam(
            original: Any,
            state_feat: torch.Tensor,
            state_pos: torch.Tensor,
            current_feat: torch.Tensor,
            *args: Any,
            **kwargs: Any,
        ) -> Any:
            first = clock.pending_first or (reset_starts and clock.prev_reset)
            clock.pending_first = False
            box: dict[str, Any] = {}

            def decoded() -> torch.Tensor:
                if "dec" not in box:
                    raise RuntimeError("decoded tokens are only available once the decoder ran")
                return box["dec"][-1][:, prefix:]

            engine.begin_frame(
                FrameTokens(
                    first_frame=first,
                    prev_state=state_feat,
                    image_tokens=lambda: model.decoder_embed(current_feat),
                    decoded_tokens=decoded,
                    encoder_tokens=lambda: current_feat,
                )
            )
            result = original(state_feat, state_pos, current_feat, *args, **kwargs)
            candidate, dec, rest = result[0], result[1], tuple(result[2:])
            box["dec"] = dec
            new_state = engine.commit(state_feat, candidate)
            # positional order after current_feat: current_pos, pose_feat, pose_pos,
            # init_state_feat, img_mask, reset_mask, update
            reset_mask = kwargs.get("reset_mask", args[5] if len(args) > 5 else None)
            clock.prev_reset = reset_mask is not None and bool(torch.as_tensor(reset_mask).any())
            return (new_state, dec, *rest)

        try:
            removables.append(patch_method(model, "_init_state", init_state_seam))
            removables.append(patch_method(model, "_recurrent_rollout", rollout_seam))
            blocks = list(model.dec_blocks_state)
            if engine.needs_attention:
                removables.append(
                    capture_sdpa(
                        [b.cross_attn for b in blocks],
                        lambda i, q, k, scale: engine.attention(i, q, k, scale),
                    )
                )
            if engine.needs_layers:
                removables.append(install_layer_seams(engine, blocks, model.dec_norm_state))
            removables.extend(_install_v2_seams(model, engine, prefix))
        except Exception:
            for r in reversed(removables):
                r.remove()
            raise
        return removables

    # ------------------------------------------------------------------ construction
    def configs(self) -> Sequence[str]:
        from .model.config import NAMED_CONFIGS

        return tuple(NAMED_CONFIGS)

    default_weights = "cut3r-synth-tiny"

    def named_weights(self) -> dict[str, str]:
        """The shipped weights: ``cut3r-synth-tiny`` (:mod:`memix_cut3r.named_weights`)."""
        from .named_weights import NAMED_WEIGHTS, shipped_weights

        return {name: str(shipped_weights(name)) for name in NAMED_WEIGHTS}

    def build(
        self, config: str | None = None, weights: str | None = None, **options: Any
    ) -> nn.Module:
        """Build a :class:`Cut3rModel` (eval mode).

        Args:
            config: a name from :meth:`configs`; default ``cut3r-512-dpt`` (or the config
                stored in ``weights``' metadata).
            weights: a ``.safetensors`` file written by ``memix cut3r convert`` (memory-mapped,
                strict: missing / unexpected / mis-shaped tensors are listed in the error), or
                a shipped name (``cut3r-synth-tiny``, its configuration implied).
                None → random weights (seeded by ``options['seed']``, default 0).
            options: ``encoder_rope_dtype``, ``pose_query_after_reset``, ``state_write_rule``,
                ``seed``, ``device``.
        """
        from .loading import build_model

        return build_model(config, weights, **options)

    def streamer(self, model: nn.Module, policy: Any = None, **options: Any) -> Any:
        """A :class:`~memix_cut3r.streaming.Cut3rStreamer` (frames one at a time).

        ``policy``: None (plain CUT3R, nothing attached) or anything :func:`memix.attach`
        accepts; ``options`` go to the streamer (``size``, ``crop``, ``device``).
        """
        from .streaming import Cut3rStreamer

        return Cut3rStreamer(model, policy=policy, adapter=self, **options)
