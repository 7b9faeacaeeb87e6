"""Tests of the example ``state_delta`` score plugin (needs the plugin installed)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from memix.adapter import StateSpec
from memix.context import ScoreContext
from memix.errors import PolicyError
from memix.plugins import create_plugin_manager
from memix.policy import build_components, load_policy
from memix.registry import Registries

import memix_state_delta.plugin
from memix_state_delta.score import StateDeltaScore

POLICY = Path(__file__).resolve().parents[1] / "policy.yaml"
SPEC = StateSpec(num_tokens=4, dim=3, num_layers=2)


@pytest.fixture
def registries() -> Registries:
    pm = create_plugin_manager(entry_points=False, dev_modules=False, strict=True)
    pm.add_plugin(memix_state_delta.plugin, "state_delta")
    return Registries.from_plugin_manager(pm)


def _ctx(prev: torch.Tensor, cand: torch.Tensor) -> ScoreContext:
    def missing() -> torch.Tensor:
        raise AssertionError("state_delta must not read tokens")

    return ScoreContext(
        prev_state=prev,
        candidate=cand,
        first_frame=False,
        frame_index=1,
        spec=SPEC,
        image_tokens=missing,
        decoded_tokens=missing,
        encoder_tokens=missing,
    )


def test_exact_values() -> None:
    prev = torch.zeros(1, 4, 3)
    cand = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, -1.0, 1.0], [0.0, 0.0, -2.0]]])
    l2 = StateDeltaScore(StateDeltaScore.Params(), SPEC)(_ctx(prev, cand))
    assert l2.dtype == torch.float32
    torch.testing.assert_close(l2, torch.tensor([[5.0, 0.0, 3**0.5, 2.0]]))
    l1 = StateDeltaScore(StateDeltaScore.Params(p=1.0), SPEC)(_ctx(prev + 1, cand + 1))
    torch.testing.assert_close(l1, torch.tensor([[7.0, 0.0, 3.0, 2.0]]))


def test_registered_and_usable_from_yaml(registries: Registries) -> None:
    assert registries.scores.origin("state_delta") == "state_delta"
    policy = load_policy(POLICY, registries=registries)
    assert policy.score.name == "state_delta"
    comps = build_components(policy, SPEC, registries)
    assert isinstance(comps.score, StateDeltaScore) and comps.score.p == 2.0


def test_unknown_param_is_refused_at_load(registries: Registries) -> None:
    text = "score: {name: state_delta, params: {pp: 2.0}}"
    with pytest.raises(PolicyError, match="pp"):
        load_policy(text, registries=registries)
