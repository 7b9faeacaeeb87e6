"""``memix check``: the conformance table, its exit codes, and that broken adapters fail."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from memix.cli import main
from memix.conformance_cli import conformance_results, format_table
from memix.plugins import reset_plugin_manager
from memix.testing import CheckResult, ToyAdapter, random_frames

ROWS = [
    "seams_found",
    "identity_no_grad",
    "identity_grad",
    "detach_restores_model",
    "attach_twice_refused",
    "no_capture_when_not_needed",
    "per_layer_write_back",
    "attention_capture",
]


class LeakyToyAdapter(ToyAdapter):
    def install(self, model: Any, engine: Any) -> Any:
        return list(super().install(model, engine))[:-1]  # one seam is never removed


def _results(adapter: ToyAdapter) -> dict[str, CheckResult]:
    frames = random_frames(2)
    return {r.name: r for r in conformance_results(adapter, adapter.build, frames)}


def test_leaked_seam_fails_detach() -> None:
    results = _results(LeakyToyAdapter())
    assert not results["detach_restores_model"].passed
    assert results["detach_restores_model"].detail != "ok"


def test_format_table() -> None:
    table = format_table([CheckResult("a", True, "ok"), CheckResult("longer", False, "bad")])
    assert table.splitlines() == [
        "check   result  detail",
        "------  ------  ------",
        "a       PASS    ok",
        "longer  FAIL    bad",
        "1/2 checks passed",
    ]


def _rows(out: str) -> dict[str, tuple[str, str]]:
    """{check: (PASS|FAIL, detail)} parsed from the printed table."""
    rows = {}
    for line in out.splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and parts[1] in ("PASS", "FAIL"):
            rows[parts[0]] = (parts[1], parts[2])
    return rows


def test_cli_passes_on_toy(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "toy", "--frames", "2", "--size", "16x16"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("memix check toy (default config, seeded random weights, 2 frames 16x16)")
    assert out.rstrip().endswith("8/8 checks passed")
    rows = _rows(out)
    assert list(rows) == ROWS
    assert all(result == "PASS" for result, _ in rows.values()), rows
    layers = ToyAdapter().state_spec(ToyAdapter().build()).num_layers
    assert f"attention {layers}×, layer {layers}×" in rows["seams_found"][1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["check", "no_such_backbone"], "unknown backbone 'no_such_backbone'"),
        (["check", "toy", "--frames", "1"], "--frames must be >= 2"),
        (["check", "toy", "--size", "big"], "--size 'big': expected WIDTHxHEIGHT in pixels"),
    ],
)
def test_cli_usage_errors_exit_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(args) == 2
    assert message in capsys.readouterr().err


_DEAF_PLUGIN = """
import memix
from memix.testing import ToyAdapter


class _Deaf:
    needs_attention = False

    def __init__(self, engine):
        self._engine = engine

    def __getattr__(self, name):
        return getattr(self._engine, name)


class DeafToyAdapter(ToyAdapter):
    def install(self, model, engine):
        return super().install(model, _Deaf(engine))


@memix.hookimpl
def register_backbones(register):
    register("deaf_toy", DeafToyAdapter)
"""


@pytest.fixture
def deaf_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Register a backbone whose adapter never captures attention (MEMIX_PLUGIN_MODULES)."""
    (tmp_path / "deaf_toy_plugin.py").write_text(_DEAF_PLUGIN, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("MEMIX_PLUGIN_MODULES", "deaf_toy=deaf_toy_plugin")
    reset_plugin_manager()
    yield
    reset_plugin_manager()


def test_cli_exits_1_when_a_check_fails(
    deaf_plugin: None, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check", "deaf_toy", "--frames", "2", "--size", "16x16"]) == 1
    out = capsys.readouterr().out
    assert "6/8 checks passed" in out
    assert any(
        line.startswith("attention_capture") and " FAIL " in line for line in out.splitlines()
    )
