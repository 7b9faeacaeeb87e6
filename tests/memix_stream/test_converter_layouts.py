"""Converters on hand-built copies of the datasets' published layouts, with known values.

Each fixture has real image sizes (so the published K fits), depth in the dataset's units with
an invalid pixel, a non-identity camera-to-world pose, a pure-red pixel and a frame order the
file listing does not give; the stream must read back exactly those values. Warnings (and
``strict`` failures) are checked for every kind a layout can lack.
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

import memix_stream as ms
from memix_stream import plugin
from memix_stream.convert import ConvertError, ConvertWarning, convert, convert_dataset
from memix_stream.convert.calibration import rescale_intrinsics
from memix_stream.convert.common import seconds_to_ns

RED = (255, 0, 0)


def _png(path, w, h, red_at=(0, 0), fill=(40, 80, 120), fmt="PNG"):
    """A w×h RGB image of one colour with a pure-red pixel at ``red_at`` = (row, col)."""
    a = np.empty((h, w, 3), np.uint8)
    a[:] = fill
    r, c = red_at
    if fmt == "JPEG":  # JPEG is lossy: a red 16×16 block keeps its centre pure enough
        a[r : r + 16, c : c + 16] = RED
    else:
        a[r, c] = RED
    Image.fromarray(a).save(path, format=fmt, quality=95)
    return a


def _depth16(path, arr):
    Image.fromarray(np.asarray(arr, dtype=np.uint16)).save(path)


def _depth_map(h, w, unit, metres=1.5, invalid=0):
    """uint16 depth: ``metres`` everywhere, 1 m at (1, 2), ``invalid`` at (0, 0)."""
    d = np.full((h, w), round(metres * unit), np.int64)
    d[1, 2] = unit
    d[0, 0] = invalid
    return d


def _pose(angle_deg=30.0, t=(1.0, -2.0, 0.5)):
    p = np.eye(4)
    p[:3, :3] = Rotation.from_euler("zyx", [angle_deg, 10, -5], degrees=True).as_matrix()
    p[:3, 3] = t
    return p


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="memix")
    plugin.register_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def _summary(log) -> str:
    (line,) = log.summary()
    return line


# ---------------------------------------------------------------- TUM


def _tum(seq, w=640, h=480, with_depth=True, with_gt=True):
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_ts = ["1305031102.175304", "1305031102.211214"]
    for i, t in enumerate(rgb_ts):
        _png(seq / "rgb" / f"{t}.png", w, h, red_at=(i, 5))
        _depth16(seq / "depth" / f"{t}.png", _depth_map(h, w, 5000))
    hdr = "# color images\n# file: 'x.bag'\n# timestamp filename\n"
    # listed newest first: the stream must still be in time order
    (seq / "rgb.txt").write_text(hdr + "".join(f"{t} rgb/{t}.png\n" for t in rgb_ts[::-1]))
    if with_depth:
        (seq / "depth.txt").write_text(hdr + "".join(f"{t} depth/{t}.png\n" for t in rgb_ts))
    if with_gt:
        q = Rotation.from_matrix(_pose()[:3, :3]).as_quat()  # x y z w
        (seq / "groundtruth.txt").write_text(
            "# timestamp tx ty tz qx qy qz qw\n"
            + "".join(f"{t} 1.0 -2.0 0.5 {' '.join(repr(float(v)) for v in q)}\n" for t in rgb_ts)
        )
    return rgb_ts


def test_tum_known_values_and_summary(tmp_path):
    seq = tmp_path / "rgbd_dataset_freiburg3_walking_xyz"
    ts = _tum(seq)
    out = tmp_path / "t.mcap"
    log = convert_dataset("tum", seq, out)
    assert log.warnings == []
    assert _summary(log).startswith(
        f"{out}: 2 frames: image 2/2, depth 2/2, pose 2/2, intrinsics 2/2"
    )
    with ms.open(out) as s:
        fr = list(s)
    assert [f.timestamp_ns for f in fr] == [seconds_to_ns(t) for t in ts]
    assert tuple(fr[0].image[0, 5]) == RED and tuple(fr[1].image[1, 5]) == RED
    assert fr[0].depth[1, 2] == 1.0 and fr[0].depth[0, 0] == 0.0 and fr[0].depth[5, 5] == 1.5
    np.testing.assert_allclose(fr[1].pose, _pose(), atol=1e-12)
    assert fr[0].intrinsics.tolist() == [[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1]]


def test_tum_without_a_camera_name_warns_and_strict_fails(tmp_path, capsys):
    """Issue 26.4 / 30.1: a folder not named like a TUM sequence silently had no intrinsics."""
    seq = tmp_path / "my_capture"
    _tum(seq, w=64, h=48)
    with pytest.warns(ConvertWarning, match=r"my_capture: no intrinsics: .*--intrinsics"):
        assert convert("tum", seq, tmp_path / "a.mcap") == 2
    with pytest.raises(ConvertError, match=r"no intrinsics.*\(--strict\)"):
        convert("tum", seq, tmp_path / "b.mcap", strict=True)
    assert not (tmp_path / "b.mcap").exists()
    assert _run(["stream", "convert", "tum", str(seq), str(tmp_path / "c.mcap")]) == 0
    o = capsys.readouterr()
    assert "warning:" in o.err and "--intrinsics" in o.err
    assert "image 2/2, depth 2/2, pose 2/2, intrinsics 0/2" in o.out
    assert _run(["stream", "convert", "tum", str(seq), str(tmp_path / "d.mcap"), "--strict"]) == 1
    assert "--strict" in capsys.readouterr().err and not (tmp_path / "d.mcap").exists()
    log = convert_dataset("tum", seq, tmp_path / "e.mcap", intrinsics="50,50,31.5,23.5")
    assert log.warnings == [] and "intrinsics 2/2" in _summary(log)


def test_tum_through_a_symlink_keeps_the_links_camera_name(tmp_path):
    real = tmp_path / "download_1234"
    _tum(real)
    link = tmp_path / "rgbd_dataset_freiburg2_xyz"
    link.symlink_to(real, target_is_directory=True)
    log = convert_dataset("tum", link, tmp_path / "a.mcap")
    assert log.warnings == []
    with ms.open(tmp_path / "a.mcap") as s:
        assert s[0].intrinsics[0, 0] == 520.9 and s.metadata["sequence"] == link.name


def test_tum_missing_depth_and_ground_truth_lists_are_named(tmp_path):
    seq = tmp_path / "rgbd_dataset_freiburg1_desk"
    _tum(seq, with_depth=False, with_gt=False)
    log = convert_dataset("tum", seq, tmp_path / "a.mcap")
    assert [w.split(":")[0] for w in log.warnings] == [
        str(seq / "depth.txt"),
        str(seq / "groundtruth.txt"),
    ]
    assert "depth 0/2, pose 0/2, intrinsics 2/2" in _summary(log)


def test_a_k_that_does_not_fit_the_images_is_said(tmp_path):
    """fr3's K on 64×48 images: the principal point (320.1, 247.6) is outside them."""
    seq = tmp_path / "rgbd_dataset_freiburg3_sitting_xyz"
    _tum(seq, w=64, h=48)
    log = convert_dataset("tum", seq, tmp_path / "a.mcap")
    (w,) = log.warnings
    assert "principal point (320.1, 247.6) lies outside the 64x48 images" in w
    assert "641x496" in w and "--intrinsics" in w
    with pytest.raises(ConvertError, match="outside the 64x48"):
        convert_dataset("tum", seq, tmp_path / "b.mcap", strict=True)


def test_implausible_focal_length_is_warned(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    _png(d / "a.png", 64, 48)
    log = convert_dataset("images", d, tmp_path / "a.mcap", intrinsics="2,2,31.5,23.5")
    assert len(log.warnings) == 2 and all("field of view" in w for w in log.warnings)
    log = convert_dataset("images", d, tmp_path / "b.mcap", intrinsics="60,60,31.5,23.5")
    assert log.warnings == [] and "K checked against 64x48: fits" in _summary(log)
    with pytest.warns(ConvertWarning, match="no calibration"):
        convert("images", d, tmp_path / "c.mcap")


# ---------------------------------------------------------------- 7-Scenes


def _seq7(seq, n=2, proj=True):
    seq.mkdir(parents=True)
    for i in range(n):
        _png(seq / f"frame-{i:06d}.color.png", 640, 480, red_at=(i, 7))
        d = _depth_map(480, 640, 1000, invalid=0 if proj else 65535)
        _depth16(seq / f"frame-{i:06d}.depth{'.proj' if proj else ''}.png", d)
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", _pose(10.0 * i))


def test_7scenes_scene_folder_one_stream_per_sequence(tmp_path, monkeypatch):
    scene = tmp_path / "chess"
    for name in ("seq-01", "seq-02", "seq-03"):
        _seq7(scene / name)
    (scene / "TestSplit.txt").write_text("sequence2\nsequence3\n")
    out = tmp_path / "out"
    log = convert_dataset("7scenes", scene, out)
    assert sorted(p.name for p in out.iterdir()) == ["seq-01.mcap", "seq-02.mcap", "seq-03.mcap"]
    assert log.frames == 6 and len(log.summary()) == 3 and log.warnings == []
    with ms.open(out / "seq-02.mcap") as s:
        fr = list(s)
        assert s.metadata["sequence"] == "chess/seq-02"
    assert [f.timestamp_ns for f in fr] == [0, 33_333_333]
    assert tuple(fr[1].image[1, 7]) == RED
    assert fr[0].depth[1, 2] == 1.0 and fr[0].depth[0, 0] == 0.0
    np.testing.assert_allclose(fr[1].pose, _pose(10.0), atol=1e-12)
    assert fr[0].intrinsics.tolist() == [[525.0, 0, 320.0], [0, 525.0, 240.0], [0, 0, 1]]
    log = convert_dataset("7scenes", scene, tmp_path / "test", split="test")
    assert sorted(p.name for p in (tmp_path / "test").iterdir()) == ["seq-02.mcap", "seq-03.mcap"]
    convert_dataset("7scenes", scene, tmp_path / "one", sequence="1")
    assert [p.name for p in (tmp_path / "one").iterdir()] == ["seq-01.mcap"]
    with pytest.raises(ConvertError, match=r"seq-09 not found \(have seq-01, seq-02, seq-03\)"):
        convert_dataset("7scenes", scene, tmp_path / "x", sequence="9")
    with pytest.raises(ConvertError, match="OUT must be a directory"):
        convert_dataset("7scenes", scene, tmp_path / "x.mcap")
    monkeypatch.chdir(scene / "seq-01")  # "." must still name the scene and sequence
    convert_dataset("7scenes", ".", tmp_path / "dot.mcap")
    with ms.open(tmp_path / "dot.mcap") as s:
        assert s.metadata["sequence"] == "chess/seq-01"


def test_7scenes_raw_depth_names_the_depth_camera_and_missing_parts(tmp_path):
    seq = tmp_path / "heads" / "seq-01"
    _seq7(seq, n=3, proj=False)
    (seq / "frame-000002.pose.txt").unlink()
    log = convert_dataset("7scenes", seq, tmp_path / "a.mcap")
    assert any("1 frame(s) have no .pose.txt" in w for w in log.warnings)
    assert "depth 3/3, pose 2/3" in _summary(log) and "not registered" in _summary(log)
    with ms.open(tmp_path / "a.mcap") as s:
        m = s.metadata
        assert s[0].depth[0, 0] == 0.0  # 65535 = invalid
    assert m["depth_registered"] == "false" and m["poses_missing"] == "1"
    assert m["depth_intrinsics"] == "585 0 320 0 585 240 0 0 1"
    assert "depth camera" in m["depth_intrinsics_note"]
    with pytest.raises(ConvertError, match=r"have no \.pose\.txt.*\(--strict\)"):
        convert_dataset("7scenes", seq, tmp_path / "b.mcap", strict=True)
    for p in seq.glob("*.depth.png"):
        p.unlink()
    log = convert_dataset("7scenes", seq, tmp_path / "c.mcap")
    assert any("the stream has no depth" in w for w in log.warnings)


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
            _png(drive / cam / "data" / f"{i:010d}.png", KW, KH, red_at=(i, 3))
        if depth:
            ddir = drive / "proj_depth" / "groundtruth" / cam
            ddir.mkdir(parents=True)
            _depth16(ddir / "0000000001.png", _depth_map(KH, KW, 256, metres=20.0))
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
    assert "image 2/2, depth 1/2, pose 0/2, intrinsics 2/2" in _summary(log)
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
    assert "intrinsics 0/2" in _summary(log)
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
    assert "depth 1/2" in _summary(log)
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
        _png(seq / "image_2" / f"{i:06d}.png", KW, KH, red_at=(0, i))
    (seq / "times.txt").write_text("0.000000e+00\n1.036223e-01\n2.072496e-01\n")
    (seq / "calib.txt").write_text(f"P0: {P2}\nP1: {P3}\nP2: {P2}\nP3: {P3}\nTr: {P2}\n")
    poses = [_pose(5.0 * i, (i, 0.1, 2.0 * i)) for i in range(3)]
    (tmp_path / "dataset" / "poses").mkdir()
    (tmp_path / "dataset" / "poses" / "05.txt").write_text(
        "".join(" ".join(f"{v:.17g}" for v in p[:3].ravel()) + "\n" for p in poses)
    )
    log = convert_dataset("kitti", tmp_path / "dataset", tmp_path / "o.mcap", sequence="5")
    assert log.warnings == [] and "image 3/3, depth 0/3, pose 3/3, intrinsics 3/3" in _summary(log)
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
            _png(root / "image" / f"{stem}.png", 1216, 352, red_at=(2, n))
            np.savetxt(root / "intrinsics" / f"{stem}.txt", k.ravel()[None], fmt="%.6f")
            gt = f"{drive}_groundtruth_depth_{n:010d}_image_02.png"
            _depth16(root / "groundtruth_depth" / gt, _depth_map(352, 1216, 256, metres=n))
    log = convert_dataset("kitti", root, tmp_path / "a.mcap", sequence="2011_09_26_drive_0005_sync")
    assert log.warnings == [] and "image 3/3, depth 3/3, pose 0/3, intrinsics 3/3" in _summary(log)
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
        _png(test / "image" / f"{i:010d}.png", 1216, 352)
        np.savetxt(test / "intrinsics" / f"{i:010d}.txt", k.ravel()[None])
    log = convert_dataset("kitti", test, tmp_path / "c.mcap")
    assert any("groundtruth_depth" in w and "no depth" in w for w in log.warnings)
    assert "depth 0/2, pose 0/2, intrinsics 2/2" in _summary(log)


# ---------------------------------------------------------------- ScanNet

KC = np.array([[1170.187988, 0, 647.75], [0, 1170.187988, 483.75], [0, 0, 1]])
KD = np.array([[571.623718, 0, 319.5], [0, 571.623718, 239.5], [0, 0, 1]])


def _k4(k):
    m = np.eye(4)
    m[:3, :3] = k
    return m


def _scannet_export(scene, frames=(0, 10, 20), size=(1296, 968), info=None):
    for d in ("color", "depth", "pose", "intrinsic"):
        (scene / d).mkdir(parents=True)
    np.savetxt(scene / "intrinsic" / "intrinsic_color.txt", _k4(KC))
    np.savetxt(scene / "intrinsic" / "intrinsic_depth.txt", _k4(KD))
    for i, n in enumerate(frames):
        _png(scene / "color" / f"{n}.jpg", *size, red_at=(16 * i, 0), fmt="JPEG")
        _depth16(scene / "depth" / f"{n}.png", _depth_map(480, 640, 1000))
        np.savetxt(scene / "pose" / f"{n}.txt", _pose(3.0 * n))
    if info is not None:
        (scene / f"{scene.name}.txt").write_text(info)


def test_scannet_frame_skip_export_times_come_from_frame_numbers(tmp_path, monkeypatch):
    scene = tmp_path / "scene0000_00"
    _scannet_export(scene, frames=(0, 10, 20, 2))
    (scene / "pose" / "10.txt").unlink()
    log = convert_dataset("scannet", scene, tmp_path / "a.mcap")
    (w,) = log.warnings
    assert w.startswith(str(scene / "pose" / "10.txt")) and "1 of 4 frames have no pose" in w
    assert "image 4/4, depth 4/4, pose 3/4, intrinsics 4/4" in _summary(log)
    with ms.open(tmp_path / "a.mcap") as s:
        fr = list(s)
        m = s.metadata
    period = 33_333_333
    assert [f.timestamp_ns for f in fr] == [0, 2 * period, 10 * period, 20 * period]
    assert fr[2].pose is None and m["poses_missing"] == "1"
    np.testing.assert_allclose(fr[3].pose, _pose(60.0), atol=1e-12)
    assert fr[0].intrinsics.tolist() == KC.tolist()  # 1296x968: K fits as given
    assert fr[1].depth[1, 2] == 1.0 and fr[1].depth[0, 0] == 0.0 and fr[1].depth.shape == (480, 640)
    for f, row in zip(fr, (0, 48, 16, 32)):  # frames 0, 2, 10, 20 were written 1st, 4th, …
        r, g, b = (int(v) for v in f.image[row + 8, 8])
        assert r > 240 and g < 16 and b < 16  # the red block (JPEG: nearly pure)
    assert m["depth_intrinsics"] == " ".join(f"{v:.17g}" for v in KD.ravel())
    assert m["depth_size"] == "640x480" and "depth camera" in m["depth_intrinsics_note"]
    with pytest.raises(ConvertError, match=r"pose/10\.txt: not found.*\(--strict\)"):
        convert_dataset("scannet", scene, tmp_path / "b.mcap", strict=True)
    for n in (0, 2, 10, 20):  # names that are not frame numbers: natural order, positions
        for d, ext in (("color", "jpg"), ("depth", "png"), ("pose", "txt")):
            if (scene / d / f"{n}.{ext}").exists():
                (scene / d / f"{n}.{ext}").rename(scene / d / f"frame_{n}.{ext}")
    with ms.open(convert_dataset("scannet", scene, tmp_path / "p.mcap").streams[0].out) as s:
        assert [f.timestamp_ns for f in s] == [0, period, 2 * period, 3 * period]
        assert "positions" in s.metadata["frame_numbers"]
    monkeypatch.chdir(scene)  # "." used to be recorded as an empty sequence name
    convert_dataset("scannet", ".", tmp_path / "c.mcap")
    with ms.open(tmp_path / "c.mcap") as s:
        assert s.metadata["sequence"] == "scene0000_00"


@pytest.mark.parametrize("info", [None, "colorWidth = 1296\ncolorHeight = 968\n"])
def test_scannet_resized_colour_gets_a_rescaled_k(tmp_path, info):
    """A 640x480 colour export kept the 1296x968 K (cx 647.75 beyond the image width)."""
    scene = tmp_path / "scene0001_00"
    _scannet_export(scene, frames=(0,), size=(640, 480), info=info)
    log = convert_dataset("scannet", scene, tmp_path / "a.mcap")
    assert log.warnings == []
    assert "color K rescaled from 1296x968" in _summary(log)
    with ms.open(tmp_path / "a.mcap") as s:
        k = s[0].intrinsics
    want = rescale_intrinsics(KC, (1296, 968), (640, 480))
    np.testing.assert_allclose(k, want, rtol=0, atol=1e-12)
    assert k[0, 2] == pytest.approx((647.75 + 0.5) * 640 / 1296 - 0.5)
    assert 0 < k[0, 2] < 640 and 0 < k[1, 2] < 480


def test_scannet_k_that_fits_no_known_size_is_refused_naming_both(tmp_path):
    scene = tmp_path / "scene0002_00"
    _scannet_export(scene, frames=(0,), size=(640, 480))
    k = KC.copy()
    k[:2, 2] *= 1.4  # a principal point of neither these images nor ScanNet's sensor
    np.savetxt(scene / "intrinsic" / "intrinsic_color.txt", _k4(k))
    with pytest.raises(
        ConvertError,
        match=r"intrinsic_color\.txt: .* 1815x1356 image, but the color images are 640x480",
    ):
        convert_dataset("scannet", scene, tmp_path / "a.mcap")
    assert not (tmp_path / "a.mcap").exists()
    log = convert_dataset("scannet", scene, tmp_path / "b.mcap", intrinsics="500,500,319.5,239.5")
    assert log.warnings == []


def _pgm16(path, arr):
    """A binary 16-bit PGM (P5, maxval 65535, big-endian samples, as the format defines)."""
    a = np.asarray(arr, dtype=">u2")
    path.write_bytes(f"P5\n{a.shape[1]} {a.shape[0]}\n65535\n".encode() + a.tobytes())


def test_scannet_cpp_sensreader_output(tmp_path):
    scene = tmp_path / "scene0003_00"
    scene.mkdir()
    kc4 = " ".join(repr(float(v)) for v in _k4(KC).ravel())
    kd4 = " ".join(repr(float(v)) for v in _k4(KD).ravel())
    (scene / "_info.txt").write_text(
        "m_versionNumber = 4\nm_sensorName = StructureSensor\nm_colorWidth = 1296\n"
        "m_colorHeight = 968\nm_depthWidth = 640\nm_depthHeight = 480\nm_depthShift = 1000\n"
        f"m_calibrationColorIntrinsic = {kc4}\n"
        "m_calibrationColorExtrinsic = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n"
        f"m_calibrationDepthIntrinsic = {kd4}\n"
        "m_calibrationDepthExtrinsic = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\nm_frames.size = 2\n"
    )
    for i in (1, 0):
        _png(scene / f"frame-{i:06d}.color.jpg", 1296, 968, fmt="JPEG")
        _pgm16(scene / f"frame-{i:06d}.depth.pgm", _depth_map(480, 640, 1000, metres=2.0 + i))
        np.savetxt(scene / f"frame-{i:06d}.pose.txt", _pose(20.0 * i))
    log = convert_dataset("scannet", scene, tmp_path / "c.mcap")
    assert log.warnings == [] and "image 2/2, depth 2/2, pose 2/2, intrinsics 2/2" in _summary(log)
    with ms.open(tmp_path / "c.mcap") as s:
        fr = list(s)
        m = s.metadata
    assert m["layout"] == "sensreader c++" and m["depth_size"] == "640x480"
    assert [f.timestamp_ns for f in fr] == [0, 33_333_333]
    assert fr[1].depth[5, 5] == 3.0 and fr[1].depth[1, 2] == 1.0 and fr[1].depth[0, 0] == 0.0
    np.testing.assert_allclose(fr[1].pose, _pose(20.0), atol=1e-12)
    np.testing.assert_allclose(fr[0].intrinsics, KC, atol=1e-9)


def test_scannet_eval_subset_warns_it_has_no_calibration(tmp_path):
    sub = tmp_path / "scene0004_00"
    (sub / "color_90").mkdir(parents=True)
    _png(sub / "color_90" / "frame_0000.jpg", 640, 480, fmt="JPEG")
    log = convert_dataset("scannet", sub, tmp_path / "a.mcap")
    assert len(log.warnings) == 3  # no calibration, no pose_90.txt, no depth_90 files
    assert any(w.startswith(str(sub / "pose_90.txt")) for w in log.warnings)


# ---------------------------------------------------------------- evaluation


def test_evaluation_uses_the_camera_the_depth_comes_from():
    from memix.evaluation.gt_camera import depth_intrinsics, depth_unusable

    ks = np.repeat(KC[None], 2, axis=0)
    meta = {"depth_intrinsics": " ".join(f"{v:.17g}" for v in KD.ravel())}
    got = depth_intrinsics(meta, ks, (968, 1296), (480, 640), 2)
    assert got.shape == (2, 3, 3) and got[1].tolist() == KD.tolist()
    assert depth_intrinsics(meta, ks, (480, 640), (480, 640), 2) is ks  # same size: colour K
    got = depth_intrinsics({}, ks, (968, 1296), (484, 648), 2)  # registered, half resolution
    np.testing.assert_allclose(got[0], rescale_intrinsics(KC, (1296, 968), (648, 484)))
    assert "not registered" in depth_unusable({"depth_registered": "false"})
    assert depth_unusable({"depth_registered": "true"}) is None


@pytest.mark.parametrize(
    "dataset,tree_line",
    [
        ("tum", "rgb/1305031102.175304.png"),
        ("7scenes", "frame-000000.depth.proj.png"),
        ("kitti", "poses/00.txt"),
        ("scannet", "frame-000000.depth.pgm"),
        ("images", "img1.png"),
    ],
)
def test_each_converter_help_shows_its_layout(dataset, tree_line, capsys):
    with pytest.raises(SystemExit):
        _run(["stream", "convert", dataset, "--help"])
    out = capsys.readouterr().out
    assert tree_line in out and "--strict" in out and "--intrinsics" in out
