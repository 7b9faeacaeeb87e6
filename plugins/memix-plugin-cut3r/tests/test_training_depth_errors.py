"""``training/depth_error_bins.py``: where a model's depth error comes from."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def tr(training_modules):
    """The training modules, imported from training/."""
    return training_modules("depth_error_bins", "valmetrics")


def test_depth_error_bins_split_abs_rel_by_nearness(tr) -> None:
    gt = np.array([[[1.0, 1.0, 1.0, 0.25]]])  # median 1: three pixels at q = 1, one at 0.25
    pred = np.array([[[1.0, 1.0, 1.0, 1.0]]])  # scale 1; the near pixel is 4x too deep
    bins = tr["depth_error_bins"].error_bins(pred, gt)
    assert bins[0] == pytest.approx((0.25, 3.0, 0.75))  # q < 0.5: error 3, adds 3/4
    assert bins[2] == pytest.approx((0.75, 0.0, 0.0))
    assert sum(c for _, _, c in bins) == pytest.approx(0.75)  # = Abs Rel


def test_depth_error_bins_per_frame_scale_removes_only_scale_drift(tr) -> None:
    deb = tr["depth_error_bins"]
    gt = np.array([[[1.0, 2.0]], [[1.0, 2.0]]])  # two frames, same structure
    drift = gt * np.array([1.0, 3.0])[:, None, None]  # frame 1 three times too deep
    assert deb.per_frame_abs_rel(drift, gt) == pytest.approx(0.0)
    # one sequence scale: median(gt) = 1.5, median(pred) = 2.5 → s = 0.6
    assert tr["valmetrics"].abs_rel(drift, gt) == pytest.approx(
        np.mean([0.4, 0.4, 0.8, 0.8]), abs=1e-12
    )
    wrong = np.array([[[2.0, 1.0]], [[2.0, 1.0]]])  # swapped: scale 1 per frame, still wrong
    assert deb.per_frame_abs_rel(wrong, gt) == pytest.approx(np.mean([1.0, 0.5]))


def test_depth_error_bins_plot_is_written_atomically(tr, tmp_path) -> None:
    deb = tr["depth_error_bins"]
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 4, (3, 6, 8))
    rgb = rng.integers(0, 255, (3, 6, 8, 3), dtype=np.uint8)
    out = tmp_path / "errors.png"
    deb.plot_errors([(9000, rgb, gt, gt * 2), (9001, rgb, gt, gt[::-1])], [0, 2], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["errors.png"]  # no temp file left


def test_depth_error_bins_cli(tr, tmp_path, capsys) -> None:
    deb = tr["depth_error_bins"]
    out = tmp_path / "e.png"
    assert (
        deb.main(["--seeds", "9000", "--frames", "2", "--plot", str(out), "--plot-frames", "1"])
        == 0
    )
    text = capsys.readouterr().out
    assert "| 9000 |" in text and f"wrote {out}" in text and out.is_file()
    with pytest.raises(SystemExit) as e:
        deb.main(["--frames", "2", "--plot", str(out), "--plot-frames", "2"])
    assert e.value.code == 2
    assert "outside the stream's frames 0..1" in capsys.readouterr().err
