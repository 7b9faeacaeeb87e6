"""memix.protocols is the contract and memix.contract checks it: every built-in conforms, and
each kind of violation is named (member, what is valid, the plugin)."""

from __future__ import annotations

import inspect
from typing import ClassVar

import pytest
import torch
from pydantic import BaseModel, ConfigDict

from memix import protocols
from memix.adapter import StateSpec
from memix.contract import check_component, contract_problems
from memix.errors import ContractError
from memix.policy import build_components, load_policy
from memix.registry import get_registries
from memix.session import UpdateSession

SPEC = StateSpec(num_tokens=12, dim=4, num_layers=2, grid=(3, 4))


def test_every_built_in_component_conforms() -> None:
    regs = get_registries()
    for kind in protocols.KINDS:
        registry = regs.kind(kind)
        for name in registry.by_plugin("builtins"):
            cls = registry.get(name)
            required = {"grid": {"block": (1, 2)}, "bottom_k": {"k": 3}, "top_k": {"k": 3}}
            params = cls.Params(**required.get(name, {"k": 3} if name == "random_k" else {}))
            obj = cls(params, SPEC)
            assert contract_problems(kind, obj, SPEC.num_tokens) == [], (kind, name)


def test_the_session_implements_the_engine_protocol() -> None:
    session = UpdateSession(load_policy("ttt3r_memix_per_layer"), SPEC)
    for name, annotation in inspect.get_annotations(protocols.UpdateEngine).items():
        if annotation == "bool":
            assert isinstance(getattr(session, name), bool), name
        else:  # the v2 Literal member
            assert getattr(session, name) in ("all", "selected"), name
    for name, fn in vars(protocols.UpdateEngine).items():
        if inspect.isfunction(fn) and not name.startswith("_"):
            assert callable(getattr(session, name)), name
    assert session.needs_layers and session.needs_attention


class _Empty(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class GoodSelector:
    Params = _Empty
    needs_scores: ClassVar[bool] = True
    supports_k: ClassVar[bool] = False

    def __call__(self, patch_scores, generator):
        return patch_scores < 0


def test_a_conforming_third_party_component_passes() -> None:
    check_component("selector", GoodSelector(), name="good", plugin="acme")


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"needs_scores": "yes"}, "needs_scores must be bool, got str 'yes'"),
        ({"supports_k": True}, "__call__ must accept the keyword k because supports_k is True"),
        ({"Params": dict}, "Params must be a pydantic BaseModel class"),
        (
            {"__call__": lambda self, patch_scores: None},
            "__call__ must accept (patch_scores, generator)",
        ),
    ],
)
def test_each_violation_names_the_member(change, expected) -> None:
    cls = type("BadSelector", (GoodSelector,), change)
    with pytest.raises(ContractError) as err:
        check_component("selector", cls(), name="bad", plugin="acme")
    message = str(err.value)
    assert expected in message, message
    assert message.startswith("selector 'bad' (registered by plugin 'acme', class ")


def test_missing_members_and_stated_facts() -> None:
    class Score:
        Params = _Empty
        needs_attention = True
        attention_statistics = frozenset({"probabilities"})
        needs_decoded_tokens = False

        def __call__(self, ctx):
            return ctx.candidate[..., 0]

    assert contract_problems("score", Score()) == [
        "attention_statistics has unknown names ['probabilities'] (valid: "
        "['logit_head_mean_per_key', 'logit_mean'])"
    ]
    Score.attention_statistics = frozenset()
    assert "must name what it reads" in contract_problems("score", Score())[0]

    class Partition:
        Params = _Empty
        patch_of_token = torch.tensor([0, 1, 3])
        num_patches = 3

    assert contract_problems("partition", Partition(), 3) == [
        "patch_of_token values must lie in 0..num_patches-1 = 0..2"
    ]
    assert contract_problems("partition", Partition(), 4) == [
        "patch_of_token has 3 entries, the state has S = 4"
    ]

    class Writer:
        Params = _Empty

        def layer_blend(self, layer, layer_input, layer_output, frame):
            return None

    assert contract_problems("writer", Writer()) == [
        "missing attribute layer_seams: bool",
        "missing method commit_blend(prev_state, candidate, frame)",
    ]


def test_explicit_components_given_to_a_session_are_checked_too() -> None:
    comps = build_components(load_policy("ttt3r_memix"), SPEC)
    comps.selector = type("NoK", (GoodSelector,), {"needs_scores": None})()
    with pytest.raises(ContractError, match="needs_scores must be bool"):
        UpdateSession(None, SPEC, components=comps)
