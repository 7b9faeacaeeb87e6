"""LatentMem passes ``memix check`` (the conformance kit) through the installed plugin."""

from __future__ import annotations

import pytest
from memix.cli import main


def test_memix_check_latentmem_passes(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "latentmem", "--frames", "2"]) == 0
    out = capsys.readouterr().out
    assert out.rstrip().endswith("8/8 checks passed"), out
    for row in (
        "seams_found",
        "identity_no_grad",
        "identity_grad",
        "detach_restores_model",
        "per_layer_write_back",
        "attention_capture",
    ):
        assert any(line.split()[:2] == [row, "PASS"] for line in out.splitlines()), (row, out)
    assert "attention 3×, layer 3×" in out
