"""benchmarks/bench_vs_official.py and profile_cut3r.py: their refusals, and (where an
upstream tree is present) a tiny side-by-side run whose outputs must agree with the official
code bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
BENCH = ROOT / "benchmarks" / "bench_vs_official.py"
PROFILE = ROOT / "benchmarks" / "profile_cut3r.py"
UPSTREAM = Path(os.environ.get("MEMIX_UPSTREAM_CUT3R", "/work/upstream/CUT3R+CUT3R"))


def _run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=timeout
    )


def test_without_a_tree_it_says_how_to_get_one():
    r = _run()
    assert r.returncode == 2
    assert "no --tree given" in r.stderr and "CUT3R/CUT3R" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_folder_that_is_no_upstream_tree_is_refused_by_name(tmp_path):
    r = _run("--tree", str(tmp_path))
    assert r.returncode == 2
    assert str(tmp_path) in r.stderr and "src/dust3r/model.py" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("script", [BENCH, PROFILE], ids=["bench_vs_official", "profile_cut3r"])
def test_each_script_refuses_a_folder_that_is_no_tree_before_measuring(script, tmp_path):
    r = subprocess.run(
        [sys.executable, str(script), "--tree", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2
    assert str(tmp_path) in r.stderr and "src/dust3r/model.py" in r.stderr
    assert "Traceback" not in r.stderr and "matmul peak" not in r.stdout


def test_tiny_run_agrees_with_the_official_code():
    if not (UPSTREAM / "src" / "dust3r" / "model.py").is_file():
        pytest.skip(f"no upstream CUT3R tree at {UPSTREAM} (set MEMIX_UPSTREAM_CUT3R)")
    pytest.importorskip("transformers", reason="the official code needs transformers")
    r = _run(
        "--tree",
        str(UPSTREAM),
        "--config",
        "cut3r-tiny-224linear",
        "--size",
        "48x64",
        "--frames",
        "3",
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "worst p99.9 relative error 0.00e+00" in r.stdout
    assert r.stdout.strip().splitlines()[-1].startswith("ours_vs_official: ")
