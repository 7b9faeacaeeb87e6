"""The shipped trained weights by name: ``cut3r-synth-tiny`` in build(), run, eval, bench, check,
and the defaults that use them."""

from __future__ import annotations

import json

import pytest
import torch
from memix.cli import main

from memix_cut3r.adapter import Cut3rAdapter
from memix_cut3r.checkpoint import config_from_file
from memix_cut3r.model.config import get_config
from memix_cut3r.named_weights import resolve_weights, shipped_weights

torch.set_num_threads(1)


def test_the_named_config_is_the_shipped_weights_config():
    assert get_config("cut3r-synth-tiny") == config_from_file(shipped_weights())


def test_build_accepts_the_name_with_or_without_the_config():
    by_name = Cut3rAdapter().build(weights="cut3r-synth-tiny")
    both = Cut3rAdapter().build("cut3r-synth-tiny", "cut3r-synth-tiny")
    by_path = Cut3rAdapter().build(None, str(shipped_weights()))
    for other in (both, by_path):
        sd = other.state_dict()
        assert all(torch.equal(v, sd[k]) for k, v in by_name.state_dict().items())


def test_a_file_named_like_the_weights_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_weights("cut3r-synth-tiny") == str(shipped_weights())
    (tmp_path / "cut3r-synth-tiny").write_bytes(b"")
    assert resolve_weights("cut3r-synth-tiny") == "cut3r-synth-tiny"
    assert resolve_weights(None) is None


def test_defaults_use_the_shipped_weights_and_random_ones_say_so():
    from memix.evaluation.runner import resolve_backbone_weights

    path, note = resolve_backbone_weights("cut3r", None, None)
    assert path == str(shipped_weights()) and "shipped trained weights 'cut3r-synth-tiny'" in note
    path, note = resolve_backbone_weights("cut3r", None, "cut3r-synth-tiny")
    assert path == str(shipped_weights()) and note is None
    path, note = resolve_backbone_weights("cut3r", "cut3r-512-dpt", None)
    assert path is None
    assert "seeded random weights" in note and "--weights cut3r-synth-tiny" in note


def test_memix_run_defaults_to_the_trained_model(tmp_path, capsys):
    from memix_stream import synth

    stream = tmp_path / "s.mcap"
    synth.write(stream, 3, seed=1)
    out = tmp_path / "run"
    argv = ["run", "--policy", "cut3r_memix", "--stream", str(stream), "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "uses its shipped trained weights 'cut3r-synth-tiny'" in err
    run = json.loads((out / "run.json").read_text())
    assert run["frames"] == 3
    assert run["settings"]["backbone"] == "cut3r"
    assert run["settings"]["weights"] == str(shipped_weights())


def test_memix_check_cut3r_with_defaults_uses_the_shipped_weights(capsys):
    assert main(["check", "cut3r", "--frames", "2", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "memix check cut3r (weights cut3r-synth-tiny, 2 frames 96x64)" in out
    assert "checks passed" in out and "FAIL" not in out


def test_memix_help_lists_parity(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "parity" in capsys.readouterr().out


def test_the_environment_takes_the_shipped_weights_by_name(tmp_path):
    import gymnasium as gym
    import memix_stream  # noqa: F401  (registers the environments)
    import numpy as np
    from memix_stream import synth

    path = tmp_path / "s.mcap"
    synth.write(path, 3, seed=2)
    env = gym.make(
        "memix/Reconstruction-v0",
        path=str(path),
        backbone="cut3r",
        weights="cut3r-synth-tiny",
        action_mode="mask",
        max_frames=2,
    ).unwrapped
    try:
        assert env.num_tokens == 64  # the shipped model's S, not a random default config
        shipped = Cut3rAdapter().build(weights=str(shipped_weights())).state_dict()
        got = env.model.state_dict()
        assert all(torch.equal(got[k], v) for k, v in shipped.items())
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(np.ones(env.num_tokens, dtype=np.int8))
        assert np.isfinite(obs["scores"]).all()
    finally:
        env.close()


def test_the_state_dependent_weights_load_by_name():
    """``cut3r-synth-state`` (issue #28): cut3r-synth-tiny's architecture, loadable by name,
    with the pose retriever's memory writes zeroed (its memory never changes)."""
    path = shipped_weights("cut3r-synth-state")
    assert path.stat().st_size <= 25 * 2**20  # the limit per file
    assert config_from_file(path) == get_config("cut3r-synth-tiny")
    by_name = Cut3rAdapter().build(weights="cut3r-synth-state").state_dict()
    by_path = Cut3rAdapter().build(None, str(path)).state_dict()
    assert all(torch.equal(v, by_path[k]) for k, v in by_name.items())
    writes = [
        k
        for k in by_name
        if k.startswith("pose_retriever.write_blocks.")
        and any(f".{n}." in k for n in ("attn.proj", "cross_attn.proj", "mlp.fc2"))
    ]
    assert len(writes) >= 6 and all(not by_name[k].any() for k in writes)
    tiny = Cut3rAdapter().build(weights="cut3r-synth-tiny").state_dict()
    assert any(tiny[k].any() for k in writes)  # the default model's memory is written
