"""Scoring conventions: an oracle prediction (GT up to a similarity) scores perfectly."""

from __future__ import annotations

import numpy as np
import pytest

from memix.evaluation.runner import iter_stream
from memix.evaluation.scoring import (
    GroundTruth,
    Prediction,
    ScoringSettings,
    backproject,
    resize_to,
    score_prefix,
)


def _gt(path) -> GroundTruth:
    frames = list(iter_stream(str(path)))
    return GroundTruth(
        poses=np.stack([f.pose for f in frames]),
        depth=np.stack([f.depth for f in frames]),
        intrinsics=np.stack([f.intrinsics for f in frames]),
    )


def test_oracle_prediction_scores_perfectly(box_stream) -> None:
    gt = _gt(box_stream)
    n = gt.poses.shape[0]
    # The prediction lives in the first camera's frame at half the metric scale.
    s = 0.5
    to_cam1 = np.linalg.inv(gt.poses[0])
    poses = to_cam1 @ gt.poses
    poses[:, :3, 3] *= s
    world = backproject(gt.depth, gt.intrinsics, gt.poses)
    pts = world @ to_cam1[:3, :3].T + to_cam1[:3, 3]
    pred = Prediction(
        poses=poses, depth=s * gt.depth, pts_world=s * pts, conf=np.ones_like(gt.depth)
    )
    out = score_prefix(
        pred, gt, n, {"pose", "depth", "recon"}, ScoringSettings(recon_max_points=4000)
    )
    assert out["pose"]["ate"] == pytest.approx(0.0, abs=1e-6)
    assert out["pose"]["rpe_rot_deg"] == pytest.approx(0.0, abs=1e-4)
    assert out["pose"]["scale"] == pytest.approx(1 / s, rel=1e-6)
    assert out["depth"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert out["depth"]["scale"] == pytest.approx(1 / s, rel=1e-5)
    assert out["depth"]["delta_1"] == 1.0
    assert max(out["depth"]["per_frame_abs_rel"]) < 1e-6
    assert out["recon"]["acc"] < 1e-5 and out["recon"]["comp"] < 1e-5
    assert out["recon"]["nc"] > 0.99
    # A biased depth prediction is caught frame by frame.
    pred.depth = pred.depth * np.linspace(1.0, 2.0, n)[:, None, None]
    worse = score_prefix(pred, gt, n, {"depth"}, ScoringSettings())
    assert worse["depth"]["abs_rel"] > 0.1


def test_missing_ground_truth_is_skipped() -> None:
    pred = Prediction(np.tile(np.eye(4), (3, 1, 1)), np.ones((3, 4, 4)), None, np.ones((3, 4, 4)))
    out = score_prefix(
        pred, GroundTruth(None, None, None), 3, {"pose", "depth", "recon"}, ScoringSettings()
    )
    assert all("skipped" in out[t] for t in ("pose", "depth", "recon"))


def test_resize_to() -> None:
    x = np.arange(12, dtype=np.float32).reshape(1, 3, 4)
    assert resize_to(x, (3, 4)) is x
    y = resize_to(np.ones((2, 3, 4, 3), np.float32), (6, 8), mode="nearest")
    assert y.shape == (2, 6, 8, 3) and np.all(y == 1)


def test_center_crop_of_the_ground_truth(box_stream) -> None:
    from memix.evaluation.scoring import center_crop_box

    assert center_crop_box((48, 64), (224, 224)) == (0, 8, 48, 48)
    assert center_crop_box((64, 48), (16, 16)) == (8, 0, 48, 48)
    assert center_crop_box((48, 64), (384, 512)) == (0, 0, 48, 64)
    # An oracle that saw the centre-cropped 48x48 window scores perfectly.
    gt = _gt(box_stream)
    n = gt.poses.shape[0]
    pred_depth = 2.0 * gt.depth[:, :, 8:56]
    pred = Prediction(gt.poses, pred_depth, None, np.ones_like(pred_depth))
    out = score_prefix(pred, gt, n, {"depth"}, ScoringSettings())
    assert out["depth"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert out["depth"]["valid_pixels"] == n * 48 * 48
    refused = score_prefix(pred, gt, n, {"depth"}, ScoringSettings(gt_crop="none"))
    assert "--gt-crop center" in refused["depth"]["skipped"]
    # A stretching backbone: the whole frame is compared.
    pred.preprocessing = "resize"
    stretched = score_prefix(pred, gt, n, {"depth"}, ScoringSettings())
    assert stretched["depth"]["valid_pixels"] == n * 48 * 64


def test_detect_preprocessing() -> None:
    from memix.evaluation.scoring import detect_preprocessing

    rng = np.random.default_rng(0)
    img = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
    smooth = resize_to(resize_to(img[None].astype(np.float32), (12, 16)), (48, 64))[0]
    img = smooth.clip(0, 255).astype(np.uint8)
    stretched = resize_to(img[None].astype(np.float32), (16, 16), mode="bilinear")[0]
    cropped = resize_to(img[None, :, 8:56].astype(np.float32), (16, 16), mode="bilinear")[0]
    assert detect_preprocessing(img, stretched.round().astype(np.uint8)) == "resize"
    assert detect_preprocessing(img, cropped.round().astype(np.uint8)) == "center"
    assert detect_preprocessing(img, np.zeros((24, 32, 3), np.uint8)) == "resize"


def test_parse_options() -> None:
    from memix.evaluation.runner import parse_options

    assert parse_options(["crop=false", "size=512", "mode=cross"]) == {
        "crop": False,
        "size": 512,
        "mode": "cross",
    }
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_options(["crop"])


def test_several_depth_alignments(box_stream) -> None:
    gt = _gt(box_stream)
    n = gt.poses.shape[0]
    pred = Prediction(gt.poses, 0.5 * gt.depth + 0.1, None, np.ones_like(gt.depth))
    out = score_prefix(pred, gt, n, {"depth"}, ScoringSettings(depth_align="metric,scale&shift"))
    assert set(out) == {"depth", "depth@scale&shift"}
    assert out["depth"]["alignment"] == "metric" and out["depth"]["scale"] == 1.0
    assert out["depth@scale&shift"]["abs_rel"] < out["depth"]["abs_rel"]


def test_scoring_settings_take_numpy_numbers_and_store_builtins() -> None:
    """np.int64 / np.float32 (e.g. from a sweep grid) are valid and the settings stay
    JSON-serialisable (they are hashed into the eval fingerprint); booleans are not numbers."""
    import json

    from memix.errors import InputError

    s = ScoringSettings(
        recon_max_points=np.int64(5000), max_depth=np.float32(10.0), icp_threshold=np.float64(0.2)
    )
    assert s.recon_max_points == 5000 and type(s.recon_max_points) is int
    assert s.max_depth == 10.0 and type(s.max_depth) is float
    assert type(ScoringSettings(max_depth=70).max_depth) is int  # as given: same fingerprint
    assert json.loads(json.dumps(s.to_dict()))["recon_max_points"] == 5000
    with pytest.raises(InputError, match=r"--recon-max-points must be an integer ≥ 1, got True"):
        ScoringSettings(recon_max_points=True)
    with pytest.raises(InputError, match=r"--recon-max-points must be an integer ≥ 1, got 2\.5"):
        ScoringSettings(recon_max_points=2.5)
    with pytest.raises(InputError, match=r"--max-depth must be a finite number > 0, got '70'"):
        ScoringSettings(max_depth="70")


def _oracle(t: int = 4, h: int = 6, w: int = 8) -> tuple[Prediction, GroundTruth]:
    """A small exact prediction (in the first camera's frame) of a random-depth scene."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (t, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.1, (t, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(size=(t, 3))
    k = np.tile(np.array([[5.0, 0.0, 4.0], [0.0, 5.0, 3.0], [0.0, 0.0, 1.0]]), (t, 1, 1))
    depth = rng.uniform(1.0, 5.0, (t, h, w))
    to_cam1 = np.linalg.inv(poses[0])
    pts = backproject(depth, k, poses) @ to_cam1[:3, :3].T + to_cam1[:3, 3]
    pred = Prediction(to_cam1 @ poses, depth.copy(), pts, np.ones((t, h, w)))
    return pred, GroundTruth(poses, depth, k)


def test_infinite_ground_truth_depth_is_invalid_not_a_huge_depth() -> None:
    pred, gt = _oracle()
    gt.depth[0, 0, 0] = np.inf  # nan_to_num made this 1.8e308: Abs Rel 1e283, RMSE inf
    gt.depth[2, 1, 1] = np.nan
    out = score_prefix(
        pred, gt, 4, {"depth"}, ScoringSettings(max_depth=None, depth_align="metric")
    )
    assert out["depth"]["valid_pixels"] == 4 * 6 * 8 - 2
    assert out["depth"]["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert out["depth"]["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert max(out["depth"]["per_frame_abs_rel"]) == pytest.approx(0.0, abs=1e-12)


def test_unscorable_depth_and_recon_are_skipped_with_the_reason() -> None:
    """These used to raise out of score_prefix (failing the whole job, pose included), or score
    a NaN prediction on its finite pixels only."""
    pred, gt = _oracle()
    tasks = {"pose", "depth", "recon"}
    far = GroundTruth(gt.poses, gt.depth + 100.0, gt.intrinsics)  # all beyond --max-depth 70
    out = score_prefix(pred, far, 4, tasks, ScoringSettings())
    assert out["pose"]["ate"] == pytest.approx(0.0, abs=1e-9)
    assert out["depth"] == {
        "skipped": "first 4 frames: evaluate_depth: no valid ground-truth pixels (gt > 0 and "
        "below max_depth)"
    }
    empty = GroundTruth(gt.poses, np.zeros_like(gt.depth), gt.intrinsics)
    out = score_prefix(pred, empty, 4, tasks, ScoringSettings())
    assert out["recon"] == {
        "skipped": "first 4 frames: recon: no valid ground-truth depth pixel (finite and > 0)"
    }
    pred.depth[1, 2, 3] = np.nan
    pred.pts_world[3, 0, 1] = np.inf
    out = score_prefix(pred, gt, 4, tasks, ScoringSettings())
    assert out["depth"]["skipped"] == (
        "first 4 frames: evaluate_depth: the prediction is NaN or inf at 1 of the 192 valid GT "
        "pixels (the first at index (1, 2, 3)); scoring only the others would hide the failure"
    )
    assert out["recon"]["skipped"].startswith(
        "first 4 frames: recon: the predicted world points are NaN or inf at 1 of the 192 valid "
        "GT pixels (the first at index (3, 0, 1))"
    )
    assert "ate" in out["pose"]
    pred.depth[:] = 0.0
    out = score_prefix(pred, gt, 4, {"depth"}, ScoringSettings(depth_align="scale,metric"))
    assert out["depth"]["skipped"].startswith("first 4 frames: evaluate_depth: no 'scale' align")
    assert out["depth@metric"]["abs_rel"] == 1.0


def _plane(h: int = 8, w: int = 8) -> tuple[GroundTruth, np.ndarray]:
    """One frame of the plane z = 1 seen by an identity camera with f = 1 and the principal point
    at the grid centre: GT points (u - cx, v - cy, 1), also returned [h, w, 3] (the exact
    prediction, in the first camera's frame)."""
    k = np.array([[1.0, 0.0, (w - 1) / 2], [0.0, 1.0, (h - 1) / 2], [0.0, 0.0, 1.0]])
    gt = GroundTruth(np.eye(4)[None], np.ones((1, h, w)), k[None])
    return gt, backproject(gt.depth, gt.intrinsics, gt.poses)[0]


def test_recon_crop_scores_only_the_central_window() -> None:
    """8x8 plane, window 4 = rows and columns 2-5 (offsets ±0.5, ±1.5 from the centre). Inside,
    the prediction is off by ±0.1 in z; the 16 corner points (offsets ≥ 2.5 on both axes) are
    1000 away. Neither changes the median shift or scale (the corners stay above every median,
    the inside points below), so the alignment is the identity and the cropped Acc / Comp are
    exactly the inside error 0.1; the whole frame's are dominated by the corners."""
    gt, pts = _plane()
    a = np.abs(np.arange(8) - 3.5)
    inside = (a[:, None] < 2) & (a[None, :] < 2)
    corner = (a[:, None] > 2) & (a[None, :] > 2)
    sign = np.where(np.add.outer(np.arange(8), np.arange(8)) % 2 == 0, 1.0, -1.0)
    pts[..., 2] += np.where(inside, 0.1 * sign, 0.0) + np.where(corner, 1000.0 * sign, 0.0)
    pred = Prediction(np.eye(4)[None], pts[..., 2][None].copy(), pts[None], np.ones((1, 8, 8)))
    out = score_prefix(pred, gt, 1, {"recon"}, ScoringSettings(recon_crop=4))["recon"]
    assert out["num_pred"] == out["num_gt"] == 16
    for key in ("acc", "acc_median", "comp", "comp_median"):
        assert out[key] == pytest.approx(0.1, rel=1e-9), key
    whole = score_prefix(pred, gt, 1, {"recon"}, ScoringSettings(recon_crop=None))["recon"]
    assert whole["num_gt"] == 64 and whole["acc"] > 200
    # A window beyond the 8x8 grid is clamped to it: the whole frame.
    clamped = score_prefix(pred, gt, 1, {"recon"}, ScoringSettings(recon_crop=9))["recon"]
    assert clamped == whole


def test_recon_crop_comes_after_the_whole_frame_alignment() -> None:
    """Inside the window the prediction is exact; outside, its x and y are doubled. Over the
    whole frame the median scale is then 2x (the median distance is an outside point's), so the
    alignment halves every point: the inside points come out at half their offsets, 0.25 from
    the GT grid on each axis. Cropping before aligning would score the exact inside: 0."""
    gt, pts = _plane()
    a = np.abs(np.arange(8) - 3.5)
    outside = ~((a[:, None] < 2) & (a[None, :] < 2))
    pts[..., :2] *= np.where(outside, 2.0, 1.0)[..., None]
    pred = Prediction(np.eye(4)[None], np.ones((1, 8, 8)), pts[None], np.ones((1, 8, 8)))
    out = score_prefix(pred, gt, 1, {"recon"}, ScoringSettings(recon_crop=4))["recon"]
    # Every predicted point (±0.25 / ±0.75 on each axis) is 0.25 + 0.25 from a GT point.
    assert out["acc"] == pytest.approx(np.hypot(0.25, 0.25), rel=1e-9)
    # GT offsets 0.5 are 0.25 from the nearest prediction, GT offsets 1.5 are 0.75 from it.
    d = {0.5: 0.25, 1.5: 0.75}
    comp = np.mean([np.hypot(d[x], d[y]) for x in d for y in d])
    assert out["comp"] == pytest.approx(comp, rel=1e-9)


def test_recon_window_maps_the_prediction_grid_onto_the_gt_grid() -> None:
    from memix.evaluation.scoring import recon_window

    # The official window: cy ± 112, cx ± 112 of the 512x384 input.
    assert recon_window((384, 512), (384, 512), 224) == (slice(80, 304), slice(144, 368))
    # GT at 640x480: the same window scaled by 1.25 on both axes.
    assert recon_window((480, 640), (384, 512), 224) == (slice(100, 380), slice(180, 460))
    # Rows 2-5 and columns 2-5 of an 8x8 prediction on a 16x24 GT grid.
    assert recon_window((16, 24), (8, 8), 4) == (slice(4, 12), slice(6, 18))
    # Odd sides and sides round half up; clamped per axis; None is the whole frame.
    assert recon_window((7, 9), (7, 9), 3) == (slice(2, 5), slice(3, 6))
    assert recon_window((12, 15), (6, 10), 3) == (slice(4, 10), slice(6, 11))
    assert recon_window((48, 64), (48, 64), 224) == (slice(0, 48), slice(0, 64))
    assert recon_window((100, 300), (50, 300), 224) == (slice(0, 100), slice(38, 262))
    assert recon_window((48, 64), (16, 16), None) == (slice(0, 48), slice(0, 64))


def test_recon_crop_on_a_gt_grid_larger_than_the_prediction() -> None:
    """A 6x8 prediction scored on a 12x16 GT grid (upsampled, nearest): window 4 is rows 1-4 and
    columns 2-5 of the prediction, rows 2-9 and columns 4-11 of the GT (64 pixels per frame);
    invalid GT pixels in it are left out, and a window without valid pixel skips recon."""
    pred, small = _oracle()
    depth = np.repeat(np.repeat(small.depth, 2, axis=1), 2, axis=2)
    k = small.intrinsics.copy()
    k[:, :2] *= 2
    gt = GroundTruth(small.poses, depth, k)
    gt.depth[0, 2, 4] = 0.0  # inside the window: left out
    gt.depth[1, 0, 0] = 0.0  # outside: changes nothing in the count
    out = score_prefix(pred, gt, 4, {"recon"}, ScoringSettings(recon_crop=4))["recon"]
    assert out["num_gt"] == out["num_pred"] == 4 * 64 - 1
    whole = score_prefix(pred, gt, 4, {"recon"}, ScoringSettings(recon_crop=None))["recon"]
    assert whole["num_gt"] == 4 * 12 * 16 - 2
    gt.depth[:, 2:10, 4:12] = 0.0
    out = score_prefix(pred, gt, 4, {"recon", "pose"}, ScoringSettings(recon_crop=4))
    assert out["recon"] == {
        "skipped": "first 4 frames: recon: none of the 511 valid ground-truth pixels lies in the "
        "central window (recon_crop 4 of the 8x6 prediction: GT rows 2-9, columns 4-11)"
    }
    assert "ate" in out["pose"]


def test_recon_crop_values() -> None:
    import json

    from memix.errors import InputError

    assert ScoringSettings().recon_crop == 224  # the official mv_recon window
    assert ScoringSettings(recon_crop=None).recon_crop is None
    s = ScoringSettings(recon_crop=np.int64(112))
    assert s.recon_crop == 112 and type(s.recon_crop) is int
    assert json.loads(json.dumps(s.to_dict()))["recon_crop"] == 112
    for bad in (0, -224, True, np.bool_(True), 2.5, "224"):
        with pytest.raises(InputError, match=r"^--recon-crop must be an integer ≥ 1 \(pixels"):
            ScoringSettings(recon_crop=bad)
