"""``memix run``: outputs (MCAP, PLY, TUM) and resume from a snapshot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from memix.errors import InputError
from memix.evaluation.ply import read_ply
from memix.evaluation.run_cmd import run_stream
from memix.metrics.trajectory_io import read_tum

OUTPUTS = ("predictions.mcap", "points.ply", "trajectory.tum", "run.json")


def _run(stream: Path, out: Path, **kw):
    opts = dict(frames=10, snapshot_every=3, threads=1, progress=False, points_per_frame=100)
    return run_stream(
        backbone="toy", policy="ttt3r_memix", stream=str(stream), out=out, **{**opts, **kw}
    )


@pytest.fixture(scope="module")
def full_run(streams, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run_full")
    _run(streams[0], out)
    return out


def test_outputs(full_run: Path, streams) -> None:
    import memix_stream

    for name in OUTPUTS:
        assert (full_run / name).stat().st_size > 0
    assert not (full_run / ".work").exists()
    ts, poses = read_tum(full_run / "trajectory.tum")
    assert poses.shape == (10, 4, 4)
    with memix_stream.open(streams[0], max_frames=10) as src:
        np.testing.assert_allclose(ts, src.timestamps / 1e9)
    # The predictions file is itself a stream: predicted depth and poses come back.
    with memix_stream.open(full_run / "predictions.mcap") as pred:
        assert len(pred) == 10
        f = pred[3]
        assert f.depth is not None and f.depth.dtype == np.float32
        np.testing.assert_allclose(f.pose, poses[3], atol=1e-6)
        assert f.intrinsics is not None
    pts, cols = read_ply(full_run / "points.ply")
    assert pts.shape == (1000, 3) and cols.dtype == np.uint8
    summary = json.loads((full_run / "run.json").read_text())
    assert summary["frames"] == 10 and len(summary["write_counts"]) == 12


def test_prediction_mcap_topics(full_run: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seen: dict[str, int] = {}
    last_counts = None
    with open(full_run / "predictions.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _msg, dec in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == "/memix/write_counts":
                last_counts = list(dec.data)
            if channel.topic == "/memix/points":
                assert dec.width == 100 and dec.point_step == 16
            if channel.topic == "/tf":
                assert {t.child_frame_id for t in dec.transforms} == {
                    "camera_color_optical_frame",
                    "camera_gt",
                }
    for topic in (
        "/camera/color/image",
        "/camera/depth/image",
        "/memix/confidence",
        "/memix/points",
        "/tf",
        "/memix/write_counts",
        "/memix/write_mask",
    ):
        assert seen.get(topic) == 10, topic
    summary = json.loads((full_run / "run.json").read_text())
    assert last_counts == summary["write_counts"]


def test_resume_is_identical(full_run: Path, streams, tmp_path: Path) -> None:
    partial = _run(streams[0], tmp_path, stop_after=7)  # snapshots at 3 and 6: 7th frame lost
    assert partial.get("interrupted") and not (tmp_path / "points.ply").exists()
    prog = json.loads((tmp_path / ".work" / "progress.json").read_text())
    assert prog["frames_done"] == 6
    _run(streams[0], tmp_path, resume=True)
    for name in ("predictions.mcap", "points.ply", "trajectory.tum"):
        assert (tmp_path / name).read_bytes() == (full_run / name).read_bytes(), name
    a = json.loads((tmp_path / "run.json").read_text())
    b = json.loads((full_run / "run.json").read_text())
    assert a["write_counts"] == b["write_counts"]


def test_resume_refuses_other_settings(streams, tmp_path: Path) -> None:
    _run(streams[0], tmp_path, stop_after=4)
    with pytest.raises(ValueError, match="other settings"):
        run_stream(
            backbone="toy",
            policy="cut3r",
            stream=str(streams[0]),
            out=tmp_path,
            frames=10,
            resume=True,
            progress=False,
        )


def test_cli_run(streams, tmp_path: Path) -> None:
    cmd = [
        sys.executable, "-m", "memix.cli", "run", "--backbone", "toy", "--policy", "cut3r",
        "--stream", str(streams[1]), "--out", str(tmp_path), "--frames", "5", "--threads", "1",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "cut3r: 5 frames" in proc.stdout
    assert "frame/s" not in proc.stderr and "fps" not in proc.stderr  # no bar: not a terminal
    assert "no --weights given: backbone 'toy'" in proc.stderr  # random weights are flagged
    for name in OUTPUTS:
        assert (tmp_path / name).exists()


def test_random_weights_note_only_without_weights() -> None:
    from memix.evaluation.runner import random_weights_note

    assert random_weights_note("cut3r", None, "w.safetensors") is None
    note = random_weights_note("cut3r", "cut3r-512-dpt", None)
    assert note is not None and "'cut3r-512-dpt'" in note and "random" in note


def test_resume_of_a_finished_run_is_a_no_op(full_run: Path, streams, tmp_path: Path) -> None:
    import shutil

    shutil.copytree(full_run, tmp_path / "r")
    before = (tmp_path / "r" / "points.ply").stat().st_mtime_ns
    summary = _run(streams[0], tmp_path / "r", resume=True)
    assert summary["frames"] == 10
    assert (tmp_path / "r" / "points.ply").stat().st_mtime_ns == before


def test_resume_is_identical_with_cut3r(streams, tmp_path: Path) -> None:
    """CUT3R keeps a per-stream clock in its adapter; gates depend on it (first frame)."""
    import memix

    if "cut3r" not in memix.get_registries().backbones.names():
        pytest.skip("memix-plugin-cut3r not installed")
    kw = dict(
        backbone="cut3r",
        config="cut3r-mini",
        policy="ttsa3r_memix",
        stream=str(streams[0]),
        frames=6,
        snapshot_every=2,
        threads=1,
        progress=False,
        points_per_frame=50,
    )
    run_stream(out=tmp_path / "full", **kw)
    run_stream(out=tmp_path / "part", stop_after=3, **kw)
    run_stream(out=tmp_path / "part", resume=True, **kw)
    for name in ("predictions.mcap", "points.ply", "trajectory.tum"):
        assert (tmp_path / "part" / name).read_bytes() == (tmp_path / "full" / name).read_bytes()


def test_an_interrupted_run_says_how_to_resume_and_a_fresh_one_what_it_drops(
    streams, tmp_path: Path, monkeypatch, capsys
) -> None:
    """Ctrl-C used to print only "memix: interrupted", and rerunning without --resume threw
    the snapshot away without a word."""
    from memix.evaluation.runner import PolicyRun

    real, calls = PolicyRun.step, []

    def interrupted(self, image):
        calls.append(1)
        if len(calls) == 5:  # after the snapshot at frame 3
            raise KeyboardInterrupt
        return real(self, image)

    monkeypatch.setattr(PolicyRun, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _run(streams[0], tmp_path)
    work = tmp_path / ".work"
    assert capsys.readouterr().err == (
        f"{work}: the frames up to the last snapshot are kept; rerun the same command with "
        "--resume to continue\n"
    )
    monkeypatch.setattr(PolicyRun, "step", real)
    with pytest.raises(InputError, match=r"holds a partial run \(3 frames done\); pass --resume"):
        _run(streams[0], tmp_path)  # a fresh run no longer throws the snapshot away
    assert (work / "progress.json").is_file()
    with pytest.raises(InputError, match="--resume and --restart are alternatives"):
        _run(streams[0], tmp_path, resume=True, restart=True)
    _run(streams[0], tmp_path, restart=True)
    assert capsys.readouterr().err == f"{work}: discarding a partial run (--restart)\n"


@pytest.mark.parametrize("progress", [True, False])
def test_a_finished_run_is_replaced_only_with_restart_and_says_so(
    full_run: Path, streams, tmp_path: Path, capsys, progress: bool
) -> None:
    """A finished run was silently replaced under --no-progress; now it is refused without
    --restart, and replacing it is said on stderr whether progress is shown or not."""
    import shutil

    shutil.copytree(full_run, tmp_path / "r")
    before = (tmp_path / "r" / "points.ply").read_bytes()
    with pytest.raises(InputError, match="holds a finished run; pass --restart to replace"):
        _run(streams[0], tmp_path / "r", progress=progress, frames=6)
    assert (tmp_path / "r" / "points.ply").read_bytes() == before
    _run(streams[0], tmp_path / "r", progress=progress, frames=6, restart=True)
    assert "replacing a finished run (--restart" in capsys.readouterr().err
    assert json.loads((tmp_path / "r" / "run.json").read_text())["frames"] == 6
    _run(streams[0], tmp_path / "new", progress=progress)
    assert "finished run" not in capsys.readouterr().err
