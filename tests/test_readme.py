"""The README's Python and YAML snippets run as written (on a synthetic stream)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), flags=re.S)


def test_yaml_policy_snippet_loads_and_is_the_ttt3r_memix_preset():
    import memix

    (snippet,) = _blocks("yaml")
    policy = memix.load_policy(snippet)
    preset = memix.load_policy("ttt3r_memix")
    fields = ("score", "partition", "selector", "gate", "writer", "first_frame")
    assert {f: getattr(policy, f) for f in fields} == {f: getattr(preset, f) for f in fields}


def test_python_snippet_runs_on_a_synthetic_stream(tmp_path, monkeypatch, capsys):
    pytest.importorskip("memix_cut3r")
    from memix_stream import synth

    torch.set_num_threads(1)
    synth.write(tmp_path / "scene.mcap", frames=3, seed=0)
    monkeypatch.chdir(tmp_path)
    (snippet,) = _blocks("python")
    namespace: dict = {}
    exec(compile(snippet, str(README), "exec"), namespace)
    handle, pred, model = namespace["handle"], namespace["pred"], namespace["model"]
    assert not handle.attached  # the with-block detached it
    # the trained weights, not random ones: every tensor equals the shipped file's
    from memix_cut3r.named_weights import shipped_weights
    from safetensors.torch import load_file

    shipped = load_file(str(shipped_weights()))
    state = model.state_dict()
    assert set(shipped) <= set(state)
    assert all(torch.equal(state[k], v) for k, v in shipped.items())
    assert int(handle.session.diagnostics.write_counts.max()) == 3
    assert pred.camera_pose.shape == (4, 4)
    assert "tensor(" in capsys.readouterr().out
