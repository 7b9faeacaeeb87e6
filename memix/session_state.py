"""The per-stream state of an :class:`~memix.session.UpdateSession`: stream control (reset,
the one-frame override of RL environments, diagnostics) and its snapshot.

:class:`SessionState` is the half of the session that outlives a frame; the session's
engine half (``begin_frame`` → ``attention`` → ``layer`` → ``commit``) lives in
:mod:`memix.session`. The session's snapshot is its ``session`` namespace of the one layout of
:mod:`memix.snapshots` (:meth:`SessionState.snapshot_state` / :meth:`SessionState.restore_state`,
the :class:`memix.snapshots.Snapshottable` pair): ``frame_index``, ``generator`` (the CPU
generator state: every random choice of a component comes from it), ``write_counts``,
``diagnostic_frames`` and ``gate.<name>`` (the gate's memory, its own ``snapshot_state()``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from memix.errors import InputError
from memix.records import Diagnostics
from memix.snapshots import count_problem, non_finite_keys

if TYPE_CHECKING:
    from memix.adapter import StateSpec
    from memix.protocols import Gate, Selector
    from memix.records import StepRecord

__all__ = ["SessionState", "snapshot_problems"]


class SessionState:
    """Stream control and snapshots of an update session (a base of
    :class:`~memix.session.UpdateSession`, which sets every attribute below in its
    ``__init__``).

    Attributes:
        device: where :meth:`restore_state` puts gate memory (``memix.attach`` sets the
            model's device; None keeps the snapshot's, the CPU).
    """

    spec: StateSpec
    seed: int
    gate: Gate
    selector: Selector
    last_step: StepRecord | None
    device: torch.device | None
    _generator: torch.Generator
    _frame: Any
    _frame_index: int
    _override_mask: Tensor | None
    _override_k: int | None
    _diagnostics: Diagnostics

    def reset(self) -> None:
        """New stream: forget gate memory, frame counter, pending override; reseed the generator.

        Diagnostics are kept (see :meth:`reset_diagnostics`)."""
        self._generator.manual_seed(self.seed)
        self._frame_index = 0
        self._frame = None
        self._override_mask = None
        self._override_k = None
        self.last_step = None
        self.gate.reset()

    def reset_diagnostics(self) -> None:
        """Zero the write counts and drop recorded masks/gates."""
        self._diagnostics = Diagnostics(
            write_counts=torch.zeros(self.spec.num_tokens, dtype=torch.long)
        )

    @property
    def diagnostics(self) -> Diagnostics:
        """Write counts (on the CPU) and, with ``record=True``, per-frame masks and gates."""
        d = self._diagnostics
        d.write_counts = d.write_counts.cpu()
        return d

    @property
    def frame_index(self) -> int:
        """Frames committed since the last reset."""
        return self._frame_index

    def override_next_frame(self, mask: Tensor | None = None, k: int | None = None) -> None:
        """Decide the next frame's mask from outside (RL environments).

        Args:
            mask: BoolTensor [S] or [B, S] of tokens to write (True = write); replaces the
                score/partition/selector and the first-frame rule for that frame. The gate still
                multiplies in.
            k: a patch count replacing the selector's k for that frame (k-selectors only).

        Applies to every decision of the next frame (each layer for ``per_layer``), then lapses.
        """
        if mask is not None and k is not None:
            raise ValueError("override_next_frame: give either mask or k, not both")
        if mask is not None and (
            mask.dtype != torch.bool or mask.shape[-1] != self.spec.num_tokens or mask.dim() > 2
        ):
            raise ValueError(
                f"override mask must be a BoolTensor [S] or [B, S] with S = "
                f"{self.spec.num_tokens}, got dtype {mask.dtype} shape {tuple(mask.shape)}"
            )
        if k is not None and not self.selector.supports_k:
            raise ValueError(
                f"override_next_frame(k=...) needs a k-selector (bottom_k, top_k, random_k); "
                f"this policy's selector is {type(self.selector).__name__}"
            )
        if k is not None and (isinstance(k, bool) or not isinstance(k, int)):
            raise TypeError(f"override k must be an int, got {k!r}")
        self._override_mask = mask
        self._override_k = k

    def snapshot_state(self) -> dict[str, Tensor]:
        """Per-stream policy state as named CPU tensors (safetensors-ready).

        Keys: ``frame_index``, ``generator`` (CPU generator state), ``write_counts``,
        ``diagnostic_frames``, and ``gate.<name>`` for the gate's memory. Restoring them with
        :meth:`restore_state` continues the run bit-identically (recorded masks/gates and
        a pending :meth:`override_next_frame` are not included)."""
        out: dict[str, Tensor] = {
            "frame_index": torch.tensor(self._frame_index, dtype=torch.int64),
            "generator": self._generator.get_state().clone(),
            "write_counts": self._diagnostics.write_counts.detach().cpu().clone(),
            "diagnostic_frames": torch.tensor(self._diagnostics.frames, dtype=torch.int64),
        }
        for name, value in self.gate.snapshot_state().items():
            out[f"gate.{name}"] = value.detach().cpu().clone().contiguous()
        return out

    def restore_state(self, tensors: dict[str, Tensor]) -> None:
        """Restore :meth:`snapshot_state`; gate memory goes to :attr:`device` (when set).

        Everything is checked before anything changes: a missing or unknown entry is a
        ``KeyError``; a ``write_counts`` of another length, a count or frame index that is
        not an integer ≥ 0, a generator state that is not a valid one, or gate memory
        holding NaN / inf is an :class:`~memix.errors.InputError` (a ``ValueError``) naming
        the entry and what is valid."""
        required = {"frame_index", "generator", "write_counts", "diagnostic_frames"}
        missing = required - set(tensors)
        if missing:
            raise KeyError(
                f"session snapshot lacks {sorted(missing)}; expected the keys of "
                "UpdateSession.snapshot_state()"
            )
        extra = {k for k in tensors if k not in required and not k.startswith("gate.")}
        if extra:
            raise KeyError(f"session snapshot has unknown entries {sorted(extra)}")
        found = snapshot_problems(tensors, self.spec.num_tokens, self._generator)
        if found:
            raise InputError("session snapshot: " + "; ".join(found))
        gate_state = {
            k[len("gate.") :]: (v.clone() if self.device is None else v.to(self.device).clone())
            for k, v in tensors.items()
            if k.startswith("gate.")
        }
        self.gate.restore_state(gate_state)  # the gate checks its entries first, too
        counts = tensors["write_counts"]
        self._frame = None
        self._override_mask = None
        self._override_k = None
        self._frame_index = int(tensors["frame_index"].item())
        self._generator.set_state(tensors["generator"].cpu().clone())  # checked: cannot fail
        self._diagnostics = Diagnostics(
            write_counts=counts.to(torch.long).clone(),
            frames=int(tensors["diagnostic_frames"].item()),
        )


def snapshot_problems(
    tensors: Mapping[str, Tensor], num_tokens: int, generator: torch.Generator
) -> list[str]:
    """What is unfit in an :meth:`SessionState.snapshot_state` snapshot (its keys already
    checked) for a state of ``num_tokens`` tokens and a CPU ``generator`` like the live one;
    empty when it can be restored."""
    problems = [
        count_problem(k, tensors[k], scalar=True) for k in ("frame_index", "diagnostic_frames")
    ]
    counts = tensors["write_counts"]
    if counts.shape != (num_tokens,):
        problems.append(
            f"write_counts has shape {tuple(counts.shape)}, expected "
            f"({num_tokens},): the snapshot is from another backbone size"
        )
    else:
        problems.append(count_problem("write_counts", counts, scalar=False))
    gen, want = tensors["generator"], generator.get_state()
    if gen.dtype != torch.uint8 or gen.shape != want.shape:
        problems.append(
            f"generator is {str(gen.dtype).removeprefix('torch.')} {tuple(gen.shape)}; "
            f"expected the CPU generator state, uint8 {tuple(want.shape)}"
        )
    else:
        try:
            torch.Generator(device="cpu").set_state(gen.cpu())
        except RuntimeError as e:
            problems.append(f"generator is not a valid CPU generator state ({e})")
    gate = {k: v for k, v in tensors.items() if k.startswith("gate.")}
    problems += [f"{k} holds NaN or inf values" for k in non_finite_keys(gate)]
    return [p for p in problems if p]
