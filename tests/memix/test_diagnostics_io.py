"""Diagnostics export (npz/JSON, atomic) and the Fig. A1 plots."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from memix.diagnostics_io import (
    DiagnosticsRecord,
    atomic_write_text,
    export_diagnostics,
    load_diagnostics,
    plot_frames,
    plot_write_counts,
)
from memix.session import Diagnostics


def _diagnostics(record: bool = True) -> Diagnostics:
    g = torch.Generator().manual_seed(0)
    masks = [torch.rand(2, 10, generator=g) > 0.3 for _ in range(5)]
    gates = [m.float() * torch.rand(2, 10, generator=g) for m in masks]
    gates[0][0, 0] = 1.0 / 3.0  # a float32 value that decimal text must keep exactly
    counts = torch.stack(masks).sum(dim=(0, 1)).to(torch.int64)
    return Diagnostics(
        write_counts=counts, frames=5, masks=masks if record else [], gates=gates if record else []
    )


@pytest.mark.parametrize("suffix", ["npz", "json"])
@pytest.mark.parametrize("record", [True, False])
def test_round_trip_is_exact(tmp_path, suffix, record):
    diag = _diagnostics(record)
    path = export_diagnostics(diag, tmp_path / "sub" / f"run.{suffix}", policy="ttt3r_memix")
    assert path.is_file()
    assert [p.name for p in path.parent.iterdir()] == [f"run.{suffix}"]  # no temp file left
    rec = load_diagnostics(path)
    assert rec.policy == "ttt3r_memix" and rec.frames == 5
    np.testing.assert_array_equal(rec.write_counts, diag.write_counts.numpy())
    assert rec.write_counts.dtype == np.int64
    if record:
        assert rec.masks.shape == (5, 2, 10) and rec.masks.dtype == np.bool_
        assert rec.gates.dtype == np.float32
        np.testing.assert_array_equal(rec.masks, torch.stack(diag.masks).numpy())
        assert rec.gates.tobytes() == torch.stack(diag.gates).numpy().tobytes()  # bit-exact
        back = rec.to_diagnostics()
        assert torch.equal(back.write_counts, diag.write_counts)
        assert all(torch.equal(a, b) for a, b in zip(back.gates, diag.gates))
    else:
        assert rec.masks is None and rec.gates is None


def test_unknown_format_and_foreign_file(tmp_path):
    with pytest.raises(ValueError, match="unknown diagnostics format 'csv'"):
        export_diagnostics(_diagnostics(), tmp_path / "x.csv")
    (tmp_path / "other.json").write_text('{"a": 1}')
    with pytest.raises(ValueError, match="not a memix diagnostics file"):
        load_diagnostics(tmp_path / "other.json")


def test_atomic_write_leaves_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_plots_are_png(tmp_path):
    diag = _diagnostics()
    runs = {
        "bottom_k": diag,
        "top_k": DiagnosticsRecord.from_diagnostics(diag),
        "counts": np.arange(10),
    }
    png = plot_write_counts(runs, tmp_path / "fig_a1.png", title="Fig. A1")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    frames = plot_frames(diag, tmp_path / "frames.png")
    assert frames.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="record=True"):
        plot_frames(_diagnostics(record=False), tmp_path / "none.png")
    with pytest.raises(ValueError, match="at least one run"):
        plot_write_counts({}, tmp_path / "empty.png")


def test_damaged_or_inconsistent_files_are_named(tmp_path):
    from memix.errors import InputError

    good = export_diagnostics(_diagnostics(), tmp_path / "run.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:100])
    with pytest.raises(InputError, match=r"cut\.npz: not a readable memix diagnostics file \("):
        load_diagnostics(cut)
    for name, text in [
        ("syntax.json", "{"),
        ("list.json", "[1, 2]"),
        ("nokey.json", '{"format": "memix-diagnostics"}'),
    ]:
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError, match=name.replace(".", r"\.")):
            load_diagnostics(tmp_path / name)
    (tmp_path / "shape.json").write_text(
        '{"format": "memix-diagnostics", "write_counts": [1, 2, 3], "frames": 1, '
        '"masks": [[[true, false]]]}'
    )
    with pytest.raises(InputError) as exc:
        load_diagnostics(tmp_path / "shape.json")
    assert str(exc.value) == (
        f"{tmp_path / 'shape.json'}: inconsistent diagnostics: write_counts has shape (3,) "
        "(want [S]), masks (1, 1, 2), gates None (want [..., S])"
    )
    from memix.errors import InputFileNotFoundError

    with pytest.raises(InputFileNotFoundError, match=r"absent\.npz: no such diagnostics file"):
        load_diagnostics(tmp_path / "absent.npz")
    with pytest.raises(FileNotFoundError, match="is a folder; give a diagnostics"):
        load_diagnostics(tmp_path)  # callers catching FileNotFoundError keep working
