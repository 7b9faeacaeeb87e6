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
