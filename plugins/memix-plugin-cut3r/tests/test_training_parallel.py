"""Data-parallel training (``training/parallel.py``, ``train.py --procs``).

The contract: an N-process run is the 1-process run up to float rounding (each worker
takes a share of every batch's windows, scales its loss by that share, and the gradients
are summed), stays deterministic and resumable, and refuses what it cannot do.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    return training_modules("train", "parallel", "model_io", "objective", "rollout")


def _train(tr, out: Path, *extra: str) -> int:
    # B = 12 // T windows for T in 2..4: 3 to 6, so some batches split unevenly (1 + 2)
    args = [
        "--out", str(out), "--config", "micro", "--cache", str(out.parent / "cache.npz"),
        "--num-seqs", "3", "--seq-len", "8", "--min-frames", "2", "--max-frames", "4",
        "--frames-per-batch", "12", "--val-frames", "3", "--log-every", "1",
        "--val-every", "3", "--ckpt-every", "100", "--warmup", "2", "--threads", "1",
    ]  # fmt: skip
    return tr["train"].main([*args, *extra])


def _losses(path: Path) -> list[tuple[int, float]]:
    with path.open() as f:
        return [(int(r["step"]), float(r["loss"])) for r in csv.DictReader(f)]


def test_shard_splits_windows_contiguously_and_evenly(tr) -> None:
    shard = tr["parallel"].shard
    for world in range(1, 5):
        for n in range(10):
            parts = [shard(n, r, world) for r in range(world)]
            assert [i for s in parts for i in range(n)[s]] == list(range(n))
            sizes = [s.stop - s.start for s in parts]
            assert max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError, match=r"rank must be in 0\.\.1"):
        shard(4, 2, 2)


def test_share_weighted_shard_gradients_sum_to_the_whole_batch_gradient(tr) -> None:
    """The identity the workers rely on, checked in one process on an uneven split (in
    float64, so that what is left is rounding far below any real error)."""
    objective, rollout = tr["objective"], tr["rollout"].rollout
    torch.manual_seed(0)
    model, _ = tr["model_io"].build_model("micro")
    model = model.double()
    rng = torch.Generator().manual_seed(1)
    b, t, h, w = 3, 3, 48, 64
    depth = 1.0 + 4.0 * torch.rand(b, t, h, w, generator=rng, dtype=torch.float64)
    c2w = torch.eye(4, dtype=torch.float64).repeat(b, t, 1, 1)
    c2w[..., :3, 3] = torch.randn(b, t, 3, generator=rng, dtype=torch.float64)
    K = torch.tensor([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]], dtype=torch.float64)
    imgs = 2 * torch.rand(b, t, 3, h, w, generator=rng, dtype=torch.float64) - 1

    def grads(sl: slice, scale: float) -> list[torch.Tensor]:
        model.zero_grad(set_to_none=True)
        gt = objective.make_targets(depth[sl], c2w[sl], K)
        r = rollout(model, imgs[sl])
        terms = objective.cut3r_loss(
            r.pts_self, r.conf_self, r.pts_world, r.conf_world, r.pose, gt, pose_weight=2.0
        )
        (terms.total * scale).backward()
        # parameters off the loss's path (the unused ray encoder) have no gradient
        return [
            torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in model.parameters()
        ]

    whole = grads(slice(0, b), 1.0)
    parts = [tr["parallel"].shard(b, r, 2) for r in range(2)]
    assert [s.stop - s.start for s in parts] == [1, 2]
    summed = [sum(g) for g in zip(*(grads(s, (s.stop - s.start) / b) for s in parts), strict=True)]
    for g_whole, g_sum in zip(whole, summed, strict=True):
        torch.testing.assert_close(g_sum, g_whole, rtol=1e-9, atol=1e-12)


def test_two_processes_train_the_same_run_as_one(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "one", "--steps", "6") == 0
    assert _train(tr, tmp_path / "two", "--steps", "6", "--procs", "2") == 0
    one, two = _losses(tmp_path / "one" / "log.csv"), _losses(tmp_path / "two" / "log.csv")
    assert [s for s, _ in two] == [s for s, _ in one] == list(range(1, 7))
    for (_, a), (_, b) in zip(one, two, strict=True):
        assert b == pytest.approx(a, rel=1e-4)
    a = torch.load(tmp_path / "one" / "ckpt.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "two" / "ckpt.pt", weights_only=False)["model"]
    # AdamW normalises each gradient entry, so rounding can move a weight by up to ~lr
    # (5e-4) per step where its gradient is near zero; a wrong gradient moves far more
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 2e-3
    # parameters off the loss's path get no gradient, hence no weight decay, in either run
    unused = [k for k in a if "ray_map" in k or k == "masked_img_token"]
    assert unused and all(torch.equal(a[k], b[k]) for k in unused)
    with (tmp_path / "two" / "val.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["3", "6"]  # rank 0 alone writes
    assert (tmp_path / "two" / "weights.safetensors").is_file()


def test_two_process_run_stopped_and_resumed_is_bit_identical(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "full", "--steps", "6", "--procs", "2") == 0
    assert _train(tr, tmp_path / "cut", "--steps", "6", "--procs", "2", "--stop-after", "3") == 0
    # a spent --max-minutes stops both workers at the same (next logged) step
    two = ("--steps", "6", "--procs", "2", "--resume")
    assert _train(tr, tmp_path / "cut", *two, "--max-minutes", "1e-9") == 0
    assert torch.load(tmp_path / "cut" / "ckpt.pt", weights_only=False)["step"] == 4
    assert _train(tr, tmp_path / "cut", *two) == 0
    a = torch.load(tmp_path / "full" / "ckpt.pt", weights_only=False)
    b = torch.load(tmp_path / "cut" / "ckpt.pt", weights_only=False)
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert _losses(tmp_path / "full" / "log.csv") == _losses(tmp_path / "cut" / "log.csv")


def test_bad_process_arguments_are_refused_clearly(tr, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "x", "--steps", "2", "--procs", "0")
    assert "--procs and --threads must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "x", "--steps", "2", "--procs", "2", "--fresh-scenes")
    assert "use it with --procs 1" in capsys.readouterr().err


def test_init_that_does_not_fit_is_refused_before_the_workers_fork(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "a", "--steps", "3", "--keep-val-weights") == 0
    weights = tmp_path / "a" / "weights_step3.safetensors"
    with pytest.raises(SystemExit, match="do not fit --config"):
        _train(tr, tmp_path / "b", "--steps", "2", "--procs", "2", "--config", "tiny",
               "--init", str(weights))  # fmt: skip
    assert not (tmp_path / "b").exists()  # refused before anything was written
    assert _train(tr, tmp_path / "c", "--steps", "3", "--procs", "2", "--init", str(weights)) == 0
