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
