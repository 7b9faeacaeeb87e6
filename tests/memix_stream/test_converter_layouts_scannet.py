"""The ScanNet converter on hand-built copies of its published layouts (python and C++
SensReader exports, eval subset) with known values: frame-number times, K fitted to resized
images, missing poses counted."""

from __future__ import annotations

import numpy as np
import pytest

import memix_stream as ms
from memix_stream.convert import ConvertError, convert_dataset
from memix_stream.convert.calibration import rescale_intrinsics

from .conftest import depth_map, rigid_pose, summary_line, write_depth16, write_rgb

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
        write_rgb(scene / "color" / f"{n}.jpg", *size, red_at=(16 * i, 0), fmt="JPEG")
        write_depth16(scene / "depth" / f"{n}.png", depth_map(480, 640, 1000))
        np.savetxt(scene / "pose" / f"{n}.txt", rigid_pose(3.0 * n))
    if info is not None:
        (scene / f"{scene.name}.txt").write_text(info)


def test_scannet_frame_skip_export_times_come_from_frame_numbers(tmp_path, monkeypatch):
    scene = tmp_path / "scene0000_00"
    _scannet_export(scene, frames=(0, 10, 20, 2))
    (scene / "pose" / "10.txt").unlink()
    log = convert_dataset("scannet", scene, tmp_path / "a.mcap")
    (w,) = log.warnings
    assert w.startswith(str(scene / "pose" / "10.txt")) and "1 of 4 frames have no pose" in w
    assert "image 4/4, depth 4/4, pose 3/4, intrinsics 4/4" in summary_line(log)
    with ms.open(tmp_path / "a.mcap") as s:
        fr = list(s)
        m = s.metadata
    period = 33_333_333
    assert [f.timestamp_ns for f in fr] == [0, 2 * period, 10 * period, 20 * period]
    assert fr[2].pose is None and m["poses_missing"] == "1"
    np.testing.assert_allclose(fr[3].pose, rigid_pose(60.0), atol=1e-12)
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
    assert "color K rescaled from 1296x968" in summary_line(log)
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
        write_rgb(scene / f"frame-{i:06d}.color.jpg", 1296, 968, fmt="JPEG")
        _pgm16(scene / f"frame-{i:06d}.depth.pgm", depth_map(480, 640, 1000, metres=2.0 + i))
        np.savetxt(scene / f"frame-{i:06d}.pose.txt", rigid_pose(20.0 * i))
    log = convert_dataset("scannet", scene, tmp_path / "c.mcap")
    assert log.warnings == [] and "image 2/2, depth 2/2, pose 2/2, intrinsics 2/2" in summary_line(
        log
    )
    with ms.open(tmp_path / "c.mcap") as s:
        fr = list(s)
        m = s.metadata
    assert m["layout"] == "sensreader c++" and m["depth_size"] == "640x480"
    assert [f.timestamp_ns for f in fr] == [0, 33_333_333]
    assert fr[1].depth[5, 5] == 3.0 and fr[1].depth[1, 2] == 1.0 and fr[1].depth[0, 0] == 0.0
    np.testing.assert_allclose(fr[1].pose, rigid_pose(20.0), atol=1e-12)
    np.testing.assert_allclose(fr[0].intrinsics, KC, atol=1e-9)
    (scene / "frame-000001.depth.pgm").rename(scene / "x.pgm")  # a PGM converted to PNG
    write_depth16(scene / "frame-000001.depth.png", depth_map(480, 640, 1000, metres=3.0))
    with ms.open(convert_dataset("scannet", scene, tmp_path / "e.mcap").streams[0].out) as s:
        assert s[1].depth[5, 5] == 3.0
    info = (scene / "_info.txt").read_text()
    (scene / "_info.txt").write_text(info.replace("m_depthShift = 1000", "m_depthShift = mm"))
    with pytest.raises(ConvertError, match=r"_info\.txt: m_depthShift is not a number"):
        convert_dataset("scannet", scene, tmp_path / "d.mcap")


def test_scannet_eval_subset_warns_it_has_no_calibration(tmp_path):
    sub = tmp_path / "scene0004_00"
    (sub / "color_90").mkdir(parents=True)
    write_rgb(sub / "color_90" / "frame_0000.jpg", 640, 480, fmt="JPEG")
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
