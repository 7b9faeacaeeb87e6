"""``memix run`` / ``memix eval`` own their output folder: foreign folders and inputs are never
overwritten, one writer per folder, resume is exact or refused (a crash injected between every
pair of file operations of the commit), frames may change size, a full disk or a read-only
folder is a clear message and the kept frames resume."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from memix.errors import InputError
from memix.evaluation.eval_cmd import run_eval
from memix.evaluation.run_cmd import run_stream
from memix.run_folder import MANIFEST, FolderInUseError, RunFolder

pytestmark = pytest.mark.usefixtures("one_torch_thread")
NAMES = ("predictions.mcap", "points.ply", "trajectory.tum")


def _run(stream: Path, out: Path, **kw):
    opts = dict(frames=6, snapshot_every=2, threads=1, progress=False, points_per_frame=50)
    opts.update(backbone="toy", policy="ttt3r_memix")
    return run_stream(stream=str(stream), out=out, **{**opts, **kw})


@pytest.fixture(scope="module")
def reference(streams, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    _run(streams[0], out)
    return out


def _same_outputs(out: Path, ref: Path) -> None:
    for name in NAMES:
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    a, b = (json.loads((p / "run.json").read_text()) for p in (out, ref))
    assert a["write_counts"] == b["write_counts"] and a["frames"] == b["frames"]


# ---- foreign folders and inputs -------------------------------------------------------------


@pytest.mark.parametrize("name", [".work", "points.ply", "run.json"])
def test_a_foreign_folder_is_never_written_into(name, streams, tmp_path) -> None:
    """A ``.work`` memix did not make was rmtree'd; a foreign points.ply was overwritten."""
    foreign = tmp_path / name
    if name == ".work":
        foreign.mkdir()
        (foreign / "thesis.tex").write_text("years of work")
    else:
        foreign.write_text("not memix")
    with pytest.raises(InputError, match=rf"not a memix run folder \(no {MANIFEST}\) but holds"):
        _run(streams[0], tmp_path)
    if name == ".work":
        assert (foreign / "thesis.tex").read_text() == "years of work"
    else:
        assert foreign.read_text() == "not memix"
    assert not (tmp_path / MANIFEST).exists()


def test_a_folder_with_other_files_becomes_a_run_folder(streams, reference, tmp_path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    _run(streams[0], tmp_path)
    _same_outputs(tmp_path, reference)
    assert (tmp_path / "notes.txt").read_text() == "mine"
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["tool"] == "memix" and manifest["command"] == "run"
    assert manifest["state"] == "complete" and manifest["inputs"]["--stream"] == str(streams[0])


def test_an_output_folder_holding_the_input_stream_is_refused(streams, tmp_path) -> None:
    """``--stream D/predictions.mcap --out D`` overwrote the input (and its ground truth)."""
    stream = tmp_path / "predictions.mcap"
    shutil.copy(streams[0], stream)
    before = stream.read_bytes()
    for out in (tmp_path, tmp_path.parent):
        with pytest.raises(InputError, match="contains the input --stream"):
            _run(stream, out)
    assert stream.read_bytes() == before


def test_an_eval_folder_is_not_a_run_folder(streams, tmp_path) -> None:
    RunFolder(tmp_path, "eval", outputs=()).claim()
    with pytest.raises(InputError, match="is a memix 'eval' folder, not a 'run' one"):
        _run(streams[0], tmp_path)


def test_eval_refuses_a_foreign_folder_and_its_input(streams, tmp_path) -> None:
    (tmp_path / "report.md").write_text("my report")
    kw = dict(tasks=("pose",), policies=["cut3r"], frames=(4,), plots=False, log=lambda m: None)
    with pytest.raises(InputError, match="not a memix eval folder"):
        run_eval(streams=[str(streams[0])], out=tmp_path, **kw)
    assert (tmp_path / "report.md").read_text() == "my report"
    with pytest.raises(InputError, match="contains the input --stream"):
        run_eval(streams=[str(streams[0])], out=streams[0].parent, **kw)


# ---- one writer per folder ------------------------------------------------------------------

HOLD = """
import sys, time
from memix.run_folder import RunFolder
with RunFolder(sys.argv[1], sys.argv[2], outputs=()).lock() as f:
    f.claim()
    print("locked", flush=True)
    time.sleep(60)
"""


@contextlib.contextmanager
def _holder(folder: Path, command: str):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder), command], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
        yield proc
    finally:
        proc.kill()
        proc.wait()


def test_a_second_run_into_a_folder_in_use_is_refused_naming_the_pid(
    streams, reference, tmp_path
) -> None:
    with _holder(tmp_path, "run") as proc, pytest.raises(FolderInUseError) as exc:
        _run(streams[0], tmp_path)
    assert f"folder {tmp_path} is in use by pid {proc.pid} (memix run)" in str(exc.value)
    # the holder was killed (-9): the kernel released the lock, the folder is usable again
    _run(streams[0], tmp_path, restart=True)
    _same_outputs(tmp_path, reference)


def test_a_second_eval_into_a_folder_in_use_is_refused(streams, tmp_path) -> None:
    kw = dict(tasks=("pose",), policies=["cut3r"], frames=(4,), plots=False, log=lambda m: None)
    with _holder(tmp_path, "eval") as proc, pytest.raises(FolderInUseError) as exc:
        run_eval(streams=[str(streams[0])], out=tmp_path, **kw)
    assert f"in use by pid {proc.pid} (memix eval)" in str(exc.value)
    assert not (tmp_path / "jobs").exists()


def test_the_lock_is_held_for_the_whole_run(streams, tmp_path, monkeypatch) -> None:
    from memix.evaluation.runner import PolicyRun

    real, seen = PolicyRun.step, []

    def probing(self, image):
        with pytest.raises(FolderInUseError), RunFolder(tmp_path, "run", outputs=()).lock():
            pass
        seen.append(1)
        return real(self, image)

    monkeypatch.setattr(PolicyRun, "step", probing)
    _run(streams[0], tmp_path)
    assert len(seen) == 6


# ---- resume is exact or refused -------------------------------------------------------------


def _crash_child(stream: Path, out: Path, n: int, resume: bool) -> int:
    """Run in a forked child that dies (``os._exit``, no cleanup) at its ``n``-th file
    operation (``os.replace``, ``os.unlink``, ``os.rmdir``); returns the exit code."""
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 3
        try:
            calls = [0]

            def crashing(real):
                def op(*a, **kw):
                    calls[0] += 1
                    if calls[0] == n:
                        os._exit(17)
                    return real(*a, **kw)

                return op

            for name in ("replace", "unlink", "rmdir"):
                setattr(os, name, crashing(getattr(os, name)))
            with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
                _run(stream, out, resume=resume)
            code = 0
        except BaseException:
            import traceback

            (out.parent / f"{out.name}.error.txt").write_text(traceback.format_exc())
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork to kill a run mid-commit")
def test_a_kill_at_every_file_operation_resumes_byte_identically(
    streams, reference, tmp_path
) -> None:
    """Kill the run at its 1st, 2nd, … file operation (until one completes); the same command
    with --resume then gives byte-identical outputs, and a kill during that resume too."""
    crashed = 0
    for n in range(1, 200):
        out = tmp_path / f"k{n}"
        code = _crash_child(streams[0], out, n, resume=False)
        if code == 0:
            break
        assert code == 17, f"the run failed at operation {n} instead of being killed"
        crashed += 1
        # a second kill, during the resume, a few operations later
        code = _crash_child(streams[0], out, 3, resume=True)
        assert code in (0, 17), (tmp_path / f"k{n}.error.txt").read_text()
        _run(streams[0], out, resume=True)
        _same_outputs(out, reference)
        assert not (out / ".work").exists()
        assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")], n
    assert crashed >= 12  # manifest, 3 commits of 3-4 operations, 4 outputs, cleanup


def _partial(stream: Path, out: Path) -> Path:
    _run(stream, out, stop_after=5)  # commits after frames 2 and 4
    return out / ".work"


def test_a_swapped_segment_is_refused_naming_it(streams, tmp_path) -> None:
    work = _partial(streams[0], tmp_path)
    a, b = work / "seg_00000000.npz", work / "seg_00000002.npz"
    data_a, data_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(data_b)
    b.write_bytes(data_a)
    with pytest.raises(InputError, match=r"seg_00000000\.npz: segment file changed since it"):
        _run(streams[0], tmp_path, resume=True)


def test_a_corrupted_segment_is_refused_naming_it(streams, tmp_path) -> None:
    work = _partial(streams[0], tmp_path)
    seg = work / "seg_00000002.npz"
    data = bytearray(seg.read_bytes())
    data[len(data) // 2] ^= 0xFF
    seg.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"seg_00000002\.npz: segment file changed") as exc:
        _run(streams[0], tmp_path, resume=True)
    assert "BadZipFile" not in str(exc.value)


def test_a_snapshot_from_another_commit_is_refused(streams, tmp_path) -> None:
    """The manifest and snapshot must agree on the frame count, checksum or not."""
    from memix.evaluation.resume_state import sha256_of

    work = _partial(streams[0], tmp_path)
    prog = json.loads((work / "progress.json").read_text())
    prog["frames_done"], prog["segments"] = 2, prog["segments"][:1]
    (work / "progress.json").write_text(json.dumps(prog))  # names the frame-4 snapshot
    assert prog["snapshot_sha256"] == sha256_of(work / prog["snapshot"])
    with pytest.raises(
        InputError, match=r"snapshot's own frame count \(4\) is not the manifest's 2"
    ):
        _run(streams[0], tmp_path, resume=True)


def test_a_manifest_of_another_format_is_refused(streams, tmp_path) -> None:
    work = _partial(streams[0], tmp_path)
    prog = json.loads((work / "progress.json").read_text())
    prog["format"] = 99
    (work / "progress.json").write_text(json.dumps(prog))
    with pytest.raises(InputError, match="resume format 99, this memix writes 1"):
        _run(streams[0], tmp_path, resume=True)


# ---- frames that change size; full disk; read-only folder ----------------------------------


def test_a_stream_whose_frame_size_changes_mid_stream(tmp_path) -> None:
    """np.stack raised at the segment save unless --snapshot-every 1; outputs are per frame.
    CUT3R keeps the aspect ratio, so its predictions change size with the frames."""
    import memix

    if "cut3r" not in memix.get_registries().backbones.names():
        pytest.skip("memix-plugin-cut3r not installed")
    from memix.evaluation.ply import read_ply
    from memix_stream import Recorder
    from memix_stream import open as open_stream

    from .conftest import render_box_room

    path = tmp_path / "sizes.mcap"
    with Recorder(path) as rec:
        for i, (h, w) in enumerate([(48, 64)] * 3 + [(64, 48)] * 3):
            k = np.array([[0.9 * w, 0, (w - 1) / 2], [0, 0.9 * w, (h - 1) / 2], [0, 0, 1.0]])
            pose = np.eye(4)
            pose[0, 3] = 0.05 * i
            rgb, depth = render_box_room(pose, k, (h, w))
            rec.add_frame(1_000_000_000 + i * 33_333_333, rgb, depth=depth, intrinsics=k, pose=pose)
    kw = dict(backbone="cut3r", config="cut3r-mini", policy="ttt3r_memix")
    kw["streamer_options"] = {"size": 64}  # the long-side rule: the aspect ratio is kept
    every = _run(path, tmp_path / "every", snapshot_every=1, **kw)
    four = _run(path, tmp_path / "four", snapshot_every=4, **kw)
    assert every["frames"] == four["frames"] == 6
    for name in NAMES:
        assert (tmp_path / "every" / name).read_bytes() == (tmp_path / "four" / name).read_bytes()
    shapes = {f.image.shape[:2] for f in open_stream(tmp_path / "four" / "predictions.mcap")}
    assert len(shapes) == 2  # the predictions keep each frame's own size
    assert read_ply(tmp_path / "four" / "points.ply")[0].shape[0] > 0


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a small tmpfs needs root (mount); not running as root")
    path.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)])
    if proc.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield path
    finally:
        for _ in range(5):
            if subprocess.run(["umount", str(path)]).returncode == 0:
                break
            time.sleep(0.2)


def test_a_full_disk_keeps_the_committed_frames_and_says_how_to_resume(
    streams, reference, tmp_path
) -> None:
    with _tmpfs(tmp_path / "fs", "48k") as fs:
        out = fs / "run"
        with pytest.raises(InputError) as exc:
            _run(streams[0], out)
        text = str(exc.value)
        assert "(No space left on device)" in text, text
        kept = ("are safe in", "every frame is kept in", "no frames were committed yet")
        assert any(k in text for k in kept), text
        subprocess.run(["mount", "-o", "remount,size=64m", str(fs)], check=True)
        _run(streams[0], out, resume=True)
        _same_outputs(out, reference)


def test_a_read_only_folder_mid_run_is_one_message_and_resumes(
    streams, reference, tmp_path, monkeypatch
) -> None:
    from memix.evaluation.runner import PolicyRun

    with _tmpfs(tmp_path / "fs", "64m") as fs:
        out = fs / "run"
        real, calls = PolicyRun.step, []

        def going_read_only(self, image):
            calls.append(1)
            if len(calls) == 4:  # after the commit at frame 2
                subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True)
            return real(self, image)

        monkeypatch.setattr(PolicyRun, "step", going_read_only)
        with pytest.raises(InputError) as exc:
            _run(streams[0], out)
        assert "(Read-only file system); the frames committed so far (2 frames done) are " in (
            str(exc.value)
        )
        monkeypatch.setattr(PolicyRun, "step", real)
        subprocess.run(["mount", "-o", "remount,rw", str(fs)], check=True)
        _run(streams[0], out, resume=True)
        _same_outputs(out, reference)


def test_eval_that_cannot_write_says_what_is_kept(streams, tmp_path, monkeypatch) -> None:
    import errno

    import memix.evaluation.report as report

    def full(*_a, **_kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(report, "write_report", full)
    kw = dict(tasks=("pose",), policies=["cut3r"], frames=(4,), plots=False, log=lambda m: None)
    with pytest.raises(InputError) as exc:
        run_eval(streams=[str(streams[0])], out=tmp_path, **kw)
    assert "cannot write (No space left on device); the job results stored so far" in str(exc.value)
    assert list((tmp_path / "jobs").rglob("n4.json"))
