"""``memix demo``: a demo that refuses its options leaves no ``--out`` folder behind (the core
created it before the demo ran, so ``memix demo --frames 2`` left an empty one)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from memix.cli import main
from memix.plugins import reset_plugin_manager

_PLUGIN = """
import memix
from memix.errors import InputError


def picky(options):
    if options.frames is not None and options.frames < 3:
        raise InputError(f"memix demo picky: --frames must be at least 3, got {options.frames}")
    (options.out_dir / "result.txt").write_text("ok")
    return 0


def failing(options):
    return 1


@memix.hookimpl
def register_demos(register):
    register("picky", picky)
    register("failing", failing)
"""


@pytest.fixture
def demo_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Register the demos ``picky`` and ``failing`` (MEMIX_PLUGIN_MODULES)."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "picky_demo_plugin.py").write_text(_PLUGIN, encoding="utf-8")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("MEMIX_PLUGIN_MODULES", "picky_demo=picky_demo_plugin")
    reset_plugin_manager()
    yield
    reset_plugin_manager()


def test_a_refused_demo_leaves_no_new_folder(demo_plugin: None, tmp_path: Path, capsys) -> None:
    out = tmp_path / "new" / "deeper"
    assert main(["demo", "picky", "--frames", "2", "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        "memix: error: memix demo picky: --frames must be at least 3, got 2\n"
    )
    assert not (tmp_path / "new").exists()
    assert main(["demo", "failing", "--out", str(out)]) == 1
    assert not (tmp_path / "new").exists()


def test_a_refused_demo_keeps_a_folder_that_was_there(demo_plugin: None, tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    assert main(["demo", "picky", "--frames", "2", "--out", str(out / "sub")]) == 2
    assert out.is_dir() and not (out / "sub").exists()
    assert main(["demo", "picky", "--frames", "2", "--out", str(out)]) == 2
    assert out.is_dir()


def test_a_demo_that_runs_writes_into_the_new_folder(demo_plugin: None, tmp_path: Path) -> None:
    out = tmp_path / "new" / "deeper"
    assert main(["demo", "picky", "--frames", "3", "--out", str(out)]) == 0
    assert (out / "result.txt").read_text() == "ok"
