"""The trainer of the shipped weights (``training/``): objective, batches, resume, init, choice.

Runs ``train.py`` on the ``micro`` configuration (same structure as ``tiny``, toy widths)
with a two-scene cache, so a few steps take seconds. Checks the properties issue #6 asks
of the training script: deterministic by seed, resumable bit-identically, and that the
objective is CUT3R's (scale-invariant, confidence-weighted).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    """The training modules, imported from training/."""
    return training_modules(
        "train",
        "objective",
        "data",
        "model_io",
        "select_weights",
        "state_use",
        "validation",
        "revalidate",
        "rollout",
        "throughput",
    )


def _train(tr, out: Path, *extra: str) -> int:
    args = [
        "--out", str(out), "--config", "micro", "--cache", str(out.parent / "cache.npz"),
        "--num-seqs", "2", "--seq-len", "8", "--min-frames", "2", "--max-frames", "4",
        "--frames-per-batch", "4", "--val-frames", "3", "--log-every", "2",
        "--val-every", "3", "--ckpt-every", "100", "--warmup", "2",
        "--threads", str(torch.get_num_threads()),
    ]  # fmt: skip
    return tr["train"].main([*args, *extra])


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_stopped_and_resumed_run_equals_uninterrupted_run(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "full", "--steps", "6") == 0
    assert _train(tr, tmp_path / "cut", "--steps", "6", "--stop-after", "3") == 0
    assert _train(tr, tmp_path / "cut", "--steps", "6", "--resume") == 0
    a = torch.load(tmp_path / "full" / "ckpt.pt", weights_only=False)
    b = torch.load(tmp_path / "cut" / "ckpt.pt", weights_only=False)
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    loss = [(r["step"], r["loss"]) for r in _rows(tmp_path / "full" / "log.csv")]
    assert loss == [(r["step"], r["loss"]) for r in _rows(tmp_path / "cut" / "log.csv")]
    assert [r["step"] for r in _rows(tmp_path / "full" / "val.csv")] == ["3", "6"]
    assert (tmp_path / "full" / "weights.safetensors").is_file()
    assert (tmp_path / "full" / "curves.png").is_file()


def test_resume_after_a_kill_between_checkpoints_logs_every_step_once(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "full", "--steps", "6") == 0
    cut = tmp_path / "cut"
    assert _train(tr, cut, "--steps", "6", "--stop-after", "3") == 0
    # a run killed after its step-3 checkpoint had already logged steps 4 and 6
    for name in ("log.csv", "val.csv"):
        rows = _rows(cut / name)
        with (cut / name).open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writerows([{**rows[-1], "step": "4"}, {**rows[-1], "step": "6"}])
            f.write("2")  # the kill tore the last row (a prefix of a later row, "2x,...")
    assert _train(tr, cut, "--steps", "6", "--resume") == 0
    for name, value in (("log.csv", "loss"), ("val.csv", "abs_rel")):
        full = [(r["step"], r[value]) for r in _rows(tmp_path / "full" / name)]
        assert [(r["step"], r[value]) for r in _rows(cut / name)] == full


def test_max_minutes_checkpoints_at_the_next_logged_step_and_resumes_exactly(
    tr, tmp_path: Path, capsys
) -> None:
    assert _train(tr, tmp_path / "full", "--steps", "6") == 0
    cut = tmp_path / "cut"
    assert _train(tr, cut, "--steps", "6", "--max-minutes", "1e-9") == 0  # spent at once
    assert "stopped after step 2 (--max-minutes 1e-09 spent)" in capsys.readouterr().out
    assert torch.load(cut / "ckpt.pt", weights_only=False)["step"] == 2  # log-every 2
    assert not (cut / "weights.safetensors").exists()
    assert _train(tr, cut, "--steps", "6", "--resume", "--max-minutes", "600") == 0
    a = torch.load(tmp_path / "full" / "ckpt.pt", weights_only=False)
    b = torch.load(cut / "ckpt.pt", weights_only=False)
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    loss = [(r["step"], r["loss"]) for r in _rows(tmp_path / "full" / "log.csv")]
    assert loss == [(r["step"], r["loss"]) for r in _rows(cut / "log.csv")]
    for bad in ("0", "-5", "nan", "inf"):
        with pytest.raises(SystemExit):
            _train(tr, tmp_path / "bad", "--steps", "2", "--max-minutes", bad)
        assert "--max-minutes must be a number of minutes > 0" in capsys.readouterr().err


def test_resume_without_checkpoint_is_a_clear_error(tr, tmp_path: Path, capsys) -> None:
    assert _train(tr, tmp_path / "none", "--steps", "2", "--resume") == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_init_loads_weights_and_refuses_another_architecture(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "a", "--steps", "3", "--keep-val-weights") == 0
    weights = tmp_path / "a" / "weights_step3.safetensors"
    model, _ = tr["model_io"].build_model("micro")
    tr["train"].load_init(model, weights)
    saved = torch.load(tmp_path / "a" / "ckpt.pt", weights_only=False)["model"]
    for k, v in model.state_dict().items():
        assert torch.equal(v, saved[k]), k
    other, _ = tr["model_io"].build_model("tiny")
    with pytest.raises(SystemExit, match="do not fit --config"):
        tr["train"].load_init(other, weights)
    with pytest.raises(SystemExit, match="no file"):
        tr["train"].load_init(model, tmp_path / "missing.safetensors")
    # a new run from --init starts at step 0 and trains (its first val is at step 3)
    assert _train(tr, tmp_path / "b", "--steps", "3", "--init", str(weights)) == 0
    assert torch.load(tmp_path / "b" / "ckpt.pt", weights_only=False)["step"] == 3


def _targets(tr, b: int = 1, t: int = 3):
    rng = np.random.default_rng(0)
    depth = torch.from_numpy(rng.uniform(1.0, 4.0, (b, t, 6, 8)).astype(np.float32))
    c2w = np.tile(np.eye(4), (b, t, 1, 1))
    c2w[:, :, :3, 3] = rng.normal(size=(b, t, 3))
    c2w[:, 0] = np.eye(4)
    K = torch.tensor([[6.0, 0, 4], [0, 6.0, 3], [0, 0, 1]], dtype=torch.float64)
    return tr["objective"].make_targets(depth, torch.from_numpy(c2w), K)


def _scaled_prediction(gt, scale: float) -> tuple:
    """``cut3r_loss`` arguments predicting the ground truth ``gt`` at ``scale``, confidence 1."""
    one = torch.ones(gt.pts_self.shape[:-1])
    pose = gt.rel_pose.clone()
    pose[..., :3] *= scale
    return (scale * gt.pts_self, one, scale * gt.pts_world, one, pose, gt)


def test_objective_is_scale_invariant_and_confidence_weighted(tr) -> None:
    obj = tr["objective"]
    gt = _targets(tr)
    one = torch.ones(gt.pts_self.shape[:-1])
    # a prediction that is the ground truth at another scale has zero loss (c = 1)
    terms = obj.cut3r_loss(*_scaled_prediction(gt, 2.5))
    assert float(terms.total) == pytest.approx(0.0, abs=1e-6)
    # exact prediction with confidence 2: each point term is −α·log 2
    terms = obj.cut3r_loss(gt.pts_self, 2 * one, gt.pts_world, 2 * one, gt.rel_pose, gt)
    assert float(terms.self_pts) == pytest.approx(-0.2 * np.log(2), rel=1e-6)
    assert float(terms.total) == pytest.approx(-0.4 * np.log(2), rel=1e-6)
    # a unit offset of every self-view point: error 1/z_gt, times the confidence
    shifted = gt.pts_self + torch.tensor([1.0, 0.0, 0.0])
    z_gt = float(gt.pts_world.norm(dim=-1).mean())
    terms = obj.cut3r_loss(shifted, 3 * one, gt.pts_world, one, gt.rel_pose, gt)
    want = 3 / z_gt - 0.2 * np.log(3)
    assert float(terms.self_pts) == pytest.approx(want, rel=1e-5)


def test_objective_variants_vanish_at_the_solution_and_weight_near_points(tr) -> None:
    obj = tr["objective"]
    gt = _targets(tr)
    one = torch.ones(gt.pts_self.shape[:-1])
    scaled = _scaled_prediction(gt, 0.5)
    for kw in ({"loss_in_log": True}, {"log_depth_weight": 2.0}):
        assert float(obj.cut3r_loss(*scaled, **kw).total) == pytest.approx(0.0, abs=1e-6)
    x = torch.tensor([[3.0, 0.0, 4.0]])  # radius 5
    torch.testing.assert_close(obj.log_norm(x), x / 5 * np.log(6.0))
    # the log-depth term is the mean |log ẑ − log z|: every depth 10 % too deep gives log 1.1
    deeper = gt.pts_self.clone()
    deeper[..., 2] *= 1.1
    plain = obj.cut3r_loss(deeper, one, gt.pts_world, one, gt.rel_pose, gt)
    extra = obj.cut3r_loss(deeper, one, gt.pts_world, one, gt.rel_pose, gt, log_depth_weight=2.0)
    assert float(extra.total - plain.total) == pytest.approx(2 * np.log(1.1), rel=1e-4)


def test_cut3r_norm_modes_weight_by_log_confidence_and_metric_keeps_scale(tr) -> None:
    obj = tr["objective"]
    gt = _targets(tr)
    one = torch.ones(gt.pts_self.shape[:-1])
    e = float(np.e)  # confidence e: log-confidence weight 1 everywhere
    d_self, d_world = gt.pts_self.norm(dim=-1), gt.pts_world.norm(dim=-1)
    z_uniform = float((d_self.sum() + d_world.sum()) / (2 * d_self.numel()))
    z_gt, z_pr = obj.norm_factors(gt.pts_self, e * one, gt.pts_world, e * one, gt, "cut3r")
    assert float(z_gt) == pytest.approx(z_uniform, rel=1e-6)
    assert float(z_pr) == pytest.approx(z_uniform, rel=1e-6)
    # world confidence at its floor (log 1 = 0) is clipped to weight 1e-3
    z_gt, _ = obj.norm_factors(gt.pts_self, e * one, gt.pts_world, one, gt, "cut3r")
    want = float((d_self.sum() + 1e-3 * d_world.sum()) / (d_self.numel() * (1 + 1e-3)))
    assert float(z_gt) == pytest.approx(want, rel=1e-5)
    # "cut3r" is scale invariant: 2x the GT leaves only the confidence terms, −α·log e each
    pred = (2 * gt.pts_self, e * one, 2 * gt.pts_world, e * one, gt.rel_pose.clone(), gt)
    pred[4][..., :3] *= 2
    assert float(obj.cut3r_loss(*pred, norm="cut3r").total) == pytest.approx(-0.4, abs=1e-5)
    # "cut3r-metric" divides the prediction by the GT factor: 2x the GT is 1x too far
    metric = obj.cut3r_loss(*pred, norm="cut3r-metric")
    assert float(metric.self_pts) == pytest.approx(
        float(d_self.mean()) / z_uniform * e - 0.2, rel=1e-5
    )
    t_err = float(gt.rel_pose[..., :3].norm(dim=-1).mean()) / z_uniform
    assert float(metric.pose_t) == pytest.approx(t_err, rel=1e-5)
    exact = obj.cut3r_loss(
        gt.pts_self, e * one, gt.pts_world, e * one, gt.rel_pose, gt, norm="cut3r-metric"
    )
    assert float(exact.total) == pytest.approx(-0.4, abs=1e-5)
    with pytest.raises(ValueError, match="world-mean, cut3r, cut3r-metric"):
        obj.cut3r_loss(gt.pts_self, one, gt.pts_world, one, gt.rel_pose, gt, norm="avg_dis")


def test_targets_put_the_first_camera_at_the_origin(tr) -> None:
    gt = _targets(tr)
    torch.testing.assert_close(gt.pts_world[:, 0], gt.pts_self[:, 0])
    torch.testing.assert_close(gt.rel_pose[:, 0], torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]]))


def test_train_with_masked_patches_runs_and_refuses_a_bad_fraction(
    tr, tmp_path: Path, capsys
) -> None:
    assert _train(tr, tmp_path / "run", "--steps", "2", "--mask-patches", "0.5") == 0
    assert (tmp_path / "run" / "weights.safetensors").is_file()
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "bad", "--steps", "1", "--mask-patches", "1.5")
    assert "--mask-patches must be in [0, 1), got 1.5" in capsys.readouterr().err


def test_state_use_summary_on_a_hand_computed_case(tr) -> None:
    su = tr["state_use"]
    gt = np.ones((4, 1, 4))
    gt[:, 0, 3] = 0.25  # one near pixel per frame (median 1)
    pred = np.ones((4, 1, 4))  # scale 1; the near pixel is 4x too deep: error 3
    pred[3, 0, 0] = 1.5  # one far pixel of the last frame off by 0.5
    got = su.summary(pred, gt)
    assert got["abs_rel"] == pytest.approx((4 * 3 + 0.5) / 16)
    assert got["near"] == pytest.approx(3.0)
    assert got["first"] == pytest.approx(3 / 4)
    assert got["last"] == pytest.approx(3.5 / 4)
    assert np.isnan(su.summary(np.ones((4, 1, 2)), np.ones((4, 1, 2)))["near"])
    where = np.zeros((4, 1, 4), bool)
    where[3, 0, :2] = True  # the last frame's first two pixels: errors 0.5 and 0
    got = su.summary(pred, gt, where)
    assert got["abs_rel"] == pytest.approx(0.25) and got["last"] == pytest.approx(0.25)
    assert np.isnan(got["near"]) and np.isnan(got["first"])


def test_state_use_blanks_whole_patches_after_the_first_frame(tr) -> None:
    su = tr["state_use"]
    rgb = np.random.default_rng(0).integers(0, 128, (5, 16, 24, 3), dtype=np.uint8)
    out, blank = su.blank_patches(rgb, 0.5, 8, 3)
    assert not blank[0].any() and blank[1:].any()
    assert (out[blank] == 128).all() and np.array_equal(out[~blank], rgb[~blank])
    per_patch = blank.reshape(5, 2, 8, 3, 8).mean(axis=(2, 4))
    assert set(np.unique(per_patch)) <= {0.0, 1.0}
    again, _ = su.blank_patches(rgb, 0.5, 8, 3)
    assert np.array_equal(out, again) and not (rgb == 128).any()
    with pytest.raises(ValueError, match="not a whole number of 5-pixel patches"):
        su.blank_patches(rgb, 0.5, 5, 3)


def test_state_use_refuses_bad_arguments_clearly(tr, tmp_path: Path, capsys) -> None:
    main = tr["state_use"].main
    with pytest.raises(SystemExit):
        main(["--seeds", "10001"])
    assert "--seeds must be held-out scene seeds in [0, 10000), got [10001]" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        main(["--blank", "1.0"])
    assert "--blank must be in [0, 1), got 1.0" in capsys.readouterr().err
    with pytest.raises(SystemExit, match=r"--weights: .*missing\.safetensors: no such file"):
        main(["--weights", str(tmp_path / "missing.safetensors")])


def test_isolated_depth_runs_each_frame_from_the_initial_state(tr, tmp_path: Path) -> None:
    from memix_cut3r.demo import held_out_stream, load_model, run_policy

    su = tr["state_use"]
    torch.manual_seed(0)
    net, cfg = tr["model_io"].build_model("micro")
    tr["model_io"].save_weights(net, cfg, tmp_path / "w.safetensors", {"steps": "0"})
    adapter, plugin_model = load_model(tmp_path / "w.safetensors")
    st = held_out_stream(3, 1)
    alone = su.isolated_depth(adapter, plugin_model, st.rgb)
    streamed = run_policy(adapter, plugin_model, "cut3r", st.rgb).depth
    for t in range(3):
        first = run_policy(adapter, plugin_model, "cut3r", st.rgb[t : t + 1]).depth[0]
        np.testing.assert_array_equal(alone[t], first)
    np.testing.assert_array_equal(alone[0], streamed[0])  # frame 0 sees the initial state
    assert not np.allclose(alone[1:], streamed[1:])  # later frames read a written state


def test_throughput_times_every_case_and_ends_on_the_ratio(tr, capsys) -> None:
    main = tr["throughput"].main
    args = ["--config", "micro", "--procs", "1", "2", "--threads", "1", "--shapes", "1x2", "2x2"]
    assert main([*args, "--steps", "1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in lines if line[:4] == "| 1 "]
    rows += [[c.strip() for c in line.split("|")[1:-1]] for line in lines if line[:4] == "| 2 "]
    assert [(r[0], r[1], r[2]) for r in rows] == [
        ("1", "1", "1 × 2"),
        ("1", "1", "2 × 2"),
        ("2", "1", "1 × 2"),
        ("2", "1", "2 × 2"),
    ]
    rates = [float(r[4]) for r in rows]
    name, value = lines[-1].split(": ")
    assert name == "frames_per_s_ratio"
    ratio = rates[-1] / rates[0]
    assert float(value) == pytest.approx(ratio, abs=0.01 + 0.01 * ratio)
    with pytest.raises(SystemExit):
        main(["--shapes", "8by16"])
    assert "shape must be BxT with B, T >= 1 (e.g. 8x16), got '8by16'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--procs", "0"])
    assert "--steps, --procs and --threads must be >= 1" in capsys.readouterr().err


def test_select_weights_takes_the_smallest_ratio_sum(tr, tmp_path: Path, capsys) -> None:
    rows = [
        "step,abs_rel,ate,abs_rel_const,ate_identity",
        "250,0.30,0.10,0.60,0.40",  # 0.50 + 0.25 = 0.75
        "500,0.24,0.20,0.60,0.40",  # 0.40 + 0.50 = 0.90
        "750,0.27,0.12,0.60,0.40",  # 0.45 + 0.30 = 0.75 (tie: the earlier step wins)
        "1000,0.06,0.04,0.60,0.40",  # best, but its weights were not kept
    ]
    (tmp_path / "val.csv").write_text("\n".join(rows) + "\n")
    for step in (250, 500, 750):
        (tmp_path / f"weights_step{step}.safetensors").write_bytes(str(step).encode())
    out = tmp_path / "chosen.safetensors"
    assert tr["select_weights"].main([str(tmp_path), "--copy", str(out)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"chosen: {tmp_path.name} step 250"
    assert out.read_bytes() == b"250"
    # across runs: a second run with a better kept step wins
    other = tmp_path / "other"
    other.mkdir()
    (other / "val.csv").write_text(rows[0] + "\n" + "500,0.12,0.08,0.60,0.40\n")  # 0.2 + 0.2
    (other / "weights_step500.safetensors").write_bytes(b"other500")
    assert tr["select_weights"].main([str(tmp_path), str(other), "--copy", str(out)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "chosen: other step 500"
    assert out.read_bytes() == b"other500"
    with pytest.raises(SystemExit, match=r"val\.csv"):
        tr["select_weights"].main([str(tmp_path / "nowhere")])
    # --val-csv: the same rule on another validation file (here it prefers another step)
    (other / "weights_step250.safetensors").write_bytes(b"other250")
    (other / "val16.csv").write_text(
        rows[0] + "\n" + "250,0.30,0.20,0.60,0.40\n" + "500,0.54,0.36,0.60,0.40\n"
    )  # 1.0 and 1.8
    assert tr["select_weights"].main([str(other), "--val-csv", "val16.csv"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "chosen: other step 250"
    with pytest.raises(SystemExit, match=r"val16\.csv.*revalidate"):
        tr["select_weights"].main([str(tmp_path), "--val-csv", "val16.csv"])


def test_select_weights_worse_rule_takes_the_smallest_larger_ratio(
    tr, tmp_path: Path, capsys
) -> None:
    rows = [
        "step,abs_rel,ate,abs_rel_const,ate_identity",
        "200,0.36,0.04,0.60,0.40",  # 0.60 and 0.10: sum 0.70 (the sum rule's choice), worse 0.60
        "400,0.33,0.20,0.60,0.40",  # 0.55 and 0.50: sum 1.05, worse 0.55
        "600,0.33,0.12,0.60,0.40",  # 0.55 and 0.30: sum 0.85, worse 0.55 (tie: smaller sum wins)
    ]
    (tmp_path / "val.csv").write_text("\n".join(rows) + "\n")
    for step in (200, 400, 600):
        (tmp_path / f"weights_step{step}.safetensors").write_bytes(str(step).encode())
    main = tr["select_weights"].main
    assert main([str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith("step 200")
    out = tmp_path / "chosen.safetensors"
    assert main([str(tmp_path), "--rule", "worse", "--copy", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"chosen: {tmp_path.name} step 600"
    assert out.read_bytes() == b"600"
    assert f"| {tmp_path.name} | 600 | 0.550 | 0.300 | 0.850 | **0.550** |" in lines
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--rule", "max"])
    with pytest.raises(ValueError, match="rule must be"):
        tr["select_weights"].rank_key("max")


def test_validation_seeds_are_held_out(tr) -> None:
    v = tr["validation"]
    assert v.val_seeds(4) == (9000, 9001, 9002, 9003)
    assert max(v.val_seeds(v.MAX_VAL_STREAMS)) < tr["data"].TRAIN_SEED_BASE
    for bad in (0, v.MAX_VAL_STREAMS + 1):
        with pytest.raises(ValueError, match="validation streams"):
            v.val_seeds(bad)


def test_train_refuses_a_bad_number_of_validation_streams(tr, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "run", "--steps", "1", "--val-streams", "0")
    assert "--val-streams must be in 1..1000, got 0" in capsys.readouterr().err


def test_revalidate_scores_kept_checkpoints_like_training_and_resumes(
    tr, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    assert _train(tr, run, "--steps", "6", "--keep-val-weights") == 0
    assert sorted(p.name for p in run.glob("weights_step*")) == [
        "weights_step3.safetensors",
        "weights_step6.safetensors",
    ]
    reval = tr["revalidate"].main
    common = ["--streams", "4", "--frames", "3", "--threads", str(torch.get_num_threads())]
    # with the training run's validation streams, the rows reproduce val.csv
    assert reval([str(run), *common, "--name", "again.csv"]) == 0
    want = _rows(run / "val.csv")
    got = _rows(run / "again.csv")
    assert [r["step"] for r in got] == ["3", "6"]
    for w, g in zip(want, got, strict=True):
        for k in ("abs_rel", "ate", "abs_rel_const", "ate_identity"):
            assert float(g[k]) == pytest.approx(float(w[k]), rel=1e-6), (k, w, g)
    # resumable: a second call scores nothing new; --min-step filters
    assert reval([str(run), *common, "--name", "again.csv"]) == 0
    assert len(_rows(run / "again.csv")) == 2
    assert reval([str(run), *common, "--name", "late.csv", "--min-step", "4"]) == 0
    assert [r["step"] for r in _rows(run / "late.csv")] == ["6"]
    assert "0 checkpoints" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--keep-val-weights"):
        reval([str(run), *common, "--min-step", "7"])
    with pytest.raises(SystemExit, match="--streams"):
        reval([str(run), "--streams", "0"])


PRESETS = ("tiny", "tiny-encoder", "tiny-encoder-s256", "tiny-fine", "tiny-wide", "micro")
STORED_BYTES = {"tiny-wide": 2}  # fits the 25 MB only as float16 (docs/experiments.md §2.15)


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_fits_the_budget_and_runs_the_same_in_the_plugin(
    tr, name: str, tmp_path: Path
) -> None:
    """Each preset fits 25 MB (float32, or float16 where marked), and the plugin's model
    computes what the trainer does."""
    from memix_cut3r.demo import held_out_stream, load_model, run_policy

    assert set(PRESETS) == set(tr["model_io"].CONFIGS), "PRESETS must list every preset"
    torch.manual_seed(0)
    net, cfg = tr["model_io"].build_model(name)
    assert sum(p.numel() for p in net.parameters()) * STORED_BYTES.get(name, 4) <= 25e6
    path = tmp_path / "w.safetensors"
    tr["model_io"].save_weights(net, cfg, path, {"steps": "0", "seed": "0"})
    stream = held_out_stream(3, 0)
    b = tr["data"].to_batch(stream.rgb[None], stream.depth[None], stream.poses[None], stream.K)
    with torch.no_grad():
        r = tr["rollout"].rollout(net.eval(), b.imgs)
    adapter, model = load_model(path)
    out = run_policy(adapter, model, "cut3r", stream.rgb)
    np.testing.assert_allclose(out.depth, r.pts_self[0, ..., 2].numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(out.world, r.pts_world[0].numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(out.poses[:, :3, 3], r.pose[0, :, :3].numpy(), atol=1e-4)
