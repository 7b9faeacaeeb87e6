"""Converters on hand-built copies of the datasets' published layouts, with known values.

Each fixture has real image sizes (so the published K fits), depth in the dataset's units with
an invalid pixel, a non-identity camera-to-world pose, a pure-red pixel and a frame order the
file listing does not give; the stream must read back exactly those values. Warnings (and
``strict`` failures) are checked for every kind a layout can lack.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import memix_stream as ms
from memix_stream.convert import ConvertError, ConvertWarning, convert, convert_dataset
from memix_stream.convert.common import seconds_to_ns

from .conftest import RED, depth_map, rigid_pose, run_cli, summary_line, write_depth16, write_rgb

# ---------------------------------------------------------------- TUM


def _tum(seq, w=640, h=480, with_depth=True, with_gt=True):
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_ts = ["1305031102.175304", "1305031102.211214"]
    for i, t in enumerate(rgb_ts):
        write_rgb(seq / "rgb" / f"{t}.png", w, h, red_at=(i, 5))
        write_depth16(seq / "depth" / f"{t}.png", depth_map(h, w, 5000))
    hdr = "# color images\n# file: 'x.bag'\n# timestamp filename\n"
    # listed newest first: the stream must still be in time order
    (seq / "rgb.txt").write_text(hdr + "".join(f"{t} rgb/{t}.png\n" for t in rgb_ts[::-1]))
    if with_depth:
        (seq / "depth.txt").write_text(hdr + "".join(f"{t} depth/{t}.png\n" for t in rgb_ts))
    if with_gt:
        q = Rotation.from_matrix(rigid_pose()[:3, :3]).as_quat()  # x y z w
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
    assert summary_line(log).startswith(
        f"{out}: 2 frames: image 2/2, depth 2/2, pose 2/2, intrinsics 2/2"
    )
    with ms.open(out) as s:
        fr = list(s)
    assert [f.timestamp_ns for f in fr] == [seconds_to_ns(t) for t in ts]
    assert tuple(fr[0].image[0, 5]) == RED and tuple(fr[1].image[1, 5]) == RED
    assert fr[0].depth[1, 2] == 1.0 and fr[0].depth[0, 0] == 0.0 and fr[0].depth[5, 5] == 1.5
    np.testing.assert_allclose(fr[1].pose, rigid_pose(), atol=1e-12)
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
    assert run_cli(["stream", "convert", "tum", str(seq), str(tmp_path / "c.mcap")]) == 0
    o = capsys.readouterr()
    assert "warning:" in o.err and "--intrinsics" in o.err
    assert "image 2/2, depth 2/2, pose 2/2, intrinsics 0/2" in o.out
    assert (
        run_cli(["stream", "convert", "tum", str(seq), str(tmp_path / "d.mcap"), "--strict"]) == 1
    )
    assert "--strict" in capsys.readouterr().err and not (tmp_path / "d.mcap").exists()
    log = convert_dataset("tum", seq, tmp_path / "e.mcap", intrinsics="50,50,31.5,23.5")
    assert log.warnings == [] and "intrinsics 2/2" in summary_line(log)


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
    assert "depth 0/2, pose 0/2, intrinsics 2/2" in summary_line(log)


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
    write_rgb(d / "a.png", 64, 48)
    log = convert_dataset("images", d, tmp_path / "a.mcap", intrinsics="2,2,31.5,23.5")
    assert len(log.warnings) == 2 and all("field of view" in w for w in log.warnings)
    log = convert_dataset("images", d, tmp_path / "b.mcap", intrinsics="60,60,31.5,23.5")
    assert log.warnings == [] and "K checked against 64x48: fits" in summary_line(log)
    with pytest.warns(ConvertWarning, match="no calibration"):
        convert("images", d, tmp_path / "c.mcap")


# ---------------------------------------------------------------- 7-Scenes


def _seq7(seq, n=2, proj=True):
    seq.mkdir(parents=True)
    for i in range(n):
        write_rgb(seq / f"frame-{i:06d}.color.png", 640, 480, red_at=(i, 7))
        d = depth_map(480, 640, 1000, invalid=0 if proj else 65535)
        write_depth16(seq / f"frame-{i:06d}.depth{'.proj' if proj else ''}.png", d)
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", rigid_pose(10.0 * i))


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
    np.testing.assert_allclose(fr[1].pose, rigid_pose(10.0), atol=1e-12)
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
    assert "depth 3/3, pose 2/3" in summary_line(log) and "not registered" in summary_line(log)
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
        run_cli(["stream", "convert", dataset, "--help"])
    out = capsys.readouterr().out
    assert tree_line in out and "--strict" in out and "--intrinsics" in out
