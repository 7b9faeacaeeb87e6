"""What a built policy is: :class:`Components` (one instance per kind, each implementing its
protocol) and the range checks of a selector's patch count and anchor against the partition
the policy builds for a backbone (:func:`memix.policy.build_components` calls them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from memix.contract import check_component
from memix.errors import PolicyError

if TYPE_CHECKING:
    from memix.protocols import Gate, Partition, Score, Selector, Writer

__all__ = ["Components", "check_selector_range"]


@dataclass
class Components:
    """The instantiated components of a policy for one :class:`StateSpec`, each implementing
    its kind's protocol (:mod:`memix.protocols`)."""

    score: Score
    partition: Partition
    selector: Selector
    gate: Gate
    writer: Writer

    def check(self, num_tokens: int | None = None) -> None:
        """Raise :class:`~memix.errors.ContractError` if a component misses its protocol."""
        for kind in ("score", "partition", "selector", "gate", "writer"):
            check_component(kind, getattr(self, kind), num_tokens=num_tokens)


def check_selector_range(
    partition_name: str, params: BaseModel | None, partition: Partition
) -> None:
    """Refuse a selector ``anchor`` that names no patch of ``partition`` (else every frame
    fails) and an int ``k`` (a patch count) larger than the patches the selector may write
    (the partition's, less an anchor): a larger count used to mean "write all" silently, which
    is plain CUT3R under a MeMix name. Fractions and ratios always fit. ``params``: the
    selector's validated ``Params`` (fields other than ``k`` / ``anchor`` are ignored)."""
    fields: dict[str, Any] = dict(params) if params is not None else {}
    anchor, k = fields.get("anchor"), fields.get("k")
    patches = partition.num_patches
    if isinstance(anchor, int) and anchor >= patches:
        raise PolicyError(
            f"<policy>: selector.params.anchor: anchor {anchor} is out of range: partition "
            f"{partition_name!r} gives {patches} patches on this backbone (valid anchors "
            f"0..{patches - 1})",
            source="<policy>",
        )
    if not isinstance(k, int) or isinstance(k, bool):
        return
    eligible = patches - (anchor is not None)
    if k > eligible:
        without = f", less the anchor {anchor}" if anchor is not None else ""
        raise PolicyError(
            f"<policy>: selector.params.k: k {k} is out of range: partition "
            f"{partition_name!r} gives {patches} patches on this backbone{without} "
            f"(valid int k 0..{eligible}; a fraction like 0.9 or a ratio like '708/768' "
            "scales with the patches)",
            source="<policy>",
        )
