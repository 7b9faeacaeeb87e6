"""Adapter API v2 in the core: policy fields ``slots`` / ``prefix_read``, slot rules, versions."""

from __future__ import annotations

import pytest
import torch

import memix
from memix.attach import AttachError
from memix.errors import PolicyError
from memix.records import StepRecord
from memix.slots import SlotRules, StateSlot
from memix.testing import ToyAdapter, random_frames

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SLOTS = (StateSlot("state", (4, 2), "commit"), StateSlot("pose_memory", (3, 2), "update_mem"))


def _step(gate: torch.Tensor) -> StepRecord:
    return StepRecord(first_frame=False, scores=None, mask=gate != 0, gate=gate)


def test_new_fields_round_trip_and_default_policies_dump_as_before() -> None:
    plain = memix.load_policy("ttt3r_memix")
    assert "slots" not in plain.to_yaml() and "prefix_read" not in plain.to_yaml()
    pol = plain.override({"slots.pose_memory": "with_state", "prefix_read": "selected"})
    text = pol.to_yaml()
    assert "pose_memory: with_state" in text and "prefix_read: selected" in text
    assert memix.load_policy(text) == pol
    with pytest.raises(PolicyError, match="prefix_read"):
        plain.override({"prefix_read": "some"})


def test_slot_rules_write_per_item_and_bit_exactly() -> None:
    rules = SlotRules({"pose_memory": "with_state"}, SLOTS)
    prev, new = torch.randn(2, 3, 2), torch.randn(2, 3, 2)
    gate = torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.0, 0.3, 0.0, 0.0]])  # item 0 writes nothing
    out = rules.write("pose_memory", prev, new, _step(gate))
    assert torch.equal(out[0], prev[0]) and torch.equal(out[1], new[1])
    assert SlotRules({}, SLOTS).write("pose_memory", prev, new, _step(gate)) is new  # dense
    frozen = SlotRules({"pose_memory": "frozen"}, SLOTS).write("pose_memory", prev, new, None)
    assert torch.equal(frozen, prev)
    # an expanded previous value (CUT3R's initial memory is [1, M, C] expanded) is fine
    out = rules.write("pose_memory", prev[:1].expand(2, -1, -1), new, _step(gate))
    assert torch.equal(out[0], prev[0])


def test_per_layer_records_count_a_write_in_any_layer() -> None:
    rules = SlotRules({"pose_memory": "with_state"}, SLOTS)
    zero, some = torch.zeros(1, 4), torch.tensor([[0.0, 1.0, 0.0, 0.0]])
    step = _step(zero)
    step.layers = [_step(some), _step(zero)]  # written in layer 0 only
    new = torch.ones(1, 3, 2)
    assert torch.equal(rules.write("pose_memory", torch.zeros(1, 3, 2), new, step), new)


class _V1Toy(ToyAdapter):
    api_version = 1


class _V3Toy(ToyAdapter):
    api_version = 3


def test_v1_adapters_keep_working_and_have_only_the_token_state() -> None:
    frames = random_frames(3)
    model = ToyAdapter().build("toy-tiny")
    runs = []
    for adapter in (_V1Toy(), ToyAdapter()):
        with memix.attach(model, "ttt3r_memix", adapter=adapter) as h:
            streamer = adapter.streamer(model)
            with torch.no_grad():
                runs.append([streamer.step(f).depth for f in frames])
            assert [s.name for s in h.session.slot_rules.slots] == ["state"]
    assert all((a == b).all() for a, b in zip(*runs, strict=True))
    pol = memix.load_policy("cut3r_memix").override({"slots.pose_memory": "frozen"})
    with pytest.raises(PolicyError, match="declares no such state slot"):
        memix.attach(model, pol, adapter=_V1Toy())
    with pytest.raises(AttachError, match="adapter API v3, this memix supports v1, v2"):
        memix.attach(model, "cut3r", adapter=_V3Toy())


def test_a_bad_slot_declaration_is_refused() -> None:
    from memix.slots import check_slots

    spec = ToyAdapter().state_spec(ToyAdapter().build("toy-tiny"))
    with pytest.raises(ValueError, match=r"first state slot .* must be the token state"):
        check_slots([StateSlot("mem", (1, 1), "x")], spec, "toy")
    good = StateSlot("state", (spec.num_tokens, spec.dim), "commit")
    with pytest.raises(ValueError, match="names repeat"):
        check_slots([good, good], spec, "toy")
