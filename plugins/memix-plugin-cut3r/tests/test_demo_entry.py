"""``memix demo`` picks the CUT3R demo and runs it on the shipped weights."""

from __future__ import annotations

import json

import torch
from memix.cli import main
from memix.demo import demo_names

torch.set_num_threads(1)


def test_cut3r_demo_is_the_default():
    assert demo_names()[0] == "cut3r"
    assert "toy" in demo_names()


def test_memix_demo_runs_the_four_rules_and_writes_its_files(tmp_path, capsys):
    assert main(["demo", "--frames", "8", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    for policy in ("cut3r", "ttt3r", "cut3r_memix", "ttt3r_memix"):
        assert policy in printed
    result = json.loads((tmp_path / "results.json").read_text())
    assert result["frames"] == 8
    assert set(result["scores"]) == {"cut3r", "ttt3r", "cut3r_memix", "ttt3r_memix"}
    assert (tmp_path / "table.md").read_text().strip()
    assert list(tmp_path.glob("*.ply")) and list(tmp_path.glob("*.png"))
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
