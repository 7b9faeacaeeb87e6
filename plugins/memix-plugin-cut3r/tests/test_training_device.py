"""``train.py --device`` (issue #28: train on a GPU when one is available).

This machine has no GPU, so the device path is checked on torch's ``meta`` device, which
computes shapes only and, like a GPU, refuses any operation that mixes its tensors with CPU
ones: a training step whose every tensor follows the model's device there does so on
``cuda`` too. The option's own checks are tested with CUDA's availability patched.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    return training_modules("train", "train_args", "data", "model_io", "objective")


def _args(tr, tmp_path: Path, *extra: str):
    return tr["train_args"].parse_args(["--out", str(tmp_path / "run"), *extra], description="")


@pytest.mark.parametrize("norm", ["world-mean", "cut3r", "cut3r-metric"])
def test_a_training_step_follows_the_models_device(tr, tmp_path: Path, norm: str) -> None:
    cache = tr["data"].build_cache(tmp_path / "cache.npz", 2, 6, "synth", procs=1)
    b = tr["data"].sample_batch(
        cache, 0, 0, min_frames=3, max_frames=4, frames_per_batch=8, max_stride=1
    )
    args = _args(
        tr,
        tmp_path,
        "--step-direction-weight", "1", "--log-depth-weight", "0.5", "--tbptt", "2",
        "--norm", norm,
    )  # fmt: skip
    torch.manual_seed(0)
    model, _ = tr["model_io"].build_model("micro")
    model.to("meta")
    # the batch stays on the CPU, as train.py draws it; window_terms must move all of it
    terms = tr["train"].window_terms(args, model, b, b.imgs, slice(0, b.imgs.shape[0]))
    assert terms.total.device.type == "meta"
    assert terms.pose_dir.device.type == "meta"
    terms.total.backward()
    # (the ray-map encoder and the masked-token parameters take no part in image streams)
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert len(grads) > 50 and all(g.device.type == "meta" for g in grads)


def test_the_step_on_the_cpu_is_the_step_it_was(tr, tmp_path: Path) -> None:
    """``window_terms`` is the loss train.py computed inline before it existed."""
    cache = tr["data"].build_cache(tmp_path / "cache.npz", 2, 6, "synth", procs=1)
    b = tr["data"].sample_batch(
        cache, 0, 3, min_frames=2, max_frames=3, frames_per_batch=6, max_stride=1
    )
    args = _args(tr, tmp_path, "--step-direction-weight", "2")
    torch.manual_seed(0)
    model, _ = tr["model_io"].build_model("micro")
    got = tr["train"].window_terms(args, model, b, b.imgs, slice(1, b.imgs.shape[0]))
    ob = tr["objective"]
    gt = ob.make_targets(b.depth[1:], b.c2w[1:], b.K)
    r = tr["train"].rollout(model, b.imgs[1:])
    want = ob.cut3r_loss(
        r.pts_self, r.conf_self, r.pts_world, r.conf_world, r.pose, gt,
        alpha=args.alpha, pose_weight=args.pose_weight, step_direction_weight=2.0,
    )  # fmt: skip
    assert torch.equal(got.total, want.total)
    assert torch.equal(got.pose_dir, want.pose_dir)


@pytest.mark.parametrize(
    ("device", "message"),
    [
        ("gpu0", "'gpu0' is not a torch device; use cpu, cuda or cuda:N"),
        ("meta", "'meta' is a meta device; use cpu, cuda or cuda:N"),
    ],
)
def test_a_device_that_cannot_train_is_refused(tr, tmp_path, capsys, device, message) -> None:
    with pytest.raises(SystemExit) as exc:
        _args(tr, tmp_path, "--device", device)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_cuda_is_refused_where_torch_sees_none(tr, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit):
        _args(tr, tmp_path, "--device", "cuda")
    err = capsys.readouterr().err
    assert "--device cuda: torch sees no CUDA device here" in err
    assert "use --device cpu" in err


def test_cuda_checks_the_index_and_the_process_count(tr, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert _args(tr, tmp_path, "--device", "cuda:1").device == "cuda:1"
    with pytest.raises(SystemExit):
        _args(tr, tmp_path, "--device", "cuda:2")
    assert "has 2 CUDA device(s), cuda:0 to cuda:1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _args(tr, tmp_path, "--device", "cuda", "--procs", "2")
    assert "trains in one process; drop --procs 2" in capsys.readouterr().err


def test_the_device_is_not_part_of_the_run(tr) -> None:
    """A run checkpointed on a GPU may be resumed on a CPU and the other way round."""
    assert "device" not in tr["train_args"].RESUME_MUST_MATCH
