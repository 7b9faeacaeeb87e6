"""A plugin author's path: ``memix new-plugin`` skeleton → a score, a selector and a writer written
against :mod:`memix.protocols` → they run; a deliberate contract violation in each is a load-time
:class:`~memix.errors.ContractError` naming the member and the plugin."""

from __future__ import annotations

import importlib
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from memix.attach import attach
from memix.errors import ContractError
from memix.plugins import create_plugin_manager
from memix.policy import load_policy
from memix.registry import Registries
from memix.scaffold import generate_plugin
from memix.testing import ToyAdapter, random_frames

COMPONENTS = '''
from typing import ClassVar

import torch
from pydantic import BaseModel, ConfigDict


class Empty(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class NormScore:
    """r_j = ||candidate_j||."""

    Params = Empty
    needs_attention: ClassVar[bool] = False
    attention_statistics: ClassVar[frozenset[str]] = frozenset()
    needs_decoded_tokens: ClassVar[bool] = False  # VIOLATION:score

    def __init__(self, params, spec):
        pass

    def __call__(self, ctx):
        return torch.linalg.vector_norm(ctx.candidate.float(), dim=-1)


class HalfSelector:
    """Write the lower-scoring half of the patches."""

    Params = Empty
    needs_scores: ClassVar[bool] = True
    supports_k: ClassVar[bool] = False

    def __init__(self, params, spec):
        pass

    def __call__(self, patch_scores, generator):  # VIOLATION:selector
        order = patch_scores.argsort(dim=1)
        mask = torch.zeros_like(patch_scores, dtype=torch.bool)
        return mask.scatter_(1, order[:, : patch_scores.shape[1] // 2], True)


class FirstLayerWriter:
    """Blend in state-decoder layer 0 only."""

    Params = Empty
    layer_seams: ClassVar[bool] = True

    def __init__(self, params, spec):
        pass

    def layer_blend(self, layer, layer_input, layer_output, frame):
        return (layer_input, layer_output) if layer == 0 else None

    def commit_blend(self, prev_state, candidate, frame):  # VIOLATION:writer
        return None
'''

REGISTER = """

@memix.hookimpl
def register_scores(register):
    register("norm", "memix_acme.components:NormScore")


@memix.hookimpl
def register_selectors(register):
    register("half", "memix_acme.components:HalfSelector")


@memix.hookimpl
def register_writers(register):
    register("first_layer", "memix_acme.components:FirstLayerWriter")
"""

VIOLATIONS = {
    # kind: (the line changed, the member the error must name)
    "score": ("    needs_decoded_tokens: ClassVar[bool] = False", "needs_decoded_tokens"),
    "selector": ("    def __call__(self, patch_scores, generator):", "__call__"),
    "writer": ("    def commit_blend(self, prev_state, candidate, frame):", "commit_blend"),
}
BROKEN = {
    "score": "    pass",
    "selector": "    def __call__(self, patch_scores):",
    "writer": "    def commit_blend_typo(self, prev_state, candidate, frame):",
}
POLICY = "score: norm\nselector: half\nwriter: first_layer\n"


def _plugin(tmp_path: Path, broken: str | None, monkeypatch: pytest.MonkeyPatch) -> Registries:
    root = generate_plugin("acme", tmp_path)
    pkg = root / "src" / "memix_acme"
    text = COMPONENTS
    if broken is not None:
        line, _ = VIOLATIONS[broken]
        text = "\n".join(
            BROKEN[broken] if ln.split("  #")[0] == line else ln for ln in text.splitlines()
        )
    (pkg / "components.py").write_text(textwrap.dedent(text), encoding="utf-8")
    with open(pkg / "plugin.py", "a", encoding="utf-8") as f:
        f.write(REGISTER)
    monkeypatch.syspath_prepend(str(root / "src"))
    for name in [m for m in sys.modules if m.startswith("memix_acme")]:
        del sys.modules[name]
    plugin = importlib.import_module("memix_acme.plugin")
    pm = create_plugin_manager(entry_points=False, dev_modules=False, strict=True)
    pm.add_plugin(plugin, "acme")
    return Registries.from_plugin_manager(pm)


@torch.no_grad()
def test_skeleton_components_run_on_the_toy_backbone(tmp_path, monkeypatch) -> None:
    regs = _plugin(tmp_path, None, monkeypatch)
    policy = load_policy(POLICY, registries=regs)
    adapter = ToyAdapter()
    model = adapter.build()
    with attach(model, policy, adapter=adapter, registries=regs) as h:
        streamer = adapter.streamer(model)
        for frame in random_frames(3):
            streamer.step(frame)
        step = h.session.last_step
    assert [r.layer for r in step.layers] == [0]  # the writer blended in layer 0 only
    s = h.session.spec.num_tokens
    assert step.layers[0].mask.sum().item() == s // 2  # the selector wrote half the patches


@pytest.mark.parametrize("kind", sorted(VIOLATIONS))
def test_a_contract_violation_is_a_load_time_error_naming_member_and_plugin(
    kind, tmp_path, monkeypatch
) -> None:
    regs = _plugin(tmp_path, kind, monkeypatch)
    policy = load_policy(POLICY, registries=regs)  # names and params are fine
    adapter = ToyAdapter()
    model = adapter.build()
    _, member = VIOLATIONS[kind]
    with pytest.raises(ContractError) as err:
        attach(model, policy, adapter=adapter, registries=regs)
    message = str(err.value)
    assert f"{kind} " in message and "plugin 'acme'" in message, message
    assert member in message, message
    assert "memix_acme.components" in message, message
    assert len(message.splitlines()) == 1
