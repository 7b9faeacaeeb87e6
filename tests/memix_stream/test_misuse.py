"""Wrong arguments to the environments, ``synth`` and ``memix stream``: clear errors, never
silent rounding or a file that cannot be read back."""

from __future__ import annotations

import argparse
import os
import stat

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

import memix_stream as ms
from memix import stream_cli
from memix_stream import synth
from memix_stream.convert import ConvertError, convert


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="memix")
    stream_cli.add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.mark.parametrize(
    "options,error",
    [
        ({"start": 1.7}, "reset option start must be an integer, got 1.7"),
        ({"start": "1"}, "reset option start must be an integer, got '1'"),
        ({"stride": 2.5}, "reset option stride must be an integer, got 2.5"),
        ({"max_frames": True}, "reset option max_frames must be an integer, got True"),
        ("start", "reset options must be a dict"),
    ],
)
def test_replay_reset_options_are_integers(synth_file, options, error):
    env = gym.make("memix/StreamReplay-v0", path=synth_file).unwrapped
    with pytest.raises(ValueError, match=error):
        env.reset(options=options)
    _, info = env.reset(options={"start": np.int64(2), "stride": 3, "max_frames": None})
    assert info["frame_index"] == 2
    assert env.step(0)[4]["frame_index"] == 5
    _, info = env.reset(options={"start": np.array(3)})  # a 0-d array, as a space samples
    assert info["frame_index"] == 3
    env.close()


def test_replay_after_close_says_closed(synth_file):
    env = gym.make("memix/StreamReplay-v0", path=synth_file).unwrapped
    env.reset()
    env.close()
    with pytest.raises(ms.StreamError, match="the stream is closed") as ei:
        env.reset()
    assert "cannot decode" not in str(ei.value)


@pytest.mark.parametrize(
    "args,error",
    [
        (["--frames", "0"], "need frames >= 1"),
        (["--frames", "2", "--width", "0"], "image of at least 2x2, got 2 frames, 0x48"),
        (["--frames", "2", "--fps", "0"], "fps must be a positive number, got 0.0"),
    ],
)
def test_synth_refuses_what_it_cannot_write(tmp_path, capsys, args, error):
    out = tmp_path / "s.mcap"
    assert _run(["stream", "synth", str(out), *args]) == 1
    assert error in capsys.readouterr().err and not out.exists()


def test_synth_into_a_missing_directory_names_it(tmp_path, capsys):
    out = tmp_path / "nodir" / "s.mcap"
    assert _run(["stream", "synth", str(out), "--frames", "1"]) == 1
    err = capsys.readouterr().err
    assert f"cannot write {out}: the directory {out.parent} does not exist" in err
    with pytest.raises(FileNotFoundError, match="does not exist"):
        synth.write(out, 1)


def test_info_with_a_wrong_topic_lists_the_topics(synth_file, capsys):
    assert _run(["stream", "info", synth_file, "--image-topic", "/nope"]) == 2
    out = capsys.readouterr().out
    assert "image topic '/nope' not found" in out
    assert "/camera/color/image [sensor_msgs/msg/Image, cdr] 12 messages" in out
    assert _run(["stream", "info", synth_file, "--json", "--depth-topic", ""]) == 0
    assert '"depth": null' in capsys.readouterr().out


def _tum_dir(root, rgb_lines: list[str], gt_lines: list[str] | None = None, bad: int = -1):
    (root / "rgb").mkdir(parents=True)
    for i in range(3):
        path = root / "rgb" / f"{i}.png"
        if i == bad:
            path.write_bytes(b"not an image")
        else:
            Image.new("RGB", (4, 3), (i, 0, 0)).save(path)
    (root / "rgb.txt").write_text("# timestamp filename\n" + "".join(f"{x}\n" for x in rgb_lines))
    if gt_lines is not None:
        (root / "groundtruth.txt").write_text("".join(f"{x}\n" for x in gt_lines))
    return root


RGB_LINES = ["1.0 rgb/0.png", "1.1 rgb/1.png", "1.2 rgb/2.png"]


@pytest.mark.parametrize(
    "rgb,gt,bad,error",
    [
        ([], None, -1, "rgb.txt: lists no images"),
        (
            ["1.0 rgb/0.png", "1.0 rgb/1.png"],
            None,
            -1,
            "rgb.txt: entry at 1000000000 ns (rgb/1.png)",
        ),
        (RGB_LINES, None, 1, "rgb/1.png: image bytes start b'not an i'"),
        (RGB_LINES, ["1.0 1 2 3 0 0 0 0"], -1, "groundtruth.txt: entry at 1000000000 ns"),
        (RGB_LINES, ["1.0 1 2 3 0 0 x 1"], -1, "could not convert string to float: 'x'"),
    ],
)
def test_tum_errors_name_the_list_file_and_entry(tmp_path, rgb, gt, bad, error):
    """Previously: an empty rgb.txt wrote an unreadable 0-frame file; duplicate timestamps and
    unreadable images failed without naming the list file; a zero quaternion was stored and
    broke the reader later."""
    src = _tum_dir(tmp_path / "seq", rgb, gt, bad)
    out = tmp_path / "o.mcap"
    with pytest.raises(ConvertError) as ei:
        convert("tum", src, out)
    assert str(src) in str(ei.value) and error in str(ei.value) and not out.exists()


@pytest.mark.parametrize("fps", ["nan", "inf", "1e10", "-3"])
def test_convert_fps_must_give_whole_nanosecond_periods(tmp_path, capsys, fps):
    src = _tum_dir(tmp_path / "imgs", RGB_LINES) / "rgb"
    assert (
        _run(["stream", "convert", "images", str(src), str(tmp_path / "o.mcap"), "--fps", fps]) == 1
    )
    assert "fps must be a finite number in (0, 2e9]" in capsys.readouterr().err


@pytest.mark.parametrize("k", ["nan,2,3,4", "0,500,3,4", "500,-1,3,4"])
def test_convert_intrinsics_must_be_finite_and_positive(tmp_path, k):
    src = _tum_dir(tmp_path / "imgs", RGB_LINES) / "rgb"
    with pytest.raises(ConvertError, match="fx, fy > 0"):
        convert("images", src, tmp_path / "o.mcap", intrinsics=k)


def test_recorder_refuses_a_zero_quaternion(tmp_path):
    with ms.Recorder(tmp_path / "o.mcap") as rec, pytest.raises(ValueError, match="no orientation"):
        rec.add_pose(0, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0])


def _edited_identity(rows: slice | int, cols: slice | int, value: float) -> np.ndarray:
    pose = np.eye(4)
    pose[rows, cols] = value
    return pose


@pytest.mark.parametrize(
    "pose",
    [
        np.diag([2.0, 2.0, 2.0, 1.0]),  # scaled
        np.diag([-1.0, 1.0, 1.0, 1.0]),  # mirrored (det -1)
        _edited_identity(0, 1, 0.3),  # sheared
        _edited_identity(3, 0, 1.0),  # not a homogeneous last row
    ],
    ids=["scaled", "mirrored", "sheared", "last-row"],
)
def test_recorder_refuses_a_non_rigid_pose_matrix(tmp_path, pose):
    with ms.Recorder(tmp_path / "o.mcap") as rec, pytest.raises(ValueError, match="not a rigid"):
        rec.add_pose(0, pose)


def test_recorder_stores_a_rigid_pose_with_round_off(tmp_path):
    c, s = np.cos(0.3), np.sin(0.3)
    pose = np.array([[c, -s, 0, 1], [s, c, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    with ms.Recorder(tmp_path / "o.mcap") as rec:
        rec.add_frame(0, np.zeros((2, 2, 3), np.uint8), pose=pose + 1e-7 * np.eye(4))
    np.testing.assert_allclose(ms.open(tmp_path / "o.mcap")[0].pose, pose, atol=1e-6)


@pytest.mark.parametrize(
    "option,error",
    [
        ({"tolerance_ns": -1}, (ValueError, "tolerance_ns must be >= 0, got -1")),
        (
            {"depth_tolerance_ns": 1.5},
            (TypeError, "depth_tolerance_ns must be an integer, got 1.5"),
        ),
        ({"stride": 1.5}, (TypeError, "stride must be an integer, got 1.5")),
        ({"max_frames": "2"}, (TypeError, "max_frames must be an integer, got '2'")),
        ({"start_ns": "x"}, (TypeError, "start_ns must be an integer, got 'x'")),
        ({"cache_chunks": "2"}, (TypeError, "cache_chunks must be an integer, got '2'")),
    ],
)
def test_stream_options_are_checked_up_front(synth_file, option, error):
    """These failed deep inside numpy ("repeats may not contain negative values", ufunc loops,
    slice indices) or were silently accepted."""
    kind, text = error
    with pytest.raises(kind, match=text):
        ms.open(synth_file, **option)
    with ms.open(synth_file, start_ns=np.int64(0), max_frames=np.int32(2)) as s:
        assert len(s) == 2


def test_nanosecond_options_take_floats_with_an_integer_value(synth_file):
    """``tolerance_ns=20e6`` / ``start_ns=1.5e9`` are common spellings (and were read before
    the checks); they give exactly what the integers give. ``1.5`` ns is still refused."""
    with ms.open(synth_file) as s:
        t = s.timestamps
    floats = dict(start_ns=float(t[1]), end_ns=float(t[4]), tolerance_ns=20e6)
    ints = dict(start_ns=int(t[1]), end_ns=int(t[4]), tolerance_ns=20_000_000)
    with ms.open(synth_file, **floats) as a, ms.open(synth_file, **ints) as b:
        assert a.timestamps.tolist() == b.timestamps.tolist() == t[1:4].tolist()
        assert np.array_equal(a[0].depth, b[0].depth) and np.array_equal(a[0].pose, b[0].pose)
    with pytest.raises(TypeError, match="pose_tolerance_ns must be an integer, got inf"):
        ms.open(synth_file, pose_tolerance_ns=float("inf"))


def test_recorder_onto_a_directory_fails_up_front_and_leaves_nothing(tmp_path, monkeypatch):
    """Writing onto a directory used to run to the end, fail in the final rename naming the
    temporary file, and leave that temporary file behind."""
    (tmp_path / "out").mkdir()
    with pytest.raises(IsADirectoryError, match=f"cannot write {tmp_path / 'out'}: it is a dir"):
        synth.write(tmp_path / "out", 1)
    import os

    def fail(*_):
        raise PermissionError("rename refused")

    monkeypatch.setattr(os, "replace", fail)  # a failure at the very end: still no leftovers
    with pytest.raises(PermissionError):
        synth.write(tmp_path / "s.mcap", 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize("dataset", ["7scenes", "images"])
@pytest.mark.parametrize("content", [b"not an image", b"\x89PNG\r\n\x1a\n" + b"\x00" * 20])
def test_converters_name_an_unreadable_image_file(tmp_path, dataset, content):
    """7-Scenes, KITTI and ScanNet reported "image bytes start b'...'" without the file."""
    src = tmp_path / "seq-01"
    src.mkdir()
    name = "frame-000000.color.png" if dataset == "7scenes" else "0.png"
    (src / name).write_bytes(content)
    with pytest.raises(ConvertError) as ei:
        convert(dataset, src, tmp_path / "o.mcap")
    assert str(src / name) in str(ei.value)


def test_a_truncated_depth_png_is_named(tmp_path):
    """PIL's "image file is truncated" came out without the file name."""
    from memix_stream.convert.common import read_depth_png

    path = tmp_path / "d.png"
    Image.fromarray(np.arange(64 * 48, dtype=np.uint16).reshape(48, 64)).save(path)
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(ConvertError, match=f"{path}: cannot read a depth PNG"):
        read_depth_png(path, 1000.0)


@pytest.mark.parametrize(
    "timestamps,calib,error",
    [
        (["2011-09-26 13:02:25.9", "yesterday"], None, "timestamps.txt: line 2: bad KITTI"),
        (["2011-09-26 13:02:25.9", "2011-09-26 13:02:26.0"], "P_rect_02: 1 2 3\n", "P_rect_02"),
    ],
)
def test_kitti_text_errors_name_the_file(tmp_path, timestamps, calib, error):
    """A bad timestamp line gave "bad KITTI timestamp" without the file; a short P_rect_02 a
    bare numpy reshape error."""
    drive = tmp_path / "2011_09_26_drive_0002_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    for i in range(2):
        Image.new("RGB", (4, 3)).save(drive / "image_02" / "data" / f"{i:010d}.png")
    (drive / "image_02" / "timestamps.txt").write_text("\n".join(timestamps) + "\n")
    if calib is not None:
        (drive / "calib_cam_to_cam.txt").write_text(calib)
    with pytest.raises(ConvertError, match=error) as ei:
        convert("kitti", drive, tmp_path / "o.mcap")
    assert str(drive) in str(ei.value)


def test_recorded_file_follows_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        with ms.Recorder(tmp_path / "o.mcap") as rec:
            rec.add_frame(0, np.zeros((2, 2, 3), np.uint8))
        assert stat.S_IMODE(os.stat(tmp_path / "o.mcap").st_mode) == 0o640
        assert os.umask(0o027) == 0o027
    finally:
        os.umask(old)
