"""State slots (adapter API v2): a backbone's recurrent memories beyond the token state.

A v1 backbone has one state, the token state its :class:`~memix.adapter.StateSpec`
describes. A v2 backbone may declare more **slots** with
:meth:`~memix.adapter.BackboneAdapter.state_slots` (CUT3R: ``pose_memory``, the pose
retriever's local memory). The first slot is always the token state; the policy's score,
partition, selector and gate decide how it is written. Every other slot is written by one
per-slot **rule**, named in the policy (``slots: {pose_memory: with_state}``):

* ``dense`` (default: what the backbone does without memix): the slot takes the backbone's
  new value; the backbone still applies its own masks (CUT3R: ``img_mask & update``);
* ``frozen``: the slot keeps its previous value, bit for bit, on every frame;
* ``with_state``: a batch item's slot is written (densely) on a frame only if the token
  state's write gate G is non-zero somewhere for that item on that frame, else kept bit for
  bit. With a k-selector at k ≤ 0 (or the ``none`` selector) nothing is ever written, so the
  slot freezes with the state: MeMix's k ≤ 0 behaviour (its zeroed update mask freezes the
  pose memory too).

The adapter calls :meth:`SlotRules.write` (through ``engine.commit_slot``) at each slot's write
point, after the frame's ``engine.commit``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from memix.errors import PolicyError

if TYPE_CHECKING:
    from torch import Tensor

    from memix.adapter_types import StateSpec
    from memix.records import StepRecord

SlotRule = Literal["dense", "frozen", "with_state"]
SLOT_RULES: tuple[str, ...] = ("dense", "frozen", "with_state")
TOKEN_STATE_SLOT = "state"
"""Name of the token state in the slots of a v1 adapter (and in the default v2 declaration)."""


@dataclass(frozen=True)
class StateSlot:
    """One recurrent memory of a backbone.

    Attributes:
        name: the name a policy uses (``slots: {<name>: <rule>}``); lower-case identifier.
        shape: the shape of one batch item's slot (the token state: ``(S, D)``; CUT3R's pose
            memory: ``(M, 2D)`` = ``(256, 1536)`` in the release).
        written_at: where the backbone writes it, for people and error messages (CUT3R:
            ``"pose_retriever.update_mem, after the state commit"``).
    """

    name: str
    shape: tuple[int, ...]
    written_at: str


def token_state_slot(spec: StateSpec) -> StateSlot:
    """The slot of the token state ``spec`` describes, as a v1 adapter implies it."""
    return StateSlot(TOKEN_STATE_SLOT, (spec.num_tokens, spec.dim), "engine.commit")


def check_slots(slots: Sequence[StateSlot], spec: StateSpec, adapter: str) -> tuple[StateSlot, ...]:
    """Validate an adapter's declaration: first the token state ``(S, D)``, unique names."""
    slots = tuple(slots)
    if not slots or not all(isinstance(s, StateSlot) for s in slots):
        raise TypeError(f"adapter {adapter!r}: state_slots() must return StateSlot objects")
    first = slots[0]
    if tuple(first.shape) != (spec.num_tokens, spec.dim):
        raise ValueError(
            f"adapter {adapter!r}: the first state slot ({first.name!r}, shape "
            f"{tuple(first.shape)}) must be the token state of shape (S, D) = "
            f"({spec.num_tokens}, {spec.dim}) from state_spec()"
        )
    names = [s.name for s in slots]
    if len(set(names)) != len(names):
        raise ValueError(f"adapter {adapter!r}: state slot names repeat: {names}")
    return slots


class SlotRules:
    """The policy's per-slot rules for one backbone's slots (the engine side of v2).

    Args:
        rules: the policy's ``slots`` mapping (slot name → rule).
        slots: the backbone's declared slots (token state first).

    Raises:
        PolicyError: a rule for a slot the backbone does not declare, or for the token state.
    """

    def __init__(self, rules: Mapping[str, str], slots: Sequence[StateSlot]) -> None:
        self.slots = tuple(slots)
        names = [s.name for s in self.slots]
        extra = names[1:]
        for name, rule in rules.items():
            if self.slots and name == names[0]:
                raise PolicyError(
                    f"<policy>: slots.{name}: the token state is written by the policy's "
                    "score, partition, selector and gate, not by a slot rule; rules apply to "
                    f"the other slots: {extra or 'this backbone declares none'}",
                    source="<policy>",
                )
            if name not in extra:
                raise PolicyError(
                    f"<policy>: slots.{name}: this backbone declares no such state slot; "
                    f"its slots beyond the token state: {extra or 'none'}",
                    source="<policy>",
                )
            if rule not in SLOT_RULES:  # the policy model already refuses it; API callers
                raise PolicyError(
                    f"<policy>: slots.{name}: unknown rule {rule!r}; valid: {list(SLOT_RULES)}",
                    source="<policy>",
                )
        self.rules: dict[str, str] = {n: str(rules.get(n, "dense")) for n in extra}

    @classmethod
    def for_policy(
        cls, policy: object, spec: StateSpec, slots: Sequence[StateSlot] | None
    ) -> SlotRules:
        """The rules of ``policy.slots`` (none when absent) for ``slots`` (default: the token
        state of ``spec`` alone, as for a v1 adapter)."""
        rules = (None if policy is None else policy.slots) or {}
        return cls(rules, slots or (token_state_slot(spec),))

    def rule(self, name: str) -> str:
        """The rule of slot ``name`` (``dense`` for a slot the policy does not name)."""
        return self.rules.get(name, "dense")

    def write(self, name: str, prev: Tensor, candidate: Tensor, step: StepRecord | None) -> Tensor:
        """The value the backbone writes into slot ``name`` this frame ([B, ...] like
        ``candidate``): ``candidate`` itself (``dense``), or, per batch item, ``candidate``
        or ``prev`` bit for bit. ``step`` is the frame's committed token-state record."""
        import torch

        rule = self.rule(name)
        if rule == "dense":
            return candidate
        b = candidate.shape[0]
        if rule == "frozen" or step is None:
            keep_new = torch.zeros(b, dtype=torch.bool, device=candidate.device)
        else:
            keep_new = written_items(step).to(candidate.device)
            if keep_new.shape[0] != b:
                keep_new = keep_new.expand(b)
        if prev.shape != candidate.shape:
            prev = prev.expand_as(candidate)
        where = keep_new.view(b, *([1] * (candidate.dim() - 1)))
        return torch.where(where, candidate, prev)


def written_items(step: StepRecord) -> Tensor:
    """[B] bool: batch items whose token state was written anywhere this frame (G ≠ 0 in
    any token; under ``per_layer`` in any layer)."""
    import torch

    records = step.layers or [step]
    written = torch.stack([(r.gate != 0).flatten(1).any(dim=1) for r in records])
    return written.any(dim=0)
