"""Reconstruction metrics on point clouds with known offsets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from memix.metrics.recon import (
    estimate_normals,
    evaluate_recon,
    have_open3d,
    icp_refine,
    recon_metrics,
)


def _grid(n: int = 11, step: float = 0.1) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(n) * step, np.arange(n) * step, indexing="ij")
    return np.c_[xs.ravel(), ys.ravel(), np.zeros(n * n)]


def test_known_offset_plane() -> None:
    gt = _grid()
    pred = gt + np.array([0.0, 0.0, 0.01])
    m = recon_metrics(pred, gt)
    assert m.acc == pytest.approx(0.01) and m.acc_median == pytest.approx(0.01)
    assert m.comp == pytest.approx(0.01) and m.comp_median == pytest.approx(0.01)
    assert m.nc == pytest.approx(1.0) and m.nc_median == pytest.approx(1.0)
    assert (m.num_pred, m.num_gt) == (121, 121)


def test_partial_prediction_completeness() -> None:
    gt = _grid()
    pred = gt[gt[:, 0] <= 0.5 + 1e-9]  # columns x = 0 .. 0.5 only
    m = recon_metrics(pred, gt)
    assert m.acc == pytest.approx(0.0, abs=1e-12)
    # GT columns x = 0.6 .. 1.0 are 0.1 .. 0.5 away (11 points each), the other 66 are 0.
    expected = 11 * (0.1 + 0.2 + 0.3 + 0.4 + 0.5) / 121
    assert m.comp == pytest.approx(expected)
    assert m.comp_median == pytest.approx(0.0, abs=1e-12)


def test_normal_consistency_with_given_normals() -> None:
    pts = _grid(3)
    up = np.tile([0.0, 0.0, 1.0], (9, 1))
    tilted = np.tile([0.0, np.sin(np.pi / 3), np.cos(np.pi / 3)], (9, 1))
    m = recon_metrics(pts, pts, pred_normals=-tilted, gt_normals=up)  # sign is irrelevant
    assert m.nc == pytest.approx(0.5) and m.nc_median == pytest.approx(0.5)


def test_estimate_normals_on_sphere() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(2000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n = estimate_normals(v)
    assert np.median(np.abs(np.sum(n * v, axis=1))) > 0.99
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        estimate_normals(np.zeros((4, 2)))


def test_numpy_icp_recovers_small_rigid_offset() -> None:
    rng = np.random.default_rng(1)
    gt = rng.uniform(-1, 1, size=(3000, 3)) * np.array([1.0, 0.6, 0.3])
    r = Rotation.from_rotvec([0.02, -0.03, 0.01]).as_matrix()
    pred = gt @ r.T + np.array([0.02, -0.01, 0.015])
    t = icp_refine(pred, gt, threshold=0.1)
    np.testing.assert_allclose(pred @ t[:3, :3].T + t[:3, 3], gt, atol=1e-6)
    before = recon_metrics(pred, gt)
    after = evaluate_recon(pred, gt, icp="numpy")
    assert after.acc < 1e-6 < before.acc


def test_open3d_backend() -> None:
    if not have_open3d():
        with pytest.raises(ImportError, match=r"memix\[recon\]"):
            icp_refine(_grid(), _grid(), backend="open3d")
        pytest.skip("open3d (extra 'recon') not installed")
    gt = _grid()
    t = icp_refine(gt + 0.01, gt, backend="open3d")
    np.testing.assert_allclose(t[:3, 3], [-0.01, -0.01, -0.01], atol=1e-6)


def test_given_normals_are_checked_and_normalised() -> None:
    pts = _grid(3)
    up = np.tile([0.0, 0.0, 1.0], (9, 1))
    m = recon_metrics(pts, pts, pred_normals=3.0 * up, gt_normals=up)  # it gave NC = 3
    assert m.nc == pytest.approx(1.0) and m.nc_median == pytest.approx(1.0)
    bad = up.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match=r"^gt_normals contain NaN or inf"):  # it gave NC = NaN
        recon_metrics(pts, pts, pred_normals=up, gt_normals=bad)
    bad[4] = 0.0
    with pytest.raises(
        ValueError, match=r"^pred_normals: 1 normals are zero vectors \(first at row 4"
    ):
        recon_metrics(pts, pts, pred_normals=bad, gt_normals=up)
    with pytest.raises(ValueError, match=r"^pred_normals must match their points: got \(9, 2\)"):
        recon_metrics(pts, pts, pred_normals=up[:, :2], gt_normals=up)


def test_numpy_icp_stops_on_collinear_correspondences() -> None:
    line = np.c_[np.arange(10.0) * 0.05, np.zeros(10), np.zeros(10)]
    t = icp_refine(line + np.array([0.0, 0.01, 0.0]), line)  # it raised from inside umeyama
    np.testing.assert_array_equal(t, np.eye(4))
