"""``memix bench``: the Table 5 layout, the growth line, and the peak-memory probe."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np


def test_bench_cli(tmp_path) -> None:
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable, "-m", "memix.cli", "bench", "--backbone", "toy", "--frames", "200",
        "--fps-frames", "10", "--warmup", "2", "--bases", "cut3r", "--threads", "1",
        "--repeats", "1",
        "--json", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[-1].startswith("memory_growth: ")
    assert float(lines[-1].split(": ")[1]) > 0
    assert any(line.startswith("| cut3r | ") for line in lines)
    assert "frame    200: peak" in proc.stdout
    data = json.loads(out.read_text())
    row = data["table"][0]
    assert row["base"]["policy"] == "cut3r" and row["memix"]["policy"] == "cut3r_memix"
    assert set(data["growth"]["checkpoints"]) == {"100", "200"}


def test_growth_measure_catches_per_frame_retention(monkeypatch) -> None:
    from memix.evaluation import bench_cmd
    from memix.evaluation.runner import PolicyRun

    kept = []
    real_step = PolicyRun.step

    def leaky_step(self, image):
        kept.append(np.ones(2**20 // 8))  # retain 1 MiB per frame
        return real_step(self, image)

    common = dict(
        config=None, weights=None, device="cpu", frames=200, warmup=2, size="16x16",
        stream=None, checkpoints=(100, 200), threads=1,
    )  # fmt: skip
    clean = bench_cmd.measure("toy", "ttt3r_memix", **common)
    monkeypatch.setattr(PolicyRun, "step", leaky_step)
    leaky = bench_cmd.measure("toy", "ttt3r_memix", **common)
    c, lk = clean["checkpoints"], leaky["checkpoints"]
    assert c["200"] - c["100"] < 16 * 2**20
    assert lk["200"] - lk["100"] > 80 * 2**20
    kept.clear()


def test_a_too_short_growth_run_is_refused_before_the_table_is_measured(
    tmp_path, monkeypatch, capsys
) -> None:
    """``--frames 50`` used to measure the whole table first, then print a bare line (no
    ``memix: error:``) and exit without writing ``--json``."""
    from memix.cli import main
    from memix.evaluation import bench_cmd

    def measured(*args, **kw):
        raise AssertionError("measured before refusing --frames")

    monkeypatch.setattr(bench_cmd, "_child", measured)
    argv = ["bench", "--backbone", "toy", "--frames", "50", "--json", str(tmp_path / "b.json")]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == "memix: error: --frames must be ≥ 100 for the growth ratio; got 50\n"
