"""``memix demo`` picks the CUT3R demo and runs it on the shipped weights."""

from __future__ import annotations

import json

import numpy as np
import torch
from memix.cli import main
from memix.demo import demo_names

torch.set_num_threads(1)


def test_cut3r_demo_is_the_default():
    assert demo_names()[0] == "cut3r"
    assert "toy" in demo_names()


RULES = ("cut3r", "ttt3r", "cut3r_memix", "ttt3r_memix", "ttt3r_memix_no_update")
PLOTS = ("trajectories.png", "errors_per_frame.png", "write_counts.png", "writes_over_time.png")


def test_memix_demo_runs_the_rules_and_the_never_write_control(tmp_path, capsys):
    assert main(["demo", "--frames", "8", "--out", str(tmp_path), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for policy in RULES:
        assert policy in printed
    assert "ttt3r_memix_no_update (control: never writes the state)" in printed
    result = json.loads((tmp_path / "results.json").read_text())
    assert result["frames"] == 8
    assert set(result["scores"]) == set(RULES)
    assert (tmp_path / "table.md").read_text().strip()
    assert list(tmp_path.glob("*.ply"))
    for name in PLOTS:
        assert (tmp_path / name).stat().st_size > 1000, name
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files
    assert "vs trivial predictors: Abs Rel " in printed
    assert "poses drift" not in printed  # 8 frames: inside the training windows


def test_demo_summary_ratios_and_long_stream_note():
    from memix_cut3r.demo import summary_lines

    base = {"abs_rel_constant_depth": 0.2, "ate_identity_poses": 1.0}
    rows = {
        "cut3r": {"abs_rel": 0.07, "ate": 0.97},
        "cut3r_memix": {"abs_rel": 0.08, "ate": 0.971},
    }
    lines = summary_lines(rows, base, frames=96, shipped=True)
    assert lines[0] == (
        "vs trivial predictors: Abs Rel 0.35–0.40× constant depth, ATE 0.97× identity poses"
    )
    assert "at most 16 frames; on this 96-frame stream its poses drift" in lines[1]
    assert len(summary_lines(rows, base, frames=32, shipped=True)) == 1
    assert len(summary_lines(rows, base, frames=96, shipped=False)) == 1  # user weights
    zero = {"abs_rel_constant_depth": 0.0, "ate_identity_poses": 1.0}
    assert "Abs Rel – constant depth" in summary_lines(rows, zero, 8, True)[0]
    assert summary_lines({}, base, 8, True) == []


def test_too_few_demo_frames_is_one_message(tmp_path, capsys):
    """``memix demo --frames 2`` was a ValueError traceback from the CUT3R demo."""
    assert main(["demo", "--frames", "2", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert err == (
        "memix: error: memix demo cut3r: --frames must be at least 3 (Sim(3) alignment), got 2\n"
    )


def test_demo_records_what_each_rule_wrote():
    """The write pictures come from the session: CUT3R writes every token every frame, the
    never-write control none, MeMix keeps some tokens bit-exactly (gate 0)."""
    from memix_cut3r.demo import NEVER_WRITE, held_out_stream, load_model, run_policy

    stream = held_out_stream(4)
    adapter, model = load_model()
    full = run_policy(adapter, model, "cut3r", stream.rgb)
    never = run_policy(adapter, model, NEVER_WRITE, stream.rgb)
    memix_ = run_policy(adapter, model, "cut3r_memix", stream.rgb)
    s = model.config.state_size
    assert full.gates.shape == (4, s) and full.write_counts.shape == (s,)
    assert (full.gates == 1).all() and (full.write_counts == 4).all()
    assert (never.gates == 0).all() and (never.write_counts == 0).all()
    assert set(np.unique(memix_.gates[1:])) == {0.0, 1.0}
    kept = (memix_.gates[1:] == 0).sum(1)
    assert (kept == s - round(708 * s / 768)).all()  # Bottom-k: k = round(708/768 · S)
    assert int(memix_.write_counts.sum()) == int(memix_.gates.astype(bool).sum())


def test_demo_plots_do_not_switch_the_matplotlib_backend(tmp_path):
    import matplotlib

    from memix_cut3r.demo_plots import write_plots

    before = matplotlib.get_backend()
    t, s = 5, 8
    c = np.zeros((t, 3))
    files = write_plots(tmp_path, ["a", "b"], [c, c + 0.001], c, [np.ones(t)] * 2,
                        [np.ones((t, s))] * 2, [np.full(s, t)] * 2)  # fmt: skip
    assert [f.name for f in files] == list(PLOTS)
    assert matplotlib.get_backend() == before


def _demo_scores(tmp_path, name: str, *extra: str) -> dict:
    out = tmp_path / name
    args = ["demo", "--frames", "4", "--out", str(out), "--no-progress", *extra]
    assert main(args) == 0
    return json.loads((out / "results.json").read_text())["scores"]


def test_memix_demo_runs_the_weights_it_is_given(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from memix_cut3r.named_weights import shipped_weights

    with safe_open(str(shipped_weights()), "pt") as f:
        meta = f.metadata()
    tensors = load_file(str(shipped_weights()))
    key = next(k for k in sorted(tensors) if k.startswith("dec_blocks.0.") and "weight" in k)
    tensors[key] = tensors[key] * 0.5
    other = tmp_path / "other.safetensors"
    save_file(tensors, str(other), metadata=meta)

    default = _demo_scores(tmp_path, "default")
    by_name = _demo_scores(tmp_path, "by_name", "--weights", "cut3r-synth-tiny")
    by_file = _demo_scores(tmp_path, "by_file", "--weights", str(other))
    for policy in RULES:
        assert by_name[policy]["ate"] == default[policy]["ate"]
        assert by_name[policy]["abs_rel"] == default[policy]["abs_rel"]
        assert by_file[policy]["abs_rel"] != default[policy]["abs_rel"]


def test_memix_demo_names_weights_it_cannot_find(tmp_path, capsys):
    assert main(["demo", "--weights", "no-such-weights", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "--weights no-such-weights: no such file, nor a shipped name" in err
    assert "cut3r-synth-tiny" in err
    assert not (tmp_path / "d").exists()


def test_the_toy_demo_refuses_weights(tmp_path, capsys):
    assert main(["demo", "toy", "--weights", "x.safetensors", "--out", str(tmp_path / "t")]) == 2
    assert "the toy demo runs a seeded random toy model and takes no weights" in (
        capsys.readouterr().err
    )
