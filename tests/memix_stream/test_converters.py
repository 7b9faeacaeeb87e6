"""Each converter on a tiny fixture with the dataset's real layout."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import memix_stream as ms
from memix_stream.convert import ConvertError, convert
from memix_stream.convert.common import seconds_to_ns
from memix_stream.convert.kitti import kitti_time_ns
from memix_stream.messages import quat_to_matrix

RNG = np.random.default_rng(0)
# tiny 4x6 fixtures carry the datasets' real K (a warning each: it cannot fit them); the
# warnings themselves are tested in test_converter_layouts*.py
pytestmark = pytest.mark.filterwarnings("ignore::memix_stream.convert.ConvertWarning")


def _rgb(path, h=4, w=6, fmt="PNG"):
    img = RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    Image.fromarray(img).save(path, format=fmt)
    return img, path.read_bytes()


def _depth16(path, arr):
    Image.fromarray(np.asarray(arr, dtype=np.uint16)).save(path)


def test_exact_time_parsing():
    assert seconds_to_ns("1305031102.175304") == 1305031102175304000
    assert seconds_to_ns("1305031102.1") == 1305031102100000000
    assert seconds_to_ns("7") == 7_000_000_000
    assert kitti_time_ns("2011-09-26 13:02:25.964389445") == 1317042145964389445
    with pytest.raises(ValueError):
        seconds_to_ns("-1.5")


def test_tum_depth_scale_is_lossless_for_every_uint16():
    v = np.arange(65536, dtype=np.uint16)
    f = v.astype(np.float32) / np.float32(5000)
    assert np.array_equal(np.round(f.astype(np.float64) * 5000).astype(np.uint16), v)


def test_tum(tmp_path):
    seq = tmp_path / "rgbd_dataset_freiburg3_walking_xyz"
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_ts = ["1305031102.175304", "1305031102.211214", "1305031102.243211"]
    depth_ts = ["1305031102.160407", "1305031102.226738", "1305031102.294527"]  # last: 51 ms off
    imgs, depths = [], []
    for t in rgb_ts:
        imgs.append(_rgb(seq / "rgb" / f"{t}.png")[1])
    for t in depth_ts:
        d = RNG.integers(0, 40000, (4, 6))
        d[0, 0] = 0
        depths.append(d)
        _depth16(seq / "depth" / f"{t}.png", d)
    hdr = "# color images\n# file: 'x.bag'\n# timestamp filename\n"
    (seq / "rgb.txt").write_text(hdr + "".join(f"{t} rgb/{t}.png\n" for t in rgb_ts))
    (seq / "depth.txt").write_text(hdr + "".join(f"{t} depth/{t}.png\n" for t in depth_ts))
    gt = [
        "1305031102.1758 1.0 2.0 3.0 0.0 0.0 0.0 1.0",
        "1305031102.2108 1.5 2.0 3.0 0.1 0.2 0.3 0.9",
        "1305031102.2708 9.0 9.0 9.0 0.0 0.0 0.0 1.0",
    ]
    (seq / "groundtruth.txt").write_text(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt)
    )
    out = tmp_path / "tum.mcap"
    assert convert("tum", seq, out) == 3
    s = ms.open(out)
    frames = list(s)
    assert [f.timestamp_ns for f in frames] == [seconds_to_ns(t) for t in rgb_ts]
    assert s.metadata["source"] == "tum"
    np.testing.assert_array_equal(
        frames[0].intrinsics, [[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1]]
    )
    # depth: rgb0 ↔ depth0 (14.9 ms), rgb1 ↔ depth1 (15.5 ms), rgb2: depth2 is 51 ms away → none
    assert frames[0].depth.tobytes() == (depths[0].astype(np.float32) / np.float32(5000)).tobytes()
    assert frames[0].depth[0, 0] == 0.0
    assert np.array_equal(np.round(frames[1].depth.astype(np.float64) * 5000), depths[1])
    assert frames[2].depth is None
    # ground truth: nearest within 20 ms, camera-to-world as given
    assert frames[0].pose[:3, 3].tolist() == [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(frames[1].pose[:3, :3], quat_to_matrix((0.1, 0.2, 0.3, 0.9)))
    assert frames[2].pose is None  # 27.6 ms from the nearest pose
    # the PNG bytes are stored unchanged
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(out, "rb") as f:
        stored = [
            bytes(d.data)
            for *_, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/camera/color/image/compressed"]
            )
        ]
    assert stored == imgs


def test_7scenes_projected_and_raw_depth(tmp_path):
    seq = tmp_path / "chess" / "seq-01"
    seq.mkdir(parents=True)
    poses = []
    for i in range(3):
        _rgb(seq / f"frame-{i:06d}.color.png")
        d = RNG.integers(500, 4000, (4, 6))
        d[1, 1] = 65535
        _depth16(seq / f"frame-{i:06d}.depth.png", d)
        p = np.eye(4)
        p[:3, 3] = [i, 0.5, 0.25]
        if i == 2:
            p[0, 0] = np.inf
        poses.append(p)
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", p)
    out = tmp_path / "raw.mcap"
    assert convert("7scenes", seq, out) == 3
    s = ms.open(out)
    fr = list(s)
    assert s.metadata["depth_registered"] == "false"
    assert fr[0].intrinsics[0, 0] == 525.0  # the colour camera's K: it comes with the image
    assert s.metadata["depth_intrinsics"] == "585 0 320 0 585 240 0 0 1"
    assert fr[0].depth[1, 1] == 0.0  # 65535 = invalid
    assert fr[1].timestamp_ns == 33_333_333
    np.testing.assert_allclose(fr[1].pose, poses[1], atol=1e-12)
    assert fr[2].pose is None and s.metadata["poses_skipped_non_finite"] == "1"
    for i in range(3):
        dp = RNG.integers(0, 3000, (4, 6))
        _depth16(seq / f"frame-{i:06d}.depth.proj.png", dp)
    out2 = tmp_path / "proj.mcap"
    convert("7scenes", seq, out2)
    s2 = ms.open(out2)
    f0 = s2[0]
    assert s2.metadata["depth_registered"] == "true" and s2.metadata["depth_missing"] == "0"
    assert f0.intrinsics.tolist() == [[525.0, 0, 320.0], [0, 525.0, 240.0], [0, 0, 1]]
    assert np.array_equal(
        np.round(f0.depth.astype(np.float64) * 1000),
        np.asarray(Image.open(seq / "frame-000000.depth.proj.png")),
    )


def test_7scenes_frame_without_depth_leaves_the_others_their_depth(tmp_path):
    """One missing depth.png used to drop depth for the whole sequence (and change K)."""
    seq = tmp_path / "office" / "seq-02"
    seq.mkdir(parents=True)
    for i in range(3):
        _rgb(seq / f"frame-{i:06d}.color.png")
        if i != 1:
            _depth16(seq / f"frame-{i:06d}.depth.png", RNG.integers(500, 4000, (4, 6)))
    out = tmp_path / "gap.mcap"
    convert("7scenes", seq, out)
    with ms.open(out) as s:
        frames = list(s)
        assert [f.depth is not None for f in frames] == [True, False, True]
        assert s.metadata["depth_missing"] == "1"
        assert all(f.intrinsics[0, 0] == 525.0 for f in frames)


def test_7scenes_and_scannet_refuse_a_scaled_pose_naming_it(tmp_path):
    seq = tmp_path / "chess" / "seq-01"
    seq.mkdir(parents=True)
    scene = tmp_path / "scene0000_00"
    for d in ("color", "pose"):
        (scene / d).mkdir(parents=True)
    for i in range(2):
        _rgb(seq / f"frame-{i:06d}.color.png")
        _rgb(scene / "color" / f"{i}.jpg", fmt="JPEG")
        p = np.eye(4) * (2.0 if i == 1 else 1.0)
        p[3, 3] = 1.0
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", p)
        np.savetxt(scene / "pose" / f"{i}.txt", p)
    with pytest.raises(ConvertError, match=r"frame-000001\.pose\.txt: pose is not a rigid"):
        convert("7scenes", seq, tmp_path / "a.mcap")
    with pytest.raises(ConvertError, match=r"pose of 1\.jpg \(frame 1\): pose is not a rigid"):
        convert("scannet", scene, tmp_path / "b.mcap")
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()


def test_kitti_raw_and_gathered(tmp_path):
    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0002_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "proj_depth" / "groundtruth" / "image_02").mkdir(parents=True)
    stamps = [
        "2011-09-26 13:02:25.964389445",
        "2011-09-26 13:02:26.074377574",
        "2011-09-26 13:02:26.184352640",
    ]
    (drive / "image_02" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    (drive.parent / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        "P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 "
        "0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 "
        "0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n"
    )
    dvals = []
    for i in range(3):
        _rgb(drive / "image_02" / "data" / f"{i:010d}.png")
        if i != 0:  # annotated depth misses the first frames
            d = RNG.integers(0, 20000, (4, 6))
            d[0, 0] = 0
            d[0, 1] = 300
            dvals.append(d)
            _depth16(drive / "proj_depth" / "groundtruth" / "image_02" / f"{i:010d}.png", d)
    out = tmp_path / "k.mcap"
    assert convert("kitti", drive, out) == 3
    fr = list(ms.open(out))
    assert [f.timestamp_ns for f in fr] == [kitti_time_ns(t) for t in stamps]
    assert fr[0].depth is None and fr[0].pose is None
    assert fr[1].depth.tobytes() == (dvals[0].astype(np.float32) / np.float32(256)).tobytes()
    assert fr[1].intrinsics[0, 0] == 721.5377 and fr[1].intrinsics[1, 2] == 172.854
    # gathered layout
    root = tmp_path / "val_selection_cropped"
    (root / "image_gathered" / "2011_09_26_drive_0002_sync_02").mkdir(parents=True)
    (root / "groundtruth_depth_gathered" / "2011_09_26_drive_0002_sync_02").mkdir(parents=True)
    for i in range(2):
        _rgb(root / "image_gathered" / "2011_09_26_drive_0002_sync_02" / f"{i:010d}.png")
        _depth16(
            root / "groundtruth_depth_gathered" / "2011_09_26_drive_0002_sync_02" / f"{i:010d}.png",
            dvals[i],
        )
    out2 = tmp_path / "kg.mcap"
    assert convert("kitti", root, out2) == 2
    g = list(ms.open(out2))
    assert g[1].timestamp_ns == 100_000_000 and g[1].depth[0, 1] == np.float32(300 / 256)
    # an 8-bit save is rejected
    bad = tmp_path / "bad"
    (bad / "image_gathered" / "d").mkdir(parents=True)
    (bad / "groundtruth_depth_gathered" / "d").mkdir(parents=True)
    _rgb(bad / "image_gathered" / "d" / "0.png")
    _depth16(bad / "groundtruth_depth_gathered" / "d" / "0.png", np.full((4, 6), 200))
    with pytest.raises(ConvertError, match="8-bit"):
        convert("kitti", bad, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()


def test_scannet_export_and_eval_subset(tmp_path):
    scene = tmp_path / "scene0000_00"
    for d in ("color", "depth", "pose", "intrinsic"):
        (scene / d).mkdir(parents=True)
    k4 = np.array([[1170.19, 0, 647.75, 0], [0, 1170.19, 483.75, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.savetxt(scene / "intrinsic" / "intrinsic_color.txt", k4)
    np.savetxt(scene / "intrinsic" / "intrinsic_depth.txt", k4 / 2)
    jpgs, deps = [], []
    for i in (0, 1, 10):  # natural sort: 0, 1, 10
        jpgs.append(_rgb(scene / "color" / f"{i}.jpg", h=8, w=10, fmt="JPEG")[1])
        d = RNG.integers(0, 5000, (4, 5))
        deps.append(d)
        _depth16(scene / "depth" / f"{i}.png", d)
        p = np.eye(4)
        p[:3, 3] = [i, 1, 2]
        if i == 1:
            p[:] = -np.inf
        np.savetxt(scene / "pose" / f"{i}.txt", p)
    out = tmp_path / "sn.mcap"
    assert convert("scannet", scene, out) == 3
    s = ms.open(out)
    fr = list(s)
    # the 1296x968 K on 10x8 images (a resized export) is rescaled to them
    from memix_stream.convert.calibration import rescale_intrinsics

    np.testing.assert_allclose(
        fr[0].intrinsics, rescale_intrinsics(k4[:3, :3], (1296, 968), (10, 8)), atol=1e-12
    )
    assert fr[0].image.shape == (8, 10, 3)
    assert fr[0].depth.shape == (4, 5) and np.array_equal(
        np.round(fr[2].depth.astype(np.float64) * 1000), deps[2]
    )
    assert fr[1].pose is None and fr[2].pose[0, 3] == 10.0
    assert s.metadata["poses_skipped_non_finite"] == "1" and "depth_intrinsics" in s.metadata
    # eval subset layout
    sub = tmp_path / "scene0001_00"
    (sub / "color_90").mkdir(parents=True)
    (sub / "depth_90").mkdir()
    lines = []
    for i in range(2):
        _rgb(sub / "color_90" / f"frame_{i:04d}.jpg", fmt="JPEG")
        _depth16(sub / "depth_90" / f"frame_{i:04d}.png", deps[i][:4, :5])
        p = np.eye(4)
        p[1, 3] = i + 0.5
        lines.append(" ".join(f"{v:.17g}" for v in p.ravel()))
    (sub / "pose_90.txt").write_text("\n".join(lines) + "\n")
    out2 = tmp_path / "sn90.mcap"
    assert convert("scannet", sub, out2) == 2
    f1 = ms.open(out2)[1]
    assert f1.pose[1, 3] == 1.5 and f1.intrinsics is None and f1.depth is not None


def test_images_dir(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    raw = [_rgb(d / f"img{i}.png") for i in (2, 10, 1)]
    (d / "notes.txt").write_text("ignored")
    out = tmp_path / "i.mcap"
    assert convert("images", d, out, fps=10.0, intrinsics="100,101,3,2") == 3
    fr = list(ms.open(out))
    np.testing.assert_array_equal(fr[0].image, raw[2][0])  # img1, img2, img10
    np.testing.assert_array_equal(fr[2].image, raw[1][0])
    assert fr[2].timestamp_ns == 200_000_000 and fr[0].intrinsics[1, 1] == 101.0
    with pytest.raises(ConvertError, match="unknown dataset"):
        convert("bonn", d, out)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConvertError, match=r"no .*files"):
        convert("images", empty, out)


def _camera_info_d(path) -> list[float]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        infos = [d for *_, d in reader.iter_decoded_messages(topics=["/camera/color/camera_info"])]
    return list(infos[0].d)


@pytest.mark.parametrize(
    "camera,d",
    [
        ("freiburg1_desk", [0.262383, -0.953104, -0.005358, 0.002628, 1.163314]),
        ("freiburg2_xyz", [0.231222, -0.784899, -0.003257, -0.000105, 0.917205]),
        ("freiburg3_walking_xyz", []),  # undistorted images: no distortion written
    ],
)
def test_tum_cameras_carry_their_published_distortion(tmp_path, camera, d):
    """fr1/fr2 images are not undistorted; their CameraInfo used to claim D = 0."""
    seq = tmp_path / f"rgbd_dataset_{camera}"
    t = _tiny_tum(seq)
    (seq / "rgb.txt").write_text(f"{t} rgb/{t}.png\n")
    out = tmp_path / "d.mcap"
    convert("tum", seq, out)
    assert _camera_info_d(out) in ([d] if d else [[], [0.0] * 5])


def test_bonn_uses_tum_layout_with_its_calibration(tmp_path):
    seq = tmp_path / "rgbd_bonn_balloon2"
    (seq / "rgb").mkdir(parents=True)
    t = "1548266469.07181"
    _rgb(seq / "rgb" / f"{t}.png")
    (seq / "rgb.txt").write_text(f"# rgb\n{t} rgb/{t}.png\n")
    out = tmp_path / "bonn.mcap"
    assert convert("tum", seq, out) == 1
    s = ms.open(out)
    assert s.metadata["source"] == "bonn" and "marker" in s.metadata["pose_frame_note"]
    assert s[0].intrinsics[0, 0] == 542.822841 and s[0].depth is None and s[0].pose is None
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(out, "rb") as f:
        (info,) = [
            d
            for *_, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/camera/color/camera_info"]
            )
        ]
    assert list(info.d) == [0.039903, -0.099343, -0.000730, -0.000144, 0.0]


def _tiny_tum(seq):
    (seq / "rgb").mkdir(parents=True)
    t = "1305031102.175304"
    _rgb(seq / "rgb" / f"{t}.png")
    return t


def test_tum_given_as_dot_keeps_the_camera_from_the_folder_name(tmp_path, monkeypatch):
    """``Path(".").name`` is "": the fr3 intrinsics used to be lost when run inside it."""
    seq = tmp_path / "rgbd_dataset_freiburg3_walking_xyz"
    t = _tiny_tum(seq)
    (seq / "rgb.txt").write_text(f"{t} rgb/{t}.png\n")
    monkeypatch.chdir(seq)
    out = tmp_path / "dot.mcap"
    convert("tum", ".", out)
    with ms.open(out) as s:
        assert s[0].intrinsics[0, 0] == 535.4
        assert s.metadata["sequence"] == "rgbd_dataset_freiburg3_walking_xyz"


def test_dataset_lists_that_are_not_utf8(tmp_path):
    """A Latin-1 byte in a comment is harmless; in a data line it is an error naming the
    file and line (it used to be a bare UnicodeDecodeError)."""
    seq = tmp_path / "rgbd_dataset_freiburg3_walking_xyz"
    t = _tiny_tum(seq)
    (seq / "rgb.txt").write_bytes(b"# caf\xe9\r\n" + f"{t} rgb/{t}.png\r\n".encode())
    out = tmp_path / "l1.mcap"
    assert convert("tum", seq, out) == 1
    (seq / "rgb.txt").write_bytes(b"# ok\n" + f"{t} rgb/{t}\xe9.png\n".encode("latin-1"))
    with pytest.raises(ConvertError, match=r"rgb\.txt:2: not UTF-8 text \(byte 0xe9"):
        convert("tum", seq, out)


def test_scannet_eval_subset_default_is_90_then_numeric_order(tmp_path):
    sub = tmp_path / "scene0002_00"
    for n, frames in (("1000", 3), ("90", 2), ("150", 1)):
        (sub / f"color_{n}").mkdir(parents=True)
        for i in range(frames):
            _rgb(sub / f"color_{n}" / f"frame_{i:04d}.jpg", fmt="JPEG")
    assert convert("scannet", sub, tmp_path / "a.mcap") == 2  # "1000" used to sort first
    (sub / "color_90").rename(sub / "color_x")
    for p in (sub / "color_x").iterdir():
        p.unlink()
    (sub / "color_x").rmdir()
    assert convert("scannet", sub, tmp_path / "b.mcap") == 1  # 150 before 1000


def test_images_of_different_sizes_are_refused_naming_both(tmp_path):
    d = tmp_path / "mixed"
    d.mkdir()
    for i in range(3):
        _rgb(d / f"img{i}.png")
    _rgb(d / "img3.png", h=5, w=7)
    with pytest.raises(ConvertError, match=r"img3\.png: is 7x5, but img0\.png .* is 6x4"):
        convert("images", d, tmp_path / "m.mcap")
    assert not (tmp_path / "m.mcap").exists()


def test_an_image_with_an_exif_rotation_is_refused_naming_it(tmp_path):
    """A phone JPEG tagged "rotate 90°" used to be stored as it was: the reader returned it
    sideways (4 rows of 6) while viewers (Foxglove, browsers) show it upright (6 rows of 4)."""
    from PIL import Image

    d = tmp_path / "phone"
    d.mkdir()
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90° clockwise to display
    Image.new("RGB", (6, 4)).save(d / "a.jpg", exif=exif.tobytes())
    Image.new("RGB", (6, 4)).save(d / "b.jpg", exif=Image.Exif().tobytes())  # tag absent: fine
    with pytest.raises(ConvertError, match=r"a\.jpg: EXIF orientation 6: .*rotate the pixels"):
        convert("images", d, tmp_path / "p.mcap")
    (d / "a.jpg").unlink()
    assert convert("images", d, tmp_path / "p.mcap") == 1
