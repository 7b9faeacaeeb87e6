"""Bad inputs to ``memix run / eval / bench``: one message naming the option, file or frame (exit
status 2, no traceback), nothing half-written, resumes that refuse what they cannot continue."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from memix.cli import main
from memix.errors import InputError, MemixError
from memix.evaluation.eval_cmd import run_eval
from memix.evaluation.run_cmd import run_stream


def _cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


def _run_argv(stream: Path, out: Path, *extra: str) -> list[str]:
    return [
        "run", "--backbone", "toy", "--policy", "cut3r", "--stream", str(stream),
        "--out", str(out), "--frames", "3", "--threads", "1", "--no-progress", *extra,
    ]  # fmt: skip


def _case(tmp: Path, stream: Path, name: str) -> tuple[list[str], str]:
    """(argv, expected stderr fragment) for one bad ``memix run`` invocation."""
    out = tmp / "out"
    if name == "missing stream":
        return _run_argv(tmp / "nope.mcap", out), f"--stream {tmp / 'nope.mcap'}: no such file"
    if name == "stream is a folder":
        return _run_argv(tmp, out), f"--stream {tmp}: is a folder; give a stream .mcap file"
    if name == "not mcap":
        bad = tmp / "bad.mcap"
        bad.write_text("not mcap")
        return _run_argv(bad, out), f"{bad}: not an MCAP file"
    if name == "stride":
        return _run_argv(stream, out, "--stride", "0"), "--stride must be ≥ 1 (every k-th frame)"
    if name == "frames":
        return _run_argv(stream, out, "--frames", "-2"), "--frames must be ≥ 1"
    if name == "snapshot-every":
        return _run_argv(stream, out, "--snapshot-every", "0"), "--snapshot-every must be ≥ 1"
    if name == "option syntax":
        return _run_argv(stream, out, "--streamer-opt", "crop"), "'crop': expected KEY=VALUE"
    if name == "option unknown":
        return (
            _run_argv(stream, out, "--streamer-opt", "crop=false"),
            "--streamer-opt crop=False: backbone 'toy' refused it: ",
        )
    if name == "out is a file":
        out.write_text("x")
        return _run_argv(stream, out), f"--out {out}: exists and is not a folder"
    if name == "out under a file":
        (tmp / "f").write_text("x")
        bad = tmp / "f" / "out"
        return _run_argv(stream, bad), f"--out {bad}: cannot create the folder: {tmp / 'f'} is not"
    if name == "config":
        return (
            _run_argv(stream, out, "--config", "toy-huge"),
            "toy backbone: unknown config 'toy-huge'; valid: ['toy-small', 'toy-tiny']",
        )
    if name == "device":
        return (
            _run_argv(stream, out, "--device", "banana"),
            "--device 'banana': not a torch device; e.g. cpu, cuda, cuda:1, mps",
        )
    if name == "cuda index":  # no CUDA here, or fewer than 100 devices
        return _run_argv(stream, out, "--device", "cuda:99"), "--device cuda:99: "
    if name == "threads":  # the last --threads wins
        return _run_argv(stream, out, "--threads", "0"), "--threads must be ≥ 1, got 0"
    if name == "points":
        return _run_argv(stream, out, "--points-per-frame", "-5"), "--points-per-frame must be ≥ 0"
    if name == "quantile":  # NaN compared false everywhere: every point was dropped
        return _run_argv(stream, out, "--conf-quantile", "nan"), "--conf-quantile must be in [0, 1]"
    if name == "weights":
        w = tmp / "w.safetensors"
        return _run_argv(stream, out, "--weights", str(w)), f"--weights {w}: no such file"
    raise AssertionError(name)


@pytest.mark.parametrize(
    "name",
    [
        "missing stream",
        "stream is a folder",
        "not mcap",
        "stride",
        "frames",
        "snapshot-every",
        "option syntax",
        "option unknown",
        "out is a file",
        "out under a file",
        "config",
        "device",
        "cuda index",
        "threads",
        "points",
        "quantile",
        "weights",
    ],
)
def test_run_refuses_bad_input_with_one_message(name, streams, tmp_path, capsys) -> None:
    argv, fragment = _case(tmp_path, streams[0], name)
    rc, err = _cli(capsys, argv)
    assert rc == 2
    assert err.startswith("memix: error: ") and fragment in err, err
    if name == "cuda index":
        assert "CUDA is not available here" in err or "CUDA device(s) (cuda:0..cuda:" in err
    if name != "out is a file":  # every argument is checked before the output folder is made
        assert not (tmp_path / "out").exists()


def _partial(stream: Path, out: Path, **kw) -> dict:
    return run_stream(
        backbone="toy",
        policy=kw.pop("policy", "ttt3r_memix"),
        stream=str(stream),
        out=out,
        frames=8,
        snapshot_every=3,
        threads=1,
        progress=False,
        points_per_frame=20,
        **kw,
    )


@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        ("progress", "progress.json: unreadable (Expecting"),
        ("snapshot", "snapshot_00000003.safetensors: snapshot file changed since it was committed"),
        ("segment", "seg_00000000.npz: segment file missing"),
    ],
)
def test_resume_refuses_a_damaged_partial_run(damage, fragment, streams, tmp_path) -> None:
    _partial(streams[0], tmp_path, stop_after=4)
    work = tmp_path / ".work"
    if damage == "progress":
        (work / "progress.json").write_text("{half")
    elif damage == "snapshot":
        (work / "snapshot_00000003.safetensors").write_bytes(b"\x08" + bytes(20))
    else:
        (work / "seg_00000000.npz").unlink()
    with pytest.raises(InputError, match="rerun with --restart instead of --resume") as exc:
        _partial(streams[0], tmp_path, resume=True)
    assert fragment in str(exc.value)
    refused = r"holds a partial run( \(3 frames done\))?; pass --resume"  # unreadable: no count
    with pytest.raises(InputError, match=refused):
        _partial(streams[0], tmp_path)  # without --restart the damaged run is not thrown away
    assert _partial(streams[0], tmp_path, restart=True)["frames"] == 8


def test_resume_refuses_a_finished_run_with_other_settings(streams, tmp_path) -> None:
    _partial(streams[0], tmp_path)
    before = (tmp_path / "points.ply").read_bytes()
    with pytest.raises(InputError, match=r"the finished run in .* used other settings"):
        _partial(streams[0], tmp_path, policy="cut3r", resume=True)
    assert (tmp_path / "points.ply").read_bytes() == before


def test_interrupt_while_writing_outputs_leaves_no_partial_file(
    streams, tmp_path, monkeypatch
) -> None:
    """Ctrl-C during assembly: no temp file, no run.json claiming the outputs; --resume ends it."""
    import memix.evaluation.ply as ply

    ref = tmp_path / "ref"
    _partial(streams[0], ref)
    out = tmp_path / "out"
    _partial(streams[0], out, policy="cut3r")  # an older complete run in the same folder
    real = ply.write_ply

    def interrupted(*args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(ply, "write_ply", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _partial(streams[0], out, restart=True)
    monkeypatch.setattr(ply, "write_ply", real)
    assert not (out / "run.json").exists()
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    assert (out / ".work" / "progress.json").exists()
    _partial(streams[0], out, resume=True)
    for name in ("predictions.mcap", "points.ply", "trajectory.tum"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    assert json.loads((out / "run.json").read_text())["frames"] == 8


@pytest.mark.parametrize("fail_at", [1, 5])
def test_a_run_failing_mid_stream_leaves_no_empty_folder(
    fail_at, streams, tmp_path, monkeypatch
) -> None:
    """Before the first snapshot a failed run leaves nothing; after it, the resumable .work."""
    from memix.evaluation.runner import PolicyRun

    real, calls = PolicyRun.step, []

    def failing(self, image):
        calls.append(1)
        if len(calls) == fail_at:
            raise KeyboardInterrupt
        return real(self, image)

    monkeypatch.setattr(PolicyRun, "step", failing)
    out = tmp_path / "new" / "out"
    with pytest.raises(KeyboardInterrupt):
        _partial(streams[0], out)
    if fail_at == 1:
        assert not out.exists()
    else:  # frames 0..2 were snapshotted: --resume can continue
        assert sorted(p.name for p in out.iterdir()) == [".memix-run.json", ".work"]
        assert (out / ".work" / "progress.json").exists()


def _stream_with(path: Path, change) -> Path:
    """An 8-frame synthetic stream whose frame i is ``change(i, frame)``."""
    from memix_stream import Recorder
    from memix_stream.synth import generate

    with Recorder(path) as rec:
        for i, frame in enumerate(generate(8, width=64, height=48, seed=0)):
            rec.add(change(i, frame))
    return path


def _eval(stream: Path, out: Path, frames=(4, 8), tasks=("pose", "depth", "recon")) -> dict:
    run_eval(
        tasks=tasks,
        policies=["cut3r"],
        streams=[str(stream)],
        frames=frames,
        out=out,
        plots=False,
        log=lambda _msg: None,
    )
    return {
        n: json.loads((out / "jobs" / stream.stem / "cut3r" / f"n{n}.json").read_text())
        for n in frames
    }


def test_eval_scores_prefixes_before_a_frame_without_ground_truth(tmp_path) -> None:
    stream = _stream_with(
        tmp_path / "gap.mcap",
        lambda i, f: dataclasses.replace(f, pose=None, depth=None) if i == 5 else f,
    )
    res = _eval(stream, tmp_path / "out")
    assert res[4]["metrics"]["pose"]["ate"] >= 0
    assert res[4]["metrics"]["depth"]["abs_rel"] >= 0
    assert res[8]["metrics"]["pose"] == {
        "skipped": "no usable ground-truth pose for 1 of the first 8 frames (frame 5)"
    }
    assert res[8]["metrics"]["depth"] == {
        "skipped": "no usable ground-truth depth for 1 of the first 8 frames (frame 5)"
    }
    assert res[8]["metrics"]["recon"]["skipped"].startswith(
        "no usable ground-truth depth for 1 of the first 8 frames (frame 5); no usable "
        "ground-truth pose"
    )


def test_eval_refuses_depth_maps_of_different_shapes(tmp_path) -> None:
    stream = _stream_with(
        tmp_path / "shape.mcap",
        lambda i, f: dataclasses.replace(f, depth=f.depth[:20]) if i == 3 else f,
    )
    with pytest.raises(InputError) as exc:
        _eval(stream, tmp_path / "out", tasks=("depth",))
    assert str(exc.value) == (
        f"{stream}: frame 3: ground-truth depth has shape (20, 64), but frame 0's has (48, 64); "
        "every frame's depth must have the same shape"
    )


def test_eval_skips_pose_of_a_static_camera(tmp_path) -> None:
    first = {}

    def still(i, f):
        first.setdefault("pose", f.pose)
        return dataclasses.replace(f, pose=first["pose"])

    res = _eval(_stream_with(tmp_path / "still.mcap", still), tmp_path / "out", tasks=("pose",))
    assert res[8]["metrics"]["pose"]["skipped"].startswith(
        "no Sim(3) alignment on the first 8 frames: ref_poses: the 8 camera positions coincide "
        "(a static camera)"
    )


def test_ground_truth_poses_must_be_rigid_and_non_finite_ones_count_as_missing() -> None:
    from memix.evaluation.worker import stack_ground_truth

    eye = np.eye(4)
    lost = np.full((4, 4), -np.inf)  # how ScanNet marks a frame without a pose
    stacked, missing = stack_ground_truth([eye, lost, None, eye], "pose", "s.mcap")
    assert missing == (1, 2) and np.isnan(stacked[1:3]).all() and np.array_equal(stacked[3], eye)
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(InputError, match=r"^s\.mcap: frame 1: ground-truth pose is not a rigid"):
        stack_ground_truth([eye, scaled], "pose", "s.mcap")
    bottom = eye.copy()
    bottom[3, 0] = 1.0
    with pytest.raises(InputError, match="last row 0 0 0 1"):
        stack_ground_truth([bottom], "pose", "s.mcap")


def test_eval_refuses_damaged_output_folder(streams, tmp_path, capsys) -> None:
    from memix.run_folder import RunFolder

    out = tmp_path / "out"
    RunFolder(out, "eval", outputs=()).claim()  # an eval folder whose settings got damaged
    (out / "settings.json").write_text("{")
    argv = ["eval", "pose", "--backbone", "toy", "--policy", "cut3r", "--stream", str(streams[0]),
            "--frames", "4", "--out", str(out), "--no-plots"]  # fmt: skip
    rc, err = _cli(capsys, argv)
    assert rc == 2
    assert f"{out / 'settings.json'}: unreadable (Expecting" in err
    assert "Use a new --out folder or delete the old one." in err


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--workers", "0"], "--workers must be ≥ 1, got 0"),
        (["--stride", "0"], "--stride must be ≥ 1"),
        (["--frames", "40"], "16 frames at stride 1, but --frames asks for 40"),
        (["--max-depth", "nan"], "--max-depth must be a finite number > 0, got nan"),
        (["--post-clip-max", "-1"], "--post-clip-max must be a finite number > 0, got -1.0"),
        (["--recon-max-points", "0"], "--recon-max-points must be an integer ≥ 1, got 0"),
        (["--recon-crop", "-5"], "--recon-crop must be an integer ≥ 1 (pixels of the"),
    ],
)
def test_eval_refuses_bad_options(extra, fragment, streams, tmp_path, capsys) -> None:
    argv = ["eval", "pose", "--backbone", "toy", "--policy", "cut3r", "--stream", str(streams[0]),
            "--frames", "4", "--out", str(tmp_path / "o"), *extra]  # fmt: skip
    rc, err = _cli(capsys, argv)
    assert rc == 2 and fragment in err, err


@pytest.mark.parametrize(
    ("extra", "expected"),
    [([], 224), (["--recon-crop", "112"], 112), (["--recon-crop", "0"], None),
     (["--recon-crop", "None"], None)],
)  # fmt: skip
def test_eval_recon_crop_flag(extra, expected, monkeypatch) -> None:
    """Default: the official 224 window; 0 or none: the whole frame (None in the settings)."""
    import memix.evaluation.eval_cmd as eval_cmd

    seen: dict = {}
    monkeypatch.setattr(eval_cmd, "run_eval", lambda **kw: seen.update(kw) or {"pose": {}})
    argv = ["eval", "recon", "--backbone", "toy", "--policy", "cut3r", "--stream", "s.mcap",
            "--out", "o", *extra]  # fmt: skip
    assert main(argv) == 0
    assert seen["scoring"]["recon_crop"] == expected


def test_eval_recon_crop_flag_refuses_a_non_integer(capsys) -> None:
    argv = ["eval", "recon", "--backbone", "toy", "--policy", "cut3r", "--stream", "s.mcap",
            "--out", "o", "--recon-crop", "2.5"]  # fmt: skip
    with pytest.raises(SystemExit) as exc:  # an argparse usage error
        main(argv)
    assert exc.value.code == 2
    assert (
        "--recon-crop: expected a window side in pixels like 224, or 0 / none for the whole "
        "frame; got '2.5'" in capsys.readouterr().err
    )


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--size", "64"], "--size '64': expected WIDTHxHEIGHT in pixels, width first, e.g. 64x48"),
        (["--bases", "cut4r"], "no policy file or preset named 'cut4r'. Did you mean 'cut3r'?"),
        (["--fps-frames", "0"], "--fps-frames must be ≥ 1, got 0"),
        (["--stream", "/nonexistent/s.mcap"], "--stream /nonexistent/s.mcap: no such file"),
        (["--json", "/"], "--json /: is a folder; give a file name"),
    ],
)
def test_bench_refuses_bad_options_before_measuring(extra, fragment, capsys) -> None:
    rc, err = _cli(capsys, ["bench", "--backbone", "toy", "--frames", "100", *extra])
    assert rc == 2 and fragment in err, err


def test_input_errors_are_memix_errors_and_keep_their_builtin_bases() -> None:
    from memix.errors import InputFileNotFoundError

    assert issubclass(InputError, MemixError) and issubclass(InputError, ValueError)
    assert issubclass(InputFileNotFoundError, FileNotFoundError)


def test_eval_recomputes_a_policy_whose_file_changed(streams, tmp_path) -> None:
    """Same label, same settings, edited YAML: its stored results must not be reused."""
    policy = tmp_path / "mine.yaml"
    policy.write_text("selector: {name: bottom_k, params: {k: 3}}\n")
    out = tmp_path / "out"
    kw = dict(tasks=("pose",), streams=[str(streams[0])], frames=(4,), out=out, plots=False)
    said: list[str] = []
    run_eval(policies=[str(policy)], log=said.append, **kw)
    job = out / "jobs" / "room_a" / "mine" / "n4.json"
    first = json.loads(job.read_text())
    run_eval(policies=[str(policy)], log=said.append, **kw)
    assert said[-2] == "0 task(s) run, 1 already complete"  # unchanged: reused
    policy.write_text("selector: {name: bottom_k, params: {k: 10}}\n")
    run_eval(policies=[str(policy)], log=said.append, **kw)
    second = json.loads(job.read_text())
    assert said[-2] == "1 task(s) run, 0 already complete"  # edited: recomputed
    assert second["policy_fingerprint"] != first["policy_fingerprint"]
    assert second["write_counts"] != first["write_counts"]


def test_a_replaced_stream_is_not_resumed_or_reused(streams, tmp_path) -> None:
    import shutil

    stream = tmp_path / "s.mcap"
    shutil.copy(streams[0], stream)
    _partial(stream, tmp_path / "run", stop_after=4)
    shutil.copy(streams[1], stream)  # same path, other frames
    with pytest.raises(InputError, match=r"the partial run in .* used other settings"):
        _partial(stream, tmp_path / "run", resume=True)
    said: list[str] = []
    kw = dict(tasks=("pose",), policies=["cut3r"], frames=(4,), out=tmp_path / "ev", plots=False)
    run_eval(streams=[str(stream)], log=said.append, **kw)
    shutil.copy(streams[0], stream)
    run_eval(streams=[str(stream)], log=said.append, **kw)
    assert said[-2] == "1 task(s) run, 0 already complete"
    run_eval(streams=[str(stream)], log=said.append, **kw)
    assert said[-2] == "0 task(s) run, 1 already complete"


def _toy_weights(path: Path, shift: float) -> Path:
    """toy-tiny weights with every parameter moved by ``shift`` (another "training run")."""
    import torch
    from safetensors.torch import save_file

    from memix.testing.toy import ToyRecurrentModel

    model = ToyRecurrentModel("toy-tiny")
    with torch.no_grad():
        for p in model.parameters():
            p.add_(shift)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    return path


def test_retrained_weights_at_the_same_path_are_not_reused(streams, tmp_path) -> None:
    """A weights file replaced in place is other settings for eval (folder refused) and for a
    run's resume; the same file again is reused."""
    weights = _toy_weights(tmp_path / "w.safetensors", 0.01)
    said: list[str] = []
    kw = dict(tasks=("pose",), policies=["cut3r"], streams=[str(streams[0])], frames=(4,),
              out=tmp_path / "ev", plots=False, weights=str(weights), log=said.append)  # fmt: skip
    run_eval(**kw)
    run_eval(**kw)
    assert said[-2] == "0 task(s) run, 1 already complete"
    settings = json.loads((tmp_path / "ev" / "settings.json").read_text())
    assert len(settings["settings"]["weights_content"]) == 16
    _toy_weights(weights, 0.02)
    with pytest.raises(InputError, match=r"holds results made with other settings"):
        run_eval(**kw)

    run_w = _toy_weights(tmp_path / "r.safetensors", 0.01)
    _partial(streams[0], tmp_path / "run", stop_after=4, weights=str(run_w))
    _toy_weights(run_w, 0.02)
    with pytest.raises(InputError, match=r"the partial run in .* used other settings"):
        _partial(streams[0], tmp_path / "run", resume=True, weights=str(run_w))
    _toy_weights(run_w, 0.01)
    done = _partial(streams[0], tmp_path / "run", resume=True, weights=str(run_w))
    assert done["frames"] == 8


def test_eval_on_ray_without_ray_installed_is_one_message(streams, tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    argv = ["eval", "pose", "--backbone", "toy", "--policy", "cut3r", "--stream", str(streams[0]),
            "--frames", "4", "--out", str(tmp_path), "--ray", "local", "--no-plots"]  # fmt: skip
    rc, err = _cli(capsys, argv)
    assert rc == 2 and "--ray needs the 'ray' extra: pip install 'memix[ray]'" in err
