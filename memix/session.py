"""The update engine: :class:`UpdateSession` implements :class:`memix.adapter.UpdateEngine`.

Per frame the adapter calls ``begin_frame`` → (``attention`` per layer) → (``layer`` per layer)
→ ``commit``; the session turns the policy's components into the write gate ``G = M ⊙ β`` and
applies ``S_t = G ⊙ Ŝ_t + (1 − G) ⊙ S_{t−1}`` (:func:`memix.rule.blend`; G = 0 tokens are copied
bit-exactly from the previous state).

Where the blend sits is the writer's decision (:class:`memix.protocols.Writer`): at every
layer seam the session asks ``writer.layer_blend`` and at the commit ``writer.commit_blend``
for the pair ``(previous, candidate)`` to blend, computes G for that pair and blends; ``None``
passes the model's tensor through. The built-in ``single`` writer blends only at the commit (on
the candidate the adapter passes, CUT3R: after the final state norm, against S_{t−1});
``per_layer`` blends each layer's output with its input (for the last layer the output after the
final state norm) and passes the commit through (:mod:`memix.builtins.writers`).

The session calls only members its components' protocols declare (:mod:`memix.protocols`); it
checks explicitly given components against them when built.

Stream control (``reset``, ``override_next_frame``, diagnostics) and the session's snapshot
(``snapshot_state`` / ``restore_state``, its ``session`` namespace of :mod:`memix.snapshots`)
are the :class:`~memix.session_state.SessionState` half, in :mod:`memix.session_state`.

Attention statistics are reduced on the fly, one layer at a time (:mod:`memix.reductions`):
nothing larger than one layer's q and k is ever touched, and nothing at all is computed when no
component needs it (``needs_attention`` is False and adapters capture nothing).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import torch
from torch import Tensor

from memix import prefix_read, rule
from memix.context import AttentionStats, FrameState, LazyTensor, UpdateContext
from memix.contract import check_component
from memix.errors import PolicyError
from memix.protocols import WriteFrame
from memix.records import Diagnostics, StepRecord
from memix.reductions import AttentionAccumulator, statistics_needed
from memix.session_state import SessionState
from memix.slots import SlotRules, StateSlot

if TYPE_CHECKING:
    from memix.adapter import FrameTokens, StateSpec
    from memix.policy import Components

__all__ = ["Diagnostics", "StepRecord", "UpdateSession"]  # records re-exported for convenience


class UpdateSession(SessionState):
    """The :class:`~memix.adapter.UpdateEngine` for one policy on one backbone instance.

    Args:
        policy: a :class:`memix.policy.UpdatePolicy` (reads ``first_frame`` and ``seed``); may
            be None when ``components`` is given (then ``first_frame="full"``, ``seed=0``).
        spec: the backbone's :class:`~memix.adapter.StateSpec`.
        components: a :class:`memix.policy.Components` (each checked against its protocol);
            built from ``policy`` with :func:`memix.policy.build_components` when None.
        registries: registries for building components (default: the process-wide ones).
        record: keep per-frame masks and gates in :attr:`diagnostics`.
        first_frame: override the policy's first-frame rule (``"full"`` or ``"masked"``).
        seed: override the policy's generator seed.
        slots: the backbone's state slots (adapter API v2, :mod:`memix.slots`; default: the
            token state alone); the policy's ``slots`` rules are checked against them.

    Attributes:
        needs_attention: True iff a component that will run needs cross-attention statistics.
        needs_layers: True iff the writer blends inside the state decoder (layer seams needed).
        writer: the policy's :class:`~memix.protocols.Writer`.
        last_step: the :class:`StepRecord` of the last committed frame (None before any).
    """

    def __init__(
        self,
        policy: Any,
        spec: StateSpec,
        components: Components | None = None,
        registries: Any = None,
        record: bool = False,
        *,
        first_frame: Literal["full", "masked"] | None = None,
        seed: int | None = None,
        slots: Sequence[StateSlot] | None = None,
    ) -> None:
        if components is None:
            if policy is None:
                raise ValueError("UpdateSession needs a policy or explicit components")
            from memix.policy import build_components

            if registries is None:
                from memix.registry import get_registries

                registries = get_registries()
            components = build_components(policy, spec, registries)  # checks the protocols
        else:
            for kind in ("score", "partition", "selector", "gate", "writer"):
                check_component(kind, getattr(components, kind), num_tokens=spec.num_tokens)
        self.policy = policy
        self.spec = spec
        self.components = components
        self.score = components.score
        self.partition = components.partition
        self.selector = components.selector
        self.gate = components.gate
        self.record = record
        policy_first = None if policy is None else policy.first_frame
        self.first_frame_rule: str = first_frame or policy_first or "full"
        if self.first_frame_rule not in ("full", "masked"):
            raise ValueError(
                f"first_frame must be 'full' or 'masked', got {self.first_frame_rule!r}"
            )
        policy_seed = 0 if policy is None else policy.seed
        self.seed = int(seed if seed is not None else policy_seed or 0)
        self.writer = components.writer
        self.needs_layers: bool = bool(self.writer.layer_seams)
        self._patch_of_token: Tensor = self.partition.patch_of_token.to(torch.long)
        self._num_patches = int(self.partition.num_patches)
        self._identity_partition = rule.is_identity_partition(
            self._patch_of_token.cpu(), self._num_patches
        )
        self._pot_cache: dict[torch.device, Tensor] = {}
        self._scratch: Tensor | None = None
        if self._patch_of_token.shape != (spec.num_tokens,):
            raise ValueError(
                f"partition.patch_of_token has shape {tuple(self._patch_of_token.shape)}, "
                f"expected ({spec.num_tokens},)"
            )
        self._score_stats = (
            statistics_needed(self.score) if self.selector.needs_scores else frozenset()
        )
        if self.needs_layers and self.selector.needs_scores and self.score.needs_decoded_tokens:
            raise PolicyError(
                f"score {type(self.score).__name__} reads the decoded image tokens Y_t, which "
                f"exist only after the whole decoder ran; the writer "
                f"{type(self.writer).__name__} decides inside the decoder, so use the score's "
                "tokens: image (X_t) with a layer writer",
                source="<policy>",
            )
        self._gate_stats = statistics_needed(self.gate)
        self._stats = self._score_stats | self._gate_stats
        self.needs_attention: bool = bool(self._stats)
        self._attention = AttentionAccumulator(
            self._stats, spec.num_tokens, keep_layers=self.needs_layers
        )
        # adapter API v2 (memix/slots.py, memix/prefix_read.py)
        self.slot_rules = SlotRules.for_policy(policy, spec, slots)
        self.prefix_read: str = prefix_read.mode_of(policy, self.score, self.selector)
        self._read_cache: tuple[FrameState, Tensor | None] | None = None
        self._generator = torch.Generator(device="cpu")
        self._frame: FrameState | None = None
        self._frame_index = 0
        self._override_mask: Tensor | None = None
        self._override_k: int | None = None
        self.last_step: StepRecord | None = None
        self._diagnostics = Diagnostics(write_counts=torch.zeros(spec.num_tokens, dtype=torch.long))
        self.device: torch.device | None = None
        self.reset()

    # ------------------------------------------------------------------ UpdateEngine
    def begin_frame(self, tokens: FrameTokens) -> None:
        """Start a frame (an unfinished previous frame is discarded)."""
        first = bool(tokens.first_frame)
        active = self.needs_attention
        if first and active:
            score_on_first = (
                bool(self._score_stats)
                and self.first_frame_rule == "masked"
                and self._override_mask is None
            )
            gate_on_first = bool(self._gate_stats) and self.gate.attention_on_first_frame
            active = score_on_first or gate_on_first
        self._frame = FrameState(
            tokens=tokens,
            first=first,
            image=LazyTensor(tokens.image_tokens, "image tokens"),
            decoded=LazyTensor(tokens.decoded_tokens, "decoded tokens"),
            encoder=LazyTensor(tokens.encoder_tokens, "encoder tokens"),
            attn_active=active,
            override_mask=self._override_mask,
            override_k=self._override_k,
        )
        self._override_mask = None
        self._override_k = None
        self._attention.start_frame()

    def _require_frame(self, what: str) -> FrameState:
        if self._frame is None:
            raise RuntimeError(
                f"UpdateSession.{what}() called outside a frame: the adapter must call "
                "begin_frame() first (once per frame, before the state decoder runs)"
            )
        return self._frame

    def attention(self, layer: int, q: Tensor, k: Tensor, scale: float) -> None:
        """Reduce one layer's state→image cross-attention logits ``scale · q kᵀ`` on the fly.

        Args:
            layer: 0-based state-decoder layer.
            q: [B, H, S, d_h] post-rotation queries; k: [B, H, K, d_h] keys (prefix keys first).
            scale: softmax scale.
        """
        fr = self._require_frame("attention")
        fr.attention_calls += 1
        fr.attention_shapes.append((tuple(q.shape), tuple(k.shape)))
        if fr.attn_active:
            self._attention.add(layer, q, k, scale)

    def _scratch_like(self, t: Tensor) -> Tensor | None:
        """A reusable state-sized temporary for the blend (None while autograd records)."""
        if torch.is_grad_enabled():
            return None
        buf = self._scratch
        if buf is None or buf.shape != t.shape or buf.dtype != t.dtype or buf.device != t.device:
            buf = self._scratch = torch.empty_like(t, memory_format=torch.contiguous_format)
        return buf

    def _context(
        self,
        fr: FrameState,
        prev: Tensor,
        cand: Tensor,
        attention: AttentionStats | None,
        layer: int | None,
    ) -> UpdateContext:
        return UpdateContext(
            prev_state=prev,
            candidate=cand,
            first_frame=fr.first,
            frame_index=self._frame_index,
            spec=self.spec,
            image_tokens=fr.image,
            decoded_tokens=fr.decoded,
            encoder_tokens=fr.encoder,
            attention=attention,
            layer=layer,
        )

    def _check_state(self, what: str, t: Tensor, like: Tensor | None = None) -> None:
        s, d = self.spec.num_tokens, self.spec.dim
        if t.dim() != 3 or t.shape[1] != s or t.shape[2] != d:
            raise ValueError(
                f"{what} must be [B, S={s}, D={d}] (from the adapter's StateSpec), got "
                f"{tuple(t.shape)}"
            )
        if like is not None and (
            t.shape != like.shape or t.dtype != like.dtype or t.device != like.device
        ):
            raise ValueError(
                f"{what} is {t.dtype} {tuple(t.shape)} on {t.device}, but the state it is "
                f"blended with is {like.dtype} {tuple(like.shape)} on {like.device}"
            )

    def _pot_on(self, device: torch.device) -> Tensor:
        pot = self._pot_cache.get(device)
        if pot is None:
            pot = self._pot_cache[device] = self._patch_of_token.to(device)
        return pot

    def _decide(self, fr: FrameState, ctx: UpdateContext) -> StepRecord:
        cand = ctx.candidate
        b, s = cand.shape[:2]
        device = cand.device
        scores: Tensor | None = None
        if fr.override_mask is not None:
            mask = fr.override_mask.to(device).expand(b, s)
        elif fr.first and self.first_frame_rule == "full":
            mask = torch.ones(b, s, dtype=torch.bool, device=device)
        else:
            p = self._num_patches
            if self.selector.needs_scores:
                scores = self.score(ctx)
                if tuple(scores.shape) != (b, s):
                    raise ValueError(
                        f"score {type(self.score).__name__} returned shape "
                        f"{tuple(scores.shape)} at {ctx.describe()}, expected [B, S] = ({b}, {s})"
                    )
                if self._identity_partition and scores.dim() == 2:
                    # one token per patch: the patch scores are the token scores (no copy;
                    # selectors only rank them)
                    patch = scores if scores.dtype == torch.float32 else scores.float()
                else:
                    patch = rule.patch_scores(
                        scores, self._pot_on(device), p, identity=self._identity_partition
                    )
            else:
                patch = torch.zeros(b, p, dtype=torch.float32, device=device)
            if fr.override_k is not None:
                patch_mask = self.selector(patch, self._generator, k=fr.override_k)
            else:
                patch_mask = self.selector(patch, self._generator)
            if patch_mask.dtype != torch.bool or tuple(patch_mask.shape) != (b, p):
                raise ValueError(
                    f"selector {type(self.selector).__name__} returned "
                    f"{patch_mask.dtype} {tuple(patch_mask.shape)} at {ctx.describe()}, "
                    f"expected a BoolTensor [B, P] = ({b}, {p})"
                )
            if self._identity_partition:
                mask = patch_mask  # one token per patch, in order: already the token mask
            else:
                mask = rule.token_mask(patch_mask, self._pot_on(device))
        beta = self.gate(ctx)
        if beta is not None and tuple(beta.shape) != (b, s):
            raise ValueError(
                f"gate {type(self.gate).__name__} returned shape {tuple(beta.shape)} at "
                f"{ctx.describe()}, expected [B, S] = ({b}, {s})"
            )
        g = rule.combine_mask_and_gate(mask, beta, cand.dtype)
        return StepRecord(
            first_frame=fr.first,
            scores=scores.detach() if scores is not None and scores.requires_grad else scores,
            mask=mask,
            gate=g.detach() if g.requires_grad else g,
            frame=self._frame_index,
            layer=ctx.layer,
        )

    def _write_frame(self, fr: FrameState) -> WriteFrame:
        return WriteFrame(
            frame_index=self._frame_index,
            first_frame=fr.first,
            num_layers=self.spec.num_layers,
            layer_blends=len(fr.layer_records),
        )

    def layer(self, layer: int, layer_input: Tensor, layer_output: Tensor) -> Tensor:
        """Per-layer write-back: the blend of the pair ``writer.layer_blend`` returns, with G
        recomputed from this layer's tensors and attention; ``layer_output`` itself when the
        writer passes (always, for a writer without ``layer_seams``)."""
        fr = self._require_frame("layer")
        if not self.needs_layers:
            return layer_output
        fr.layer_calls += 1
        pair = self.writer.layer_blend(layer, layer_input, layer_output, self._write_frame(fr))
        if pair is None:
            return layer_output
        prev, cand = pair
        self._check_state(f"layer({layer}) previous", prev)
        self._check_state(f"layer({layer}) candidate", cand, like=prev)
        stats = self._attention.per_layer.get(layer)
        ctx = self._context(fr, prev, cand, stats, layer)
        rec = self._decide(fr, ctx)
        fr.layer_records.append(rec)
        return rule.blend(prev, cand, rec.gate, self._scratch_like(prev))

    def _layers_record(self, fr: FrameState, candidate: Tensor) -> tuple[StepRecord, Tensor]:
        """The frame's record when only layer blends happened (or none at all: a full write)."""
        if not fr.layer_records:
            b, s = candidate.shape[:2]
            ones = torch.ones(b, s, dtype=torch.bool, device=candidate.device)
            rec = StepRecord(
                first_frame=fr.first,
                scores=None,
                mask=ones,
                gate=ones.to(candidate.dtype),
                frame=self._frame_index,
                layers=[],
            )
            return rec, ones
        last = fr.layer_records[-1]
        any_mask = torch.stack([r.mask for r in fr.layer_records]).any(dim=0)
        written = torch.stack([r.gate != 0 for r in fr.layer_records]).any(dim=0)
        rec = StepRecord(
            first_frame=fr.first,
            scores=last.scores,
            mask=any_mask,
            gate=last.gate,
            frame=self._frame_index,
            layers=list(fr.layer_records),
        )
        return rec, written

    def commit(self, prev_state: Tensor, candidate: Tensor) -> Tensor:
        """Frame-level write-back (the blend of the pair ``writer.commit_blend`` returns, or the
        candidate unchanged); records the frame's diagnostics and ends the frame."""
        fr = self._require_frame("commit")
        self._check_state("commit prev_state", prev_state)
        self._check_state("commit candidate", candidate, like=prev_state)
        if self.needs_layers and fr.layer_calls == 0:
            raise RuntimeError(
                f"writer {type(self.writer).__name__} blends inside the state decoder, but the "
                f"adapter called commit() without any layer() call this frame (frame "
                f"{self._frame_index}); it must install layer seams when engine.needs_layers"
            )
        pair = self.writer.commit_blend(prev_state, candidate, self._write_frame(fr))
        if pair is None:
            rec, written = self._layers_record(fr, candidate)
            out = candidate
        else:
            prev, cand = pair
            self._check_state("commit previous (from the writer)", prev, like=prev_state)
            self._check_state("commit candidate (from the writer)", cand, like=prev_state)
            ctx = self._context(fr, prev, cand, self._attention.frame_stats(), None)
            rec = self._decide(fr, ctx)
            out = rule.blend(prev, cand, rec.gate, self._scratch_like(prev))
            written = rec.gate
            if fr.layer_records:
                layer_rec, layer_written = self._layers_record(fr, candidate)
                written = layer_written | (rec.gate != 0)
                rec.layers = layer_rec.layers
        rec.layer_calls = fr.layer_calls
        rec.attention_calls = fr.attention_calls
        rec.attention_shapes = fr.attention_shapes
        self._diagnostics.add_frame(rec, written, keep=self.record)
        self.last_step = rec
        self._frame = None
        self._frame_index += 1
        return out

    # ------------------------------------------------------------------ adapter API v2
    def commit_slot(self, name: str, prev: Tensor, candidate: Tensor) -> Tensor:
        """What a v2 backbone writes into slot ``name`` this frame, after :meth:`commit`
        (``candidate`` itself under ``dense``; :class:`memix.slots.SlotRules`)."""
        return self.slot_rules.write(name, prev, candidate, self.last_step)

    def prefix_read_mask(self) -> Tensor | None:
        """BoolTensor [B, S] the prefix queries may read this frame, or None for all; once
        per frame, after :meth:`begin_frame` (:mod:`memix.prefix_read`)."""
        if self.prefix_read != "selected":
            return None
        fr = self._require_frame("prefix_read_mask")
        if self._read_cache is None or self._read_cache[0] is not fr:
            self._read_cache = (fr, prefix_read.read_mask(self, fr))
        return self._read_cache[1]
