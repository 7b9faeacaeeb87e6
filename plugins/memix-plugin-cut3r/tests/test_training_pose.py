"""Issue #28's pose diagnostics: the quaternion scale trap and two-frame registration.

* quat_scale.py: rescaling the pose head's quaternion rows changes no output (the
  quaternion is normalised) and brings its raw norm to about 1; ``train.py
  --rescale-quat`` applies it once, at the start of a run, never on ``--resume``, and
  holds the quaternion rows' norm fixed after every step;
* pair_registration.py: its scale-free pose errors on hand-computed cases.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    return training_modules("train", "model_io", "quat_scale", "rollout", "pair_registration")


def _rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_rescaling_the_quaternion_output_changes_no_output(tr) -> None:
    torch.manual_seed(0)
    net, _ = tr["model_io"].build_model("micro")
    with torch.no_grad():  # a raw quaternion far from unit norm, like the shipped file's
        net.downstream_head.pose_head.mlp.fc2.bias[3] = 20.0
    h, w = net.cfg.img_size
    imgs = torch.rand(1, 3, 3, h, w) * 2 - 1
    before = tr["rollout"].rollout(net, imgs)
    measured = tr["quat_scale"].raw_quaternion_norm(net, imgs)
    assert measured > 10
    factor = tr["quat_scale"].normalise_quaternion_output(net, imgs)
    assert factor == float(f"{measured:.2g}")
    assert tr["quat_scale"].raw_quaternion_norm(net, imgs) == pytest.approx(
        measured / factor, rel=1e-5
    )
    assert abs(measured / factor - 1) < 0.05
    after = tr["rollout"].rollout(net, imgs)
    for name in ("pose", "pts_self", "pts_world", "conf_self", "conf_world"):
        torch.testing.assert_close(
            getattr(after, name), getattr(before, name), rtol=1e-5, atol=1e-6
        )


def test_holding_the_quaternion_block_norm_changes_no_output(tr) -> None:
    torch.manual_seed(1)
    net, _ = tr["model_io"].build_model("micro")
    h, w = net.cfg.img_size
    imgs = torch.rand(1, 2, 3, h, w) * 2 - 1
    before = tr["rollout"].rollout(net, imgs).pose
    qs = tr["quat_scale"]
    target = qs.quaternion_block_norm(net) / 3.0
    qs.hold_quaternion_block_norm(net, target)
    assert qs.quaternion_block_norm(net) == pytest.approx(target, rel=1e-6)
    torch.testing.assert_close(tr["rollout"].rollout(net, imgs).pose, before)


def test_rescale_refuses_a_non_positive_factor(tr) -> None:
    net, _ = tr["model_io"].build_model("micro")
    with pytest.raises(ValueError, match="factor must be > 0"):
        tr["quat_scale"].rescale_quaternion_output(net, 0.0)


def _train(tr, out: Path, *extra: str) -> int:
    args = [
        "--out", str(out), "--config", "micro", "--cache", str(out.parent / "cache.npz"),
        "--num-seqs", "2", "--seq-len", "8", "--min-frames", "2", "--max-frames", "3",
        "--frames-per-batch", "4", "--val-frames", "3", "--log-every", "2",
        "--val-every", "100", "--ckpt-every", "2", "--warmup", "1",
        "--threads", str(torch.get_num_threads()),
    ]  # fmt: skip
    return tr["train"].main([*args, *extra])


def test_train_rescales_the_quaternion_once_and_not_on_resume(tr, tmp_path, capsys) -> None:
    out = tmp_path / "run"
    assert _train(tr, out, "--steps", "2", "--rescale-quat") == 0
    assert "quaternion outputs divided by" in capsys.readouterr().out
    norms = []
    for steps in ("2", "4"):
        if steps == "4":
            assert _train(tr, out, "--steps", "4", "--rescale-quat", "--resume") == 0
            said = capsys.readouterr().out
            assert "resumed at step 2" in said
            assert "quaternion outputs divided by" not in said
        ck = torch.load(out / "ckpt.pt", map_location="cpu", weights_only=False)
        assert ck["step"] == int(steps)
        net, _ = tr["model_io"].build_model("micro")
        net.load_state_dict(ck["model"])
        norms.append(tr["quat_scale"].quaternion_block_norm(net))
    assert norms[1] == pytest.approx(norms[0], rel=1e-5)  # held through the steps and the resume
    assert float(f"{norms[0]:.3g}") == pytest.approx(norms[0], rel=1e-6)  # a 3-digit target


def test_a_resumed_rescaled_run_is_bit_identical(tr, tmp_path) -> None:
    straight, halves = tmp_path / "straight", tmp_path / "halves"
    assert _train(tr, straight, "--steps", "4", "--rescale-quat") == 0
    assert _train(tr, halves, "--steps", "2", "--rescale-quat") == 0
    assert _train(tr, halves, "--steps", "4", "--rescale-quat", "--resume") == 0
    a = torch.load(straight / "ckpt.pt", map_location="cpu", weights_only=False)["model"]
    b = torch.load(halves / "ckpt.pt", map_location="cpu", weights_only=False)["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_rotation_angle_and_relative_pose(tr) -> None:
    pr = tr["pair_registration"]
    assert pr.rotation_angle_deg(_rot_z(30.0)) == pytest.approx(30.0)
    assert pr.rotation_angle_deg(np.eye(3)) == 0.0
    a, b = np.eye(4), np.eye(4)
    a[:3, :3], a[:3, 3] = _rot_z(90.0), [1.0, 0.0, 0.0]
    b[:3, 3] = [1.0, 2.0, 0.0]
    rel = pr.relative_pose(a, b)  # b is 2 m along a's x axis, which is the world's y
    np.testing.assert_allclose(rel[:3, 3], [2.0, 0.0, 0.0], atol=1e-12)
    assert pr.rotation_angle_deg(rel[:3, :3]) == pytest.approx(90.0)


def test_translation_residual_is_scale_free(tr) -> None:
    res = tr["pair_registration"].translation_residual
    t = np.array([0.0, 0.0, 0.2])
    assert res(np.array([0.0, 0.0, 5.0]), t) == pytest.approx(0.0)  # any scale is fine
    assert res(np.zeros(3), t) == 1.0  # identity poses
    assert res(np.array([1.0, 0.0, 0.0]), t) == pytest.approx(1.0)  # at 90 degrees
    assert res(np.array([0.0, 0.0, -1.0]), t) == pytest.approx(1.0)  # opposite: s = 0
    assert res(np.array([1.0, 0.0, 1.0]), t) == pytest.approx(np.sin(np.pi / 4))
    with pytest.raises(ValueError, match="true translation is zero"):
        res(t, np.zeros(3))


def test_pair_errors_of_identity_predictions_are_the_true_motion(tr) -> None:
    pr = tr["pair_registration"]
    true = np.eye(4)
    true[:3, :3], true[:3, 3] = _rot_z(8.0), [0.1, 0.0, 0.2]
    perfect = true.copy()
    perfect[:3, 3] *= 3.0  # right direction, other scale
    e = pr.pair_errors({"identity": np.eye(4), "perfect": perfect}, true)
    assert e.rot_true == pytest.approx(8.0)
    assert e.rot["identity"] == pytest.approx(8.0)
    assert e.trans["identity"] == 1.0
    assert e.rot["perfect"] == pytest.approx(0.0, abs=1e-6)
    assert e.trans["perfect"] == pytest.approx(0.0, abs=1e-12)


def test_pair_starts_spread_over_the_stream(tr) -> None:
    starts = tr["pair_registration"].pair_starts
    assert starts(10, 4, 3) == [0, 2, 5]
    assert starts(10, 9, 5) == [0]
    with pytest.raises(ValueError, match="needs at least 11 frames"):
        starts(10, 10, 2)
