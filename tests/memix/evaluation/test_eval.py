"""``memix eval`` end to end on short synthetic streams with the toy backbone."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from memix.evaluation import worker
from memix.evaluation.eval_cmd import run_eval

POLICIES = ["cut3r", "ttt3r", "ttt3r_memix"]
FRAMES = (4, 8)
PLOTS = ("ate_vs_frames.png", "trajectories.png", "depth_vs_horizon.png", "write_counts.png")


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


class Interrupted(Exception):
    pass


def _eval(streams, out, **kw):
    return run_eval(
        tasks=("pose", "depth", "recon"),
        policies=POLICIES,
        streams=[str(s) for s in streams],
        frames=FRAMES,
        out=out,
        threads=1,
        log=lambda _m: None,
        **{"scoring": {"recon_max_points": 3000}, **kw},
    )


def _table(out: Path) -> dict:
    return json.loads((out / "table.json").read_text())["table"]


@pytest.fixture(scope="module")
def reference(streams, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("eval_ref")
    _eval(streams, out)
    return out


def test_full_eval_writes_every_file(reference: Path) -> None:
    for name in ("report.md", "table.csv", "table.json", "settings.json", *PLOTS):
        assert (reference / name).stat().st_size > 0, name
    t = _table(reference)
    assert set(t) == {"pose", "depth", "recon"}
    for task in ("pose", "depth", "recon"):
        assert set(t[task]) == {"mean", "room_a", "room_b"}
        assert set(t[task]["mean"]) == {str(n) for n in FRAMES}
        row = t[task]["mean"]["8"]
        assert set(row) == set(POLICIES)
        first = next(iter(row["ttt3r_memix"].values()))
        assert first["base"] == "ttt3r" and first["rel_change"] is not None
    jobs = sorted((reference / "jobs").glob("*/*/n*.json"))
    assert len(jobs) == 2 * len(POLICIES) * len(FRAMES)
    job = json.loads((reference / "jobs/room_a/ttt3r_memix/n8.json").read_text())
    assert len(job["write_counts"]) == 12 and max(job["write_counts"]) <= 8  # toy-tiny: S = 12
    assert len(job["metrics"]["pose"]["positions_pred"]) == 8
    assert job["preprocessing"] == "resize"  # the toy streamer stretches 64x48 to 16x16
    assert job["metrics"]["depth"]["valid_pixels"] <= 8 * 48 * 64
    assert len(job["metrics"]["depth"]["per_frame_abs_rel"]) == 8
    # CUT3R writes every token every frame.
    cut3r = json.loads((reference / "jobs/room_a/cut3r/n8.json").read_text())
    assert cut3r["write_counts"] == [8] * 12
    assert not list(reference.rglob("*.tmp"))


def test_prefix_scoring_equals_separate_runs(streams, reference: Path, tmp_path: Path) -> None:
    # A run of only 4 frames gives the same numbers as the 4-frame prefix of the 8-frame run.
    said: list[str] = []
    run_eval(
        tasks=("pose", "depth", "recon"),
        policies=["ttt3r_memix"],
        streams=[str(streams[0])],
        frames=(4,),
        out=tmp_path,
        threads=1,
        scoring={"recon_max_points": 3000},
        plots=False,
        log=said.append,
    )
    assert any("no --weights given: backbone 'toy'" in m for m in said)  # random weights flagged
    a = json.loads((tmp_path / "jobs/room_a/ttt3r_memix/n4.json").read_text())["metrics"]
    b = json.loads((reference / "jobs/room_a/ttt3r_memix/n4.json").read_text())["metrics"]
    assert a == b


def test_resume_after_interruption(streams, reference: Path, tmp_path: Path, monkeypatch) -> None:
    real = worker.run_task
    calls = []
    fail = [True]

    def flaky(task, frames=None):
        calls.append(task.policy)
        if fail[0] and len(calls) == 3:
            raise Interrupted  # simulated interruption after two finished tasks
        return real(task, frames)

    monkeypatch.setattr(worker, "run_task", flaky)
    with pytest.raises(Interrupted):
        _eval(streams, tmp_path)
    assert len(list((tmp_path / "jobs").glob("*/*/n*.json"))) == 2 * len(FRAMES)
    calls.clear()
    fail[0] = False
    _eval(streams, tmp_path)
    assert len(calls) == 2 * len(POLICIES) - 2  # finished tasks are not recomputed
    assert _table(tmp_path) == _table(reference)
    # A third run recomputes nothing.
    calls.clear()
    _eval(streams, tmp_path)
    assert calls == []
    # Other settings into the same folder are refused.
    with pytest.raises(ValueError, match="other settings"):
        _eval(streams, tmp_path, stride=2)


def test_process_pool_matches_serial(streams, reference: Path, tmp_path: Path) -> None:
    _eval(streams, tmp_path, workers=2, plots=False)
    assert _table(tmp_path) == _table(reference)


def test_ray_local_matches_serial(streams, reference: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    _eval(streams, tmp_path, ray_address="local", plots=False)
    assert _table(tmp_path) == _table(reference)


def test_cli_eval(streams, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    cmd = [
        sys.executable, "-m", "memix.cli", "eval", "pose", "--backbone", "toy", "--policy", "cut3r",
        "--policy", "cut3r_memix", "--stream", str(streams[0]), "--frames", "4,6",
        "--out", str(out), "--threads", "1", "--no-plots",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    md = (out / "report.md").read_text()
    assert "## Camera pose" in md and "cut3r_memix" in md
    bad_cmd = [*cmd[: cmd.index("--frames")], "--frames", "1", "--out", str(out)]
    bad = subprocess.run(bad_cmd, capture_output=True, text=True)
    assert bad.returncode != 0 and "must be ≥ 2" in bad.stderr


def test_registration_does_not_import_torch() -> None:
    code = (
        "import sys, argparse\n"
        "from memix.evaluation.plugin import register_commands\n"
        "p = argparse.ArgumentParser(); register_commands(p.add_subparsers())\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


def test_too_short_stream_is_refused_up_front(streams, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="16 frames at stride 1, but --frames asks for 40"):
        run_eval(
            tasks=("pose",),
            policies=["cut3r"],
            streams=[str(streams[0])],
            frames=(40,),
            out=tmp_path,
            log=lambda _m: None,
        )


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--backbone", "toyy"], "unknown backbone 'toyy'. Did you mean 'toy'?"),
        (["--config", "toy-huge"], "toy backbone: unknown config 'toy-huge'"),
        (["--streamer-opt", "crop=false"], "--streamer-opt crop=False: backbone 'toy' refused"),
        (["--threads", "0"], "--threads must be ≥ 1, got 0"),
        (["--policy", "anchor.yaml"], "anchor 900 is out of range"),
    ],
)
def test_backbone_errors_come_before_the_folder_is_bound(extra, fragment, streams, tmp_path,
                                                          monkeypatch, capsys) -> None:  # fmt: skip
    """They used to fail in the first job, after <out>/settings.json was written, and that
    file then refused the corrected command ("holds results made with other settings")."""
    from memix.cli import main

    monkeypatch.chdir(tmp_path)
    Path("anchor.yaml").write_text("selector: {name: bottom_k, params: {k: 3, anchor: 900}}\n")
    argv = ["eval", "pose", "--backbone", "toy", "--policy", "cut3r", "--stream", str(streams[0]),
            "--frames", "4", "--out", "o", "--no-plots", "--threads", "1"]  # fmt: skip
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("memix: error: ") and fragment in err and "note:" not in err, err
    assert not Path("o").exists()
    assert main(argv) == 0
