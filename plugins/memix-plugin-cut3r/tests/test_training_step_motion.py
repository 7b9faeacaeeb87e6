"""``train.py --step-direction-weight`` (training/step_motion.py, issue #28).

* the step-direction loss on hand-computed cases: its weighting by true step length, its
  frame (the earlier camera's axes), its scale invariance, its edge cases, and that its
  gradient reaches translations only;
* ``objective.cut3r_loss`` at weight 0 is the loss it was (bit for bit) and reports the
  term; at weight w it adds w times it;
* a log written before a column existed is widened, not corrupted, when a run appends;
* ``train.py`` trains with it, logs it, and a resume that changes it is refused.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    return training_modules("train", "objective", "step_motion")


def _poses(centres: list[list[float]], quats: list[list[float]] | None = None) -> torch.Tensor:
    """One sequence's poses ``[1, T, 7]`` (t, q = w, x, y, z; identity rotations default)."""
    t = torch.tensor(centres, dtype=torch.float64)
    q = torch.tensor(quats or [[1.0, 0.0, 0.0, 0.0]] * len(centres), dtype=torch.float64)
    return torch.cat([t, q], -1)[None]


def _loss(tr, pred: torch.Tensor, gt: torch.Tensor, z: float = 1.0) -> float:
    rot = tr["objective"].quat_to_matrix
    sm = tr["step_motion"]
    out = sm.step_direction_loss(pred, rot(pred[..., 3:]), gt, rot(gt[..., 3:]), torch.tensor([z]))
    return float(out)


def test_steps_are_weighted_by_their_true_length(tr) -> None:
    """Two true steps of 1 m and 3 m along x; the first predicted right, the second at
    90° (then reversed): (1·0 + 3·1) / 4 = 0.75, then (1·0 + 3·2) / 4 = 1.5."""
    gt = _poses([[0, 0, 0], [1, 0, 0], [4, 0, 0]])
    assert _loss(tr, _poses([[0, 0, 0], [2, 0, 0], [2, 5, 0]]), gt) == pytest.approx(0.75)
    assert _loss(tr, _poses([[0, 0, 0], [2, 0, 0], [1, 0, 0]]), gt) == pytest.approx(1.5)
    assert _loss(tr, gt.clone(), gt) == pytest.approx(0.0, abs=1e-12)
    assert _loss(tr, gt * torch.tensor([7.0, 7, 7, 1, 1, 1, 1]), gt) == pytest.approx(
        0.0, abs=1e-12
    )
    assert _loss(tr, -gt * torch.tensor([1.0, 1, 1, -1, -1, -1, -1]), gt) == pytest.approx(2.0)


def test_steps_are_seen_from_the_earlier_camera(tr) -> None:
    """Camera 0 turned 90° about z: a world step along +y is a step along its own +x."""
    s = math.sqrt(0.5)
    gt = _poses([[0, 0, 0], [0, 1, 0]], [[s, 0, 0, s], [s, 0, 0, s]])
    rot = tr["objective"].quat_to_matrix(gt[..., 3:])
    step = tr["step_motion"].camera_steps(gt, rot)
    torch.testing.assert_close(step, torch.tensor([[[1.0, 0.0, 0.0]]], dtype=torch.float64))
    # the same world step predicted by an unturned camera points the wrong way in its axes
    pred = _poses([[0, 0, 0], [0, 1, 0]])
    assert _loss(tr, pred, gt) == pytest.approx(1.0)


def test_one_frame_or_no_motion_gives_zero(tr) -> None:
    assert _loss(tr, _poses([[1, 2, 3]]), _poses([[0, 0, 0]])) == 0.0
    still = _poses([[0, 0, 0], [0, 0, 0], [0, 0, 0]])
    assert _loss(tr, _poses([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), still) == 0.0


def test_the_gradient_reaches_translations_only(tr) -> None:
    torch.manual_seed(0)
    pred = torch.randn(2, 5, 7, dtype=torch.float64, requires_grad=True)
    gt = torch.randn(2, 5, 7, dtype=torch.float64)
    rot = tr["objective"].quat_to_matrix
    q = pred[..., 3:] / pred[..., 3:].norm(dim=-1, keepdim=True)
    loss = tr["step_motion"].step_direction_loss(
        pred, rot(q), gt, rot(gt[..., 3:]), torch.ones(2, dtype=torch.float64)
    )
    loss.backward()
    assert pred.grad[..., :3].abs().sum() > 0
    assert torch.equal(pred.grad[..., 3:], torch.zeros_like(pred.grad[..., 3:]))


def _loss_inputs(tr):
    torch.manual_seed(1)
    b, t, h, w = 2, 4, 3, 5
    depth = torch.rand(b, t, h, w) + 1.0
    c2w = torch.eye(4, dtype=torch.float64).repeat(b, t, 1, 1)
    c2w[..., :3, 3] = torch.randn(b, t, 3, dtype=torch.float64)
    K = torch.tensor([[4.0, 0, 2.5], [0, 4.0, 1.5], [0, 0, 1]])
    gt = tr["objective"].make_targets(depth, c2w, K)
    pose = torch.cat(
        [torch.randn(b, t, 3), torch.nn.functional.normalize(torch.randn(b, t, 4))], -1
    )
    pred = (
        gt.pts_self + 0.1 * torch.randn_like(gt.pts_self),
        torch.rand(b, t, h, w) + 1.0,
        gt.pts_world + 0.1 * torch.randn_like(gt.pts_world),
        torch.rand(b, t, h, w) + 1.0,
        pose,
    )
    return pred, gt


def test_cut3r_loss_at_weight_zero_is_unchanged_and_reports_the_term(tr) -> None:
    obj = tr["objective"]
    pred, gt = _loss_inputs(tr)
    base = obj.cut3r_loss(*pred, gt, pose_weight=3.0)
    old_total = base.self_pts + base.world_pts + 3.0 * (base.pose_t + base.pose_q)
    assert torch.equal(base.total, old_total)
    assert 0 < float(base.pose_dir) <= 2
    weighted = obj.cut3r_loss(*pred, gt, pose_weight=3.0, step_direction_weight=0.5)
    torch.testing.assert_close(weighted.total, base.total + 0.5 * base.pose_dir)
    assert torch.equal(weighted.pose_dir, base.pose_dir)


def test_an_older_log_is_widened_when_a_new_column_is_appended(tr, tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("step,loss\n10,1.5\n20,1.25\n")
    tr["train"].append_csv(
        path, ["step", "loss", "pose_dir"], {"step": 30, "loss": 1.0, "pose_dir": 0.4}
    )
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["step", "loss", "pose_dir"]
    assert [r["pose_dir"] for r in rows] == ["", "", "0.4"]
    assert [r["step"] for r in rows] == ["10", "20", "30"]
    tr["train"].drop_rows_after(path, 20)  # a resume still reads every old row as whole
    with path.open(newline="") as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["10", "20"]


def _train(tr, out: Path, *extra: str) -> int:
    args = [
        "--out", str(out), "--config", "micro", "--cache", str(out.parent / "cache.npz"),
        "--num-seqs", "2", "--seq-len", "8", "--min-frames", "2", "--max-frames", "4",
        "--frames-per-batch", "4", "--val-frames", "3", "--log-every", "2",
        "--val-every", "100", "--ckpt-every", "100", "--warmup", "2",
        "--threads", str(torch.get_num_threads()),
    ]  # fmt: skip
    return tr["train"].main([*args, *extra])


def test_train_logs_the_term_and_a_resume_must_keep_its_weight(tr, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert _train(tr, out, "--steps", "2", "--step-direction-weight", "2") == 0
    with (out / "log.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(0 <= float(r["pose_dir"]) <= 2 for r in rows)
    capsys.readouterr()
    assert _train(tr, out, "--steps", "4", "--resume") == 2
    assert "--step-direction-weight: checkpoint 2.0, now 0.0" in capsys.readouterr().err
    assert _train(tr, out, "--steps", "4", "--resume", "--step-direction-weight", "2") == 0
