"""Built-in gates: ``none``, ``ttt3r``, ``ttsa3r`` (docs/method.md §4).

A gate maps a :class:`~memix.context.GateContext` to a soft gate β [B, S] in [0, 1] (or None,
meaning 1 everywhere). The write gate is ``G = M ⊙ β`` with M the selector's mask. Every
built-in gate returns None (β = 1, a full write) on first frames, as TTT3R and TTSA3R do.
Gates are batch-correct: each batch item gets its own statistics (unlike the reference code,
which assumes B = 1; ``ttt3r`` reproduces that with ``batch: mean``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Literal

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from torch import Tensor

    from memix.adapter import StateSpec
    from memix.context import GateContext

__all__ = ["NoGate", "Ttsa3rGate", "Ttt3rGate"]


class EmptyParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class NoGate:
    """β = 1 everywhere (returns None)."""

    Params = EmptyParams
    needs_attention: ClassVar[bool] = False
    attention_statistics: ClassVar[frozenset[str]] = frozenset()
    attention_on_first_frame: ClassVar[bool] = True

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params

    def __call__(self, ctx: GateContext) -> Tensor | None:
        return None

    def reset(self) -> None:
        """Nothing to forget."""

    def snapshot_state(self) -> dict[str, Tensor]:
        return {}

    def restore_state(self, tensors: dict[str, Tensor]) -> None:
        _expect_keys("none", tensors, set())


def _missing_attention(name: str, ctx: GateContext) -> RuntimeError:
    return RuntimeError(
        f"{name} gate: no state→image cross-attention was reported for {ctx.describe()}; the "
        "adapter must call engine.attention() for every state-decoder layer when "
        "engine.needs_attention is True"
    )


def _expect_keys(name: str, tensors: dict[str, Tensor], allowed: set[str]) -> None:
    extra = set(tensors) - allowed
    if extra:
        raise KeyError(
            f"{name} gate: unexpected snapshot entries {sorted(extra)}; valid: {sorted(allowed)}"
        )


class Ttt3rParams(BaseModel):
    """``batch``: ``per_item`` (default) gives every batch item its own β; ``mean`` reproduces
    the official TTT3R code, which averages the logits over the batch as well (its B = 1
    assumption): one β shared by all items, ``σ(mean_b mean_{l,h,k} logits)``."""

    model_config = ConfigDict(extra="forbid", strict=True)
    batch: Literal["per_item", "mean"] = "per_item"


class Ttt3rGate:
    """TTT3R: ``β_j = σ(mean over layers × heads × (prefix + N) keys of scale·q·k)``.

    The mean runs over every reported layer (CUT3R: 12), head (16) and key (1 + N, the pose
    key included), computed per batch item; with ``batch: mean`` also over the batch items
    (the official code: every item gets the same β [S]). β = 1 (None) on first frames.
    Stateless.
    """

    Params = Ttt3rParams
    needs_attention: ClassVar[bool] = True
    attention_statistics: ClassVar[frozenset[str]] = frozenset({"logit_mean"})
    attention_on_first_frame: ClassVar[bool] = False

    def __init__(self, params: Ttt3rParams, spec: StateSpec) -> None:
        self.params = params

    def __call__(self, ctx: GateContext) -> Tensor | None:
        import torch

        if ctx.first_frame:
            return None
        mean = ctx.logit_mean
        if mean is None:
            raise _missing_attention("ttt3r", ctx)
        if self.params.batch == "mean":
            # every item holds the same number of logits, so the batch mean of the per-item
            # means is the official code's mean over (batch, layers, heads, keys)
            mean = mean.mean(dim=0, keepdim=True).expand_as(mean)
        return torch.sigmoid(mean)

    def reset(self) -> None:
        """Nothing to forget."""

    def snapshot_state(self) -> dict[str, Tensor]:
        return {}

    def restore_state(self, tensors: dict[str, Tensor]) -> None:
        _expect_keys("ttt3r", tensors, set())


class Ttsa3rGate:
    """TTSA3R: ``β = τ ⊙ σ`` (docs/method.md §4), per batch item.

    * Temporal: ``c_j = ‖Ŝ_t[j] − Ŝ_{t−1}[j]‖₂`` (Ŝ_{t−1} = the previous frame's *candidate*),
      ``τ_j = σ(c_j / mean_j c_j − 1.5)`` (no epsilon, as the reference).
    * Observation change: ``δ_i = 1 − ⟨f_t[i]/‖f_t[i]‖, f_{t−1}[i]/‖f_{t−1}[i]‖⟩`` on the raw
      encoder tokens [B, N, E] (no epsilon).
    * Attention: ``α_{j,i} = |mean over layers, heads of the logits|`` on the image keys (the
      prefix keys dropped), ``σ_j = sigmoid(max_i α_{j,i} · δ_i)``.

    Per-stream memory (reset with the stream, saved in snapshots): the previous frame's encoder
    tokens and the previous candidate (one per decision point: the frame for ``single``, each
    layer for ``per_layer``). On first frames, or when no memory exists yet, β = 1 (None) and
    the memory is (re)initialised.
    """

    Params = EmptyParams
    needs_attention: ClassVar[bool] = True
    attention_statistics: ClassVar[frozenset[str]] = frozenset({"logit_head_mean_per_key"})
    attention_on_first_frame: ClassVar[bool] = False

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params
        self.spec = spec
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (new stream)."""
        self._prev_feat: Tensor | None = None
        self._cur_feat: Tensor | None = None
        self._cur_frame: int | None = None
        self._prev_cand: dict[int, Tensor] = {}

    def _advance_feat(self, ctx: GateContext) -> None:
        if self._cur_frame != ctx.frame_index or self._cur_feat is None:
            self._prev_feat = self._cur_feat
            self._cur_feat = ctx.encoder_tokens().detach().clone()
            self._cur_frame = ctx.frame_index

    def __call__(self, ctx: GateContext) -> Tensor | None:
        import torch

        key = -1 if ctx.layer is None else ctx.layer
        self._advance_feat(ctx)
        if ctx.first_frame:
            self._prev_feat = None
        prev_cand = self._prev_cand.get(key)
        cand = ctx.candidate.detach()
        self._prev_cand[key] = cand.clone()
        prev_feat = self._prev_feat
        if ctx.first_frame or prev_cand is None or prev_feat is None:
            return None
        feat = self._cur_feat
        assert feat is not None
        prev_feat = prev_feat.to(feat.device)
        prev_cand = prev_cand.to(cand.device)
        if prev_feat.shape != feat.shape or prev_cand.shape != cand.shape:
            raise ValueError(
                f"ttsa3r gate: token shapes changed within a stream at {ctx.describe()} "
                f"(encoder tokens {tuple(prev_feat.shape)} → {tuple(feat.shape)}, state "
                f"{tuple(prev_cand.shape)} → {tuple(cand.shape)}); reset the stream first"
            )
        per_key = ctx.logit_head_mean_per_key
        if per_key is None:
            raise _missing_attention("ttsa3r", ctx)
        # temporal term
        c = torch.linalg.vector_norm(cand.float() - prev_cand.float(), dim=-1)  # [B, S]
        tau = torch.sigmoid(c / c.mean(dim=1, keepdim=True) - 1.5)
        # observation change
        f_t = feat.float()
        f_p = prev_feat.float()
        f_t = f_t / torch.linalg.vector_norm(f_t, dim=-1, keepdim=True)
        f_p = f_p / torch.linalg.vector_norm(f_p, dim=-1, keepdim=True)
        delta = 1 - (f_t * f_p).sum(dim=-1)  # [B, N]
        # spatial term
        alpha = per_key[:, :, self.spec.num_prefix_keys :].abs()  # [B, S, N]
        if alpha.shape[-1] != delta.shape[-1]:
            raise ValueError(
                f"ttsa3r gate: attention has {alpha.shape[-1]} image keys (after dropping "
                f"{self.spec.num_prefix_keys} prefix keys) but the encoder has "
                f"{delta.shape[-1]} tokens at {ctx.describe()}"
            )
        sigma = torch.sigmoid((alpha * delta[:, None, :]).amax(dim=-1))
        return tau * sigma

    def snapshot_state(self) -> dict[str, Tensor]:
        """Memory as named tensors: ``prev_feat``, ``cur_feat``, ``cur_frame``, ``cand.<key>``."""
        import torch

        out: dict[str, Tensor] = {}
        if self._prev_feat is not None:
            out["prev_feat"] = self._prev_feat
        if self._cur_feat is not None:
            out["cur_feat"] = self._cur_feat
        if self._cur_frame is not None:
            out["cur_frame"] = torch.tensor(self._cur_frame, dtype=torch.int64)
        for key, value in self._prev_cand.items():
            out[f"cand.{key}"] = value
        return out

    def restore_state(self, tensors: dict[str, Tensor]) -> None:
        """Restore :meth:`snapshot_state` (missing entries mean "no memory"). An unknown entry is
        a ``KeyError``; a ``cand.`` key that is no layer index, a ``cur_frame`` that is no
        integer ≥ 0 or non-floating features an :class:`~memix.errors.InputError`."""
        from memix.errors import InputError
        from memix.snapshots import count_problem

        allowed = {"prev_feat", "cur_feat", "cur_frame"}
        bad = {k for k in tensors if k not in allowed and not k.startswith("cand.")}
        _expect_keys("ttsa3r", {k: tensors[k] for k in bad}, set())
        problems = [
            f"{k} is not cand.<layer> (an integer layer index, or -1 for the frame)"
            for k in tensors
            if k.startswith("cand.") and not k[5:].removeprefix("-").isdecimal()
        ]
        if "cur_frame" in tensors:
            problems.append(count_problem("cur_frame", tensors["cur_frame"], scalar=True))
        problems += [
            f"{k} is {str(v.dtype).removeprefix('torch.')}; expected floating-point features"
            for k, v in tensors.items()
            if k != "cur_frame" and not v.is_floating_point()
        ]
        found = [p for p in problems if p]
        if found:
            raise InputError("ttsa3r gate: unfit snapshot entries: " + "; ".join(found))
        self.reset()
        self._prev_feat = tensors.get("prev_feat")
        self._cur_feat = tensors.get("cur_feat")
        if "cur_frame" in tensors:
            self._cur_frame = int(tensors["cur_frame"].item())
        for name, value in tensors.items():
            if name.startswith("cand."):
                self._prev_cand[int(name[5:])] = value
