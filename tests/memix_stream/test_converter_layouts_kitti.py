"""The KITTI converter on hand-built copies of its published layouts (raw drive, odometry,
depth selection) with known values; see test_converter_layouts.py for the conventions."""

from __future__ import annotations

import numpy as np
import pytest

import memix_stream as ms
from memix_stream.convert import ConvertError, convert_dataset

from .conftest import RED, depth_map, rigid_pose, summary_line, write_depth16, write_rgb

# ---------------------------------------------------------------- KITTI

P2 = (  # P_rect_02 / P2 of drive 2011_09_26 (rectified left colour camera)
    "7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 "
    "0 0 1 2.745884e-03"
)
P3 = (
    "7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 "
    "0 0 1 2.729905e-03"
)
KW, KH = 1242, 375


def _p(text):
    return np.array([float(v) for v in text.split()]).reshape(3, 4)


def _drive(tmp_path, cams=("image_02",), calib=True, depth=True):
    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0002_sync"
    stamps = ["2011-09-26 13:02:25.964389445", "2011-09-26 13:02:26.074377574"]
    for cam in cams:
        (drive / cam / "data").mkdir(parents=True)
        (drive / cam / "timestamps.txt").write_text("\n".join(stamps) + "\n")
        for i in (0, 1):
            write_rgb(drive / cam / "data" / f"{i:010d}.png", KW, KH, red_at=(i, 3))
        if depth:
            ddir = drive / "proj_depth" / "groundtruth" / cam
            ddir.mkdir(parents=True)
            write_depth16(ddir / "0000000001.png", depth_map(KH, KW, 256, metres=20.0))
    if calib:
        (drive.parent / "calib_cam_to_cam.txt").write_text(
            f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n"
            f"P_rect_02: {P2}\nP_rect_03: {P3}\n"
        )
    return drive


def test_kitti_raw_given_as_dot_keeps_its_calibration(tmp_path, monkeypatch):
    """``parent of .`` is ``.``: the date folder's calibration used to be lost."""
    drive = _drive(tmp_path)
    monkeypatch.chdir(drive)
    log = convert_dataset("kitti", ".", tmp_path / "k.mcap")
    assert log.warnings == []
    assert "image 2/2, depth 1/2, pose 0/2, intrinsics 2/2" in summary_line(log)
    with ms.open(tmp_path / "k.mcap") as s:
        fr = list(s)
        assert s.metadata["sequence"] == "2011_09_26_drive_0002_sync"
    assert fr[1].intrinsics.tolist() == _p(P2)[:, :3].tolist()
    assert fr[0].depth is None and fr[1].depth[1, 2] == 1.0 and fr[1].depth[0, 0] == 0.0
    assert fr[1].depth[3, 3] == 20.0 and tuple(fr[1].image[1, 3]) == RED


def test_kitti_missing_calibration_and_empty_depth_folder(tmp_path):
    drive = _drive(tmp_path, calib=False)
    log = convert_dataset("kitti", drive, tmp_path / "a.mcap")
    (w,) = log.warnings
    assert w.startswith(str(drive.parent / "calib_cam_to_cam.txt") + ": not found")
    assert "intrinsics 0/2" in summary_line(log)
    with pytest.raises(ConvertError, match=r"calib_cam_to_cam\.txt: not found.*\(--strict\)"):
        convert_dataset("kitti", drive, tmp_path / "b.mcap", strict=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no depth here")
    with pytest.raises(ConvertError, match=r"empty: holds no depth map named like the image_02"):
        convert_dataset("kitti", drive, tmp_path / "c.mcap", depth=str(empty))
    with pytest.raises(ConvertError, match="not a directory"):
        convert_dataset("kitti", drive, tmp_path / "c.mcap", depth=str(tmp_path / "nope"))
    # --depth may name the annotated drive folder (data_depth_annotated/<split>/<drive>)
    ann = tmp_path / "data_depth_annotated" / "train" / drive.name
    (drive / "proj_depth").rename(tmp_path / "moved")
    ann.mkdir(parents=True)
    (tmp_path / "moved").rename(ann / "proj_depth")
    log = convert_dataset("kitti", drive, tmp_path / "d.mcap", depth=str(ann))
    assert "depth 1/2" in summary_line(log)
    log = convert_dataset("kitti", drive, tmp_path / "e.mcap")
    assert any("proj_depth/groundtruth/image_02: not found" in w for w in log.warnings)


def test_kitti_right_camera(tmp_path):
    drive = _drive(tmp_path, cams=("image_02", "image_03"))
    convert_dataset("kitti", drive, tmp_path / "r.mcap", camera="image_03")
    with ms.open(tmp_path / "r.mcap") as s:
        assert s.metadata["camera"] == "image_03"
        assert s[0].intrinsics.tolist() == _p(P3)[:, :3].tolist()
        assert s[1].depth is not None


def test_kitti_odometry_poses_are_the_colour_cameras(tmp_path):
    seq = tmp_path / "dataset" / "sequences" / "05"
    (seq / "image_2").mkdir(parents=True)
    for i in range(3):
        write_rgb(seq / "image_2" / f"{i:06d}.png", KW, KH, red_at=(0, i))
    (seq / "times.txt").write_text("0.000000e+00\n1.036223e-01\n2.072496e-01\n")
    (seq / "calib.txt").write_text(f"P0: {P2}\nP1: {P3}\nP2: {P2}\nP3: {P3}\nTr: {P2}\n")
    poses = [rigid_pose(5.0 * i, (i, 0.1, 2.0 * i)) for i in range(3)]
    (tmp_path / "dataset" / "poses").mkdir()
    (tmp_path / "dataset" / "poses" / "05.txt").write_text(
        "".join(" ".join(f"{v:.17g}" for v in p[:3].ravel()) + "\n" for p in poses)
    )
    log = convert_dataset("kitti", tmp_path / "dataset", tmp_path / "o.mcap", sequence="5")
    assert log.warnings == [] and "image 3/3, depth 0/3, pose 3/3, intrinsics 3/3" in summary_line(
        log
    )
    with ms.open(tmp_path / "o.mcap") as s:
        fr = list(s)
        assert s.metadata["layout"] == "odometry" and s.metadata["sequence"] == "05"
    assert [f.timestamp_ns for f in fr] == [0, 103_622_300, 207_249_600]
    assert tuple(fr[2].image[0, 2]) == RED
    k = _p(P2)[:, :3]
    assert fr[0].intrinsics.tolist() == k.tolist()
    t2 = np.linalg.solve(k, _p(P2)[:, 3])  # cam2 sits at -t2 in cam0's frame
    for f, p in zip(fr, poses):
        want = p.copy()
        want[:3, 3] = p[:3, 3] - p[:3, :3] @ t2
        np.testing.assert_allclose(f.pose, want, atol=1e-9)
    assert abs(t2[0] - 0.06) < 1e-3  # cam2 is about 6 cm left of cam0 (KITTI setup)
    # a test sequence (no poses/NN.txt) warns naming the file
    (tmp_path / "dataset" / "poses" / "05.txt").unlink()
    log = convert_dataset("kitti", seq, tmp_path / "p.mcap")
    assert log.warnings[0].startswith(str(tmp_path / "dataset" / "poses" / "05.txt"))
    with pytest.raises(ConvertError, match="--sequence picks one"):
        convert_dataset("kitti", tmp_path / "dataset", tmp_path / "q.mcap")
    (seq / "calib.txt").unlink()  # without calib.txt: no K, and the poses cannot be moved
    log = convert_dataset("kitti", seq, tmp_path / "r.mcap")
    assert [w.split(":")[0] for w in log.warnings] == [
        str(seq / "calib.txt"),
        str(tmp_path / "dataset" / "poses" / "05.txt"),
    ]


def test_kitti_depth_selection_folder(tmp_path):
    root = tmp_path / "depth_selection" / "val_selection_cropped"
    for d in ("image", "groundtruth_depth", "intrinsics", "velodyne_raw"):
        (root / d).mkdir(parents=True)
    k = np.array([[721.5377, 0, 596.5593], [0, 721.5377, 149.854], [0, 0, 1]])
    for drive in ("2011_09_26_drive_0002_sync", "2011_09_26_drive_0005_sync"):
        for n in (5, 10, 25):
            stem = f"{drive}_image_{n:010d}_image_02"
            write_rgb(root / "image" / f"{stem}.png", 1216, 352, red_at=(2, n))
            np.savetxt(root / "intrinsics" / f"{stem}.txt", k.ravel()[None], fmt="%.6f")
            gt = f"{drive}_groundtruth_depth_{n:010d}_image_02.png"
            write_depth16(root / "groundtruth_depth" / gt, depth_map(352, 1216, 256, metres=n))
    log = convert_dataset("kitti", root, tmp_path / "a.mcap", sequence="2011_09_26_drive_0005_sync")
    assert log.warnings == [] and "image 3/3, depth 3/3, pose 0/3, intrinsics 3/3" in summary_line(
        log
    )
    with ms.open(tmp_path / "a.mcap") as s:
        fr = list(s)
        assert s.metadata["sequence"] == "2011_09_26_drive_0005_sync"
    assert [f.timestamp_ns for f in fr] == [500_000_000, 1_000_000_000, 2_500_000_000]
    assert [f.depth[5, 5] for f in fr] == [5.0, 10.0, 25.0] and fr[0].depth[0, 0] == 0.0
    assert tuple(fr[2].image[2, 25]) == RED
    np.testing.assert_allclose(fr[0].intrinsics, k, atol=1e-6)
    log = convert_dataset("kitti", root, tmp_path / "b.mcap")
    assert any("2 drives, converting the first" in w for w in log.warnings)
    # the anonymous test folder: no ground truth
    test = tmp_path / "depth_selection" / "test_depth_prediction_anonymous"
    for d in ("image", "intrinsics"):
        (test / d).mkdir(parents=True)
    for i in range(2):
        write_rgb(test / "image" / f"{i:010d}.png", 1216, 352)
        np.savetxt(test / "intrinsics" / f"{i:010d}.txt", k.ravel()[None])
    log = convert_dataset("kitti", test, tmp_path / "c.mcap")
    assert any("groundtruth_depth" in w and "no depth" in w for w in log.warnings)
    assert "depth 0/2, pose 0/2, intrinsics 2/2" in summary_line(log)


def test_kitti_gathered_drive_named_without_its_camera_suffix(tmp_path):
    root = tmp_path / "val_selection_cropped"
    for drive in ("2011_09_26_drive_0002_sync_02", "2011_09_26_drive_0005_sync_02"):
        (root / "image_gathered" / drive).mkdir(parents=True)
        (root / "groundtruth_depth_gathered" / drive).mkdir(parents=True)
        write_rgb(root / "image_gathered" / drive / "0000000005.png", 1216, 352)
        write_depth16(
            root / "groundtruth_depth_gathered" / drive / "0000000005.png",
            depth_map(352, 1216, 256),
        )
    log = convert_dataset("kitti", root, tmp_path / "a.mcap", sequence="2011_09_26_drive_0005_sync")
    with ms.open(tmp_path / "a.mcap") as s:
        assert s.metadata["sequence"] == "2011_09_26_drive_0005_sync_02"
    assert [w.split(":")[0] for w in log.warnings] == [str(root)]  # no calibration: named
    assert "depth 1/1, pose 0/1, intrinsics 0/1" in summary_line(log)
    with pytest.raises(ConvertError, match=r"image_gathered: no image_03 drive folders"):
        convert_dataset("kitti", root, tmp_path / "b.mcap", camera="image_03")
