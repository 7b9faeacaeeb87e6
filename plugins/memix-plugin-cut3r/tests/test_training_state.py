"""Issue #28's training levers and measurements: a backbone whose outputs need its state.

* ``--ablate-pose-memory`` (pose_memory.py): the pose retriever's writes are the identity,
  in training and in the plugin's model, and stay so after optimiser steps;
* ``--blank-frames`` (data.blank_frames): whole frames after the first are blanked,
  reproducibly by (seed, step);
* ``--tbptt K`` (rollout.detach_every): no gradient crosses a K-frame boundary of the
  state and memory, and K ≥ T is full back-propagation bit for bit;
* ``--freeze-encoder`` (encoder_freeze.py): the encoder keeps its initial weights bit for
  bit through optimiser steps and a resume, while the rest trains;
* ``--resume`` refuses options that would change the run (train_args.resume_mismatches);
* ``--init-only`` (train.select_init): a run starts from some of a file's weights (the
  encoder of the shipped file into a network with four times its state tokens);
* ckpt_pack.py: a checkpoint stored as git-sized parts resumes bit-identically;
* state_dependence.py: the never-write figure on a hand-computed case.

Runs ``train.py`` on the ``micro`` configuration with a two-scene cache (seconds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def tr(training_modules):
    return training_modules(
        "train",
        "data",
        "model_io",
        "pose_memory",
        "encoder_freeze",
        "ckpt_pack",
        "state_dependence",
        "rollout",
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


def _ckpt(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)


def test_ablated_pose_memory_is_written_as_the_identity(tr) -> None:
    torch.manual_seed(0)
    net, _ = tr["model_io"].build_model("micro")
    mem0 = net.pose_retriever.mem.detach().clone()
    g = torch.randn(1, 1, net.cfg.enc_embed_dim)
    p = torch.randn(1, 1, net.cfg.dec_embed_dim)
    assert not torch.equal(net.pose_retriever.update_mem(mem0, g, p), mem0)
    frozen = tr["pose_memory"].ablate_pose_memory(net)
    assert frozen == sum(p.numel() for p in net.pose_retriever.write_blocks.parameters())
    assert torch.equal(net.pose_retriever.update_mem(mem0, g, p), mem0)
    assert all(not q.requires_grad for q in net.pose_retriever.write_blocks.parameters())
    assert tr["pose_memory"].pose_memory_is_ablated(net.state_dict())


def test_scaling_the_pose_query_scales_the_read_blocks_only(tr) -> None:
    torch.manual_seed(2)
    net, _ = tr["model_io"].build_model("micro")
    before = {k: v.clone() for k, v in net.state_dict().items()}
    tr["pose_memory"].scale_pose_query(net, 0.25)
    after = net.state_dict()
    scaled = [
        f"pose_retriever.read_blocks.{i}.{layer}.{p}"
        for i in range(len(net.pose_retriever.read_blocks))
        for layer in ("attn.proj", "cross_attn.proj", "mlp.fc2")
        for p in ("weight", "bias")
    ]
    for k in before:
        if k in scaled:
            torch.testing.assert_close(after[k], before[k] * 0.25)
        else:
            assert torch.equal(after[k], before[k]), k
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="pose query scale must be in"):
            tr["pose_memory"].scale_pose_query(net, bad)


def test_training_with_ablated_pose_memory_keeps_it_ablated_in_the_plugin(
    tr, tmp_path: Path
) -> None:
    """After training steps (AdamW with weight decay) the writes are still exactly the
    identity, and the plugin's model built from the exported weights keeps its initial
    memory over a stream while its state changes."""
    from memix_cut3r.demo import held_out_stream, load_model

    assert _train(tr, tmp_path / "plain", "--steps", "4") == 0
    assert not tr["pose_memory"].pose_memory_is_ablated(_ckpt(tmp_path / "plain/ckpt.pt")["model"])
    assert _train(tr, tmp_path / "abl", "--steps", "4", "--ablate-pose-memory") == 0
    assert tr["pose_memory"].pose_memory_is_ablated(_ckpt(tmp_path / "abl/ckpt.pt")["model"])
    _, model = load_model(tmp_path / "abl" / "weights.safetensors")
    stream = held_out_stream(3, 0)
    rs = None
    with torch.no_grad():
        for img in stream.rgb:
            x = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 127.5 - 1.0
            _, rs = model.forward_step({"img": x}, rs)
    assert rs is not None
    assert torch.equal(rs.mem, rs.init_mem)
    assert not torch.equal(rs.state_feat, rs.init_state_feat)


def test_a_frozen_encoder_keeps_its_weights_through_steps_and_a_resume(
    tr, tmp_path: Path, capsys
) -> None:
    """``--freeze-encoder`` from a checkpoint: after 4 steps, the second 2 of them after a
    resume, the encoder's tensors equal the initial ones exactly and have no AdamW moments,
    every other trained layer has moved, and the split run equals an unbroken one."""
    assert _train(tr, tmp_path / "base", "--steps", "2") == 0
    init = tmp_path / "base" / "ckpt.pt"
    start = _ckpt(init)["model"]
    frozen = ("--init", str(init), "--freeze-encoder", "--steps", "4")
    assert _train(tr, tmp_path / "whole", *frozen) == 0
    assert "encoder frozen:" in capsys.readouterr().out
    assert _train(tr, tmp_path / "split", *frozen, "--stop-after", "2") == 0
    assert _train(tr, tmp_path / "split", *frozen, "--resume") == 0
    whole, split = _ckpt(tmp_path / "whole/ckpt.pt"), _ckpt(tmp_path / "split/ckpt.pt")
    prefixes = tr["encoder_freeze"].ENCODER_PREFIXES
    encoder = [k for k in start if k.startswith(prefixes)]
    assert encoder and any(k.startswith("enc_blocks.") for k in encoder)
    for k in encoder:
        assert torch.equal(split["model"][k], start[k]), k
    moved = [k for k in start if k not in encoder and not torch.equal(whole["model"][k], start[k])]
    assert any(k.startswith("dec_blocks") for k in moved), moved
    for k, v in whole["model"].items():
        assert torch.equal(v, split["model"][k]), k
    names = [n for n, _ in tr["model_io"].build_model("micro")[0].named_parameters()]
    with_moments = {names[i] for i in split["opt"]["state"]}
    assert with_moments and not with_moments & set(encoder)


def test_resume_refuses_options_that_change_the_run_and_names_them(
    tr, tmp_path: Path, capsys
) -> None:
    """A resume that drops ``--freeze-encoder`` or changes ``--lr`` would silently train a
    different run; it is refused with both options named. An option missing from an older
    checkpoint counts at its default; the steps and the cadences may change."""
    out = tmp_path / "r"
    assert _train(tr, out, "--steps", "2", "--freeze-encoder") == 0
    capsys.readouterr()
    assert _train(tr, out, "--steps", "4", "--resume", "--lr", "1e-3") == 2
    err = capsys.readouterr().err
    assert "--freeze-encoder: checkpoint True, now False" in err
    assert "--lr: checkpoint 0.0005, now 0.001" in err and "--init" in err
    assert _ckpt(out / "ckpt.pt")["step"] == 2
    ck = _ckpt(out / "ckpt.pt")
    del ck["args"]["freeze_encoder"]  # a checkpoint from before the option existed
    torch.save(ck, out / "ckpt.pt")
    assert _train(tr, out, "--steps", "4", "--resume", "--freeze-encoder") == 2
    assert "--freeze-encoder: checkpoint False, now True" in capsys.readouterr().err
    assert _train(tr, out, "--steps", "4", "--resume", "--val-every", "1") == 0
    assert _ckpt(out / "ckpt.pt")["step"] == 4
    (out / "ckpt.pt").write_bytes(b"not a checkpoint")
    assert _train(tr, out, "--steps", "6", "--resume") == 2
    assert f"cannot read {out / 'ckpt.pt'} as a train.py checkpoint" in capsys.readouterr().err


def test_freeze_encoder_refuses_a_model_without_an_encoder(tr) -> None:
    with pytest.raises(ValueError, match="no parameter starts with"):
        tr["encoder_freeze"].freeze_encoder(torch.nn.Linear(2, 2))


def test_blank_frames_blanks_whole_later_frames_reproducibly(tr) -> None:
    data = tr["data"]
    imgs = torch.rand(8, 6, 3, 4, 4) * 2 - 1
    out = data.blank_frames(imgs, 0.5, seed=3, step=7)
    blank = (out == 0).flatten(2).all(-1)  # [B, T]: the whole frame is 0
    kept = torch.equal(out[~blank], imgs[~blank])
    assert kept and not blank[:, 0].any() and 5 <= int(blank.sum()) <= 35
    assert torch.equal(out, data.blank_frames(imgs, 0.5, seed=3, step=7))
    assert not torch.equal(out, data.blank_frames(imgs, 0.5, seed=3, step=8))
    assert data.blank_frames(imgs, 0.0, 3, 7) is imgs
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        data.blank_frames(imgs, 1.0, 3, 7)


def test_train_refuses_a_bad_blank_fraction(tr, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "r", "--steps", "2", "--blank-frames", "1.5")
    assert "--blank-frames must be in [0, 1), got 1.5" in capsys.readouterr().err


def test_train_scales_the_pose_query_once_and_refuses_a_bad_scale(tr, tmp_path, capsys) -> None:
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "bad", "--steps", "2", "--pose-query-scale", "1.5")
    assert "--pose-query-scale must be in (0, 1], got 1.5" in capsys.readouterr().err
    out = tmp_path / "r"
    assert _train(tr, out, "--steps", "2", "--pose-query-scale", "0.5") == 0
    assert "pose query scaled by 0.5" in capsys.readouterr().out
    args = ["--steps", "4", "--pose-query-scale", "0.5", "--resume", "--ckpt-every", "2"]
    assert _train(tr, out, *args) == 0
    assert "pose query scaled" not in capsys.readouterr().out


def _imgs_grad(tr, detach_every, frame: int) -> tuple[torch.Tensor, dict]:
    torch.manual_seed(0)
    net, cfg = tr["model_io"].build_model("micro")
    h, w = cfg["img_size"]
    imgs = torch.randn(1, 4, 3, h, w, requires_grad=True)
    r = tr["rollout"].rollout(net, imgs, detach_every=detach_every)
    (r.pose[:, frame].sum() + r.pts_world[:, frame].sum()).backward()
    return imgs.grad, {k: p.grad.clone() for k, p in net.named_parameters() if p.grad is not None}


def test_tbptt_cuts_the_gradient_through_the_state_at_its_boundaries(tr) -> None:
    full, _ = _imgs_grad(tr, None, 3)
    assert full[:, 0].abs().sum() > 0  # frame 3 reads frame 0 through the state
    cut, _ = _imgs_grad(tr, 2, 3)  # detached after frames 1 and 3
    assert torch.equal(cut[:, :2], torch.zeros_like(cut[:, :2]))
    assert cut[:, 2].abs().sum() > 0 and cut[:, 3].abs().sum() > 0
    # within a segment nothing changes: frame 1's gradient is the full one
    assert torch.equal(_imgs_grad(tr, 2, 1)[0], _imgs_grad(tr, None, 1)[0])


def test_tbptt_at_least_the_window_is_full_backpropagation_bit_for_bit(tr) -> None:
    g_full, p_full = _imgs_grad(tr, None, 3)
    g_long, p_long = _imgs_grad(tr, 4, 3)
    assert torch.equal(g_full, g_long)
    assert p_full.keys() == p_long.keys()
    assert all(torch.equal(p_full[k], p_long[k]) for k in p_full)


def test_tbptt_trains_and_refuses_a_bad_length(tr, tmp_path: Path, capsys) -> None:
    assert _train(tr, tmp_path / "k", "--steps", "2", "--tbptt", "2") == 0
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "bad", "--steps", "2", "--tbptt", "0")
    assert "--tbptt must be a number of frames >= 1, got 0" in capsys.readouterr().err


def test_init_only_loads_the_selected_weights_and_keeps_the_rest_fresh(tr, tmp_path) -> None:
    assert _train(tr, tmp_path / "a", "--steps", "3", "--keep-val-weights") == 0
    weights = tmp_path / "a" / "weights_step3.safetensors"
    saved = _ckpt(tmp_path / "a" / "ckpt.pt")["model"]
    torch.manual_seed(1)
    model, _ = tr["model_io"].build_model("micro")
    fresh = {k: v.clone() for k, v in model.state_dict().items()}
    only = ["enc_blocks.", "patch_embed."]
    tr["train"].load_init(model, weights, only)
    for k, v in model.state_dict().items():
        want = saved[k] if any(k.startswith(p) for p in only) else fresh[k]
        assert torch.equal(v, want), k
    qkv = "dec_blocks.0.attn.qkv.weight"
    assert not torch.equal(model.state_dict()[qkv], saved[qkv])
    with pytest.raises(SystemExit, match=r"'nothing\.' selects no weight"):
        tr["train"].load_init(model, weights, ["nothing."])
    with pytest.raises(SystemExit, match="no prefix given"):
        tr["train"].load_init(model, weights, [])


def test_init_only_needs_init_and_a_run_starts_from_the_selection(tr, tmp_path, capsys) -> None:
    assert _train(tr, tmp_path / "n", "--steps", "2", "--init-only", "enc_blocks.") == 2
    assert "--init-only needs --init" in capsys.readouterr().err
    assert _train(tr, tmp_path / "a", "--steps", "3", "--keep-val-weights") == 0
    weights = str(tmp_path / "a" / "weights_step3.safetensors")
    assert _train(tr, tmp_path / "b", "--steps", "2", "--init", weights,
                  "--init-only", "enc_blocks.") == 0  # fmt: skip
    assert "(enc_blocks. only)" in capsys.readouterr().out


def test_the_shipped_encoder_fits_the_256_token_state_config(tr) -> None:
    from memix_cut3r.named_weights import resolve_weights

    shipped = Path(resolve_weights("cut3r-synth-tiny"))
    with pytest.raises(SystemExit, match="other shapes"):
        tr["train"].check_init(shipped, "tiny-encoder-s256")  # the whole file does not fit
    encoder = ["enc_blocks.", "enc_norm.", "patch_embed."]
    tr["train"].check_init(shipped, "tiny-encoder-s256", encoder)
    with torch.device("meta"):
        net, cfg = tr["model_io"].build_model("tiny-encoder-s256")
    assert cfg["state_size"] == 256 and net.register_tokens.weight.shape[0] == 256


def test_packed_checkpoint_resumes_bit_identically_and_holds_no_path_objects(
    tr, tmp_path: Path
) -> None:
    lever = ("--ablate-pose-memory", "--blank-frames", "0.3", "--steps", "6")
    assert _train(tr, tmp_path / "full", *lever) == 0
    assert _train(tr, tmp_path / "cut", *lever, "--stop-after", "3") == 0
    ck = _ckpt(tmp_path / "cut" / "ckpt.pt")
    assert not any(isinstance(v, Path) for v in ck["args"].values())
    assert ck["args"]["out"] == str(tmp_path / "cut")
    pack = tr["ckpt_pack"]
    assert pack.main(["pack", str(tmp_path / "cut/ckpt.pt"), str(tmp_path / "parts")]) == 0
    parts = sorted(p.name for p in (tmp_path / "parts").iterdir())
    assert parts == ["ckpt.json", "exp_avg.safetensors", "exp_avg_sq.safetensors",
                     "weights.safetensors"]  # fmt: skip
    (tmp_path / "cut" / "ckpt.pt").unlink()
    assert pack.main(["unpack", str(tmp_path / "parts"), str(tmp_path / "cut/ckpt.pt")]) == 0
    back = _ckpt(tmp_path / "cut" / "ckpt.pt")
    for k, v in ck["model"].items():
        assert torch.equal(v, back["model"][k]), k
    assert back["opt"]["state"].keys() == ck["opt"]["state"].keys()
    for i, st in ck["opt"]["state"].items():
        for name, v in st.items():
            assert torch.equal(v, back["opt"]["state"][i][name]), (i, name)
    assert _train(tr, tmp_path / "cut", *lever, "--resume") == 0
    a, b = _ckpt(tmp_path / "full/ckpt.pt"), _ckpt(tmp_path / "cut/ckpt.pt")
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k


def test_unpack_names_a_folder_without_parts(tr, tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match=r"no .*ckpt\.json"):
        tr["ckpt_pack"].main(["unpack", str(tmp_path), str(tmp_path / "ckpt.pt")])


def test_state_dependence_figure_on_a_hand_computed_case(tr) -> None:
    sd = tr["state_dependence"]
    never = sd.NEVER_WRITE
    rows = [
        {"cut3r": {"ate": 1.0, "abs_rel": 0.2}, never: {"ate": 1.1, "abs_rel": 0.2}},
        {"cut3r": {"ate": 3.0, "abs_rel": 0.2}, never: {"ate": 3.5, "abs_rel": 0.26}},
    ]
    d = sd.dependence(rows)
    assert d.ate == (2.0, 2.3) and d.abs_rel == pytest.approx((0.2, 0.23))
    assert d.ate_worse == pytest.approx(0.15) and d.abs_rel_worse == pytest.approx(0.15)
    assert d.figure == pytest.approx(0.15)
    assert sd.dependence(rows[:1]).figure == pytest.approx(0.1)
    assert not sd.dependence(rows[:1]).meets_bar()
    assert len(set(sd.HELD_OUT_SEEDS)) >= 5 and all(s < 10_000 for s in sd.HELD_OUT_SEEDS)
    with pytest.raises(ValueError, match="no scenes"):
        sd.dependence([])


def _poses(centres: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(centres), 1, 1))
    poses[:, :3, 3] = centres
    return poses


def test_prefix_ates_realign_each_prefix_on_its_own_frames(tr) -> None:
    sd = tr["state_dependence"]
    ref = _poses(np.array([[t, 0.1 * t * t, 0.0] for t in range(6)]))
    est = ref.copy()
    est[4:, :3, 3] += [0.0, 0.0, 1.0]  # frames 4 and 5 leave the plane
    got = sd.prefix_ates(est, ref, [3, 4, 6])
    assert set(got) == {"ate@3", "ate@4", "ate@6"}
    assert got["ate@3"] == pytest.approx(0.0, abs=1e-9)
    assert got["ate@4"] == pytest.approx(0.0, abs=1e-9)
    assert got["ate@6"] > 0.1
    with pytest.raises(ValueError, match=r"prefix of 7 frames: must be in \[3, 6\]"):
        sd.prefix_ates(est, ref, [7])


def test_identity_pose_ate_is_the_rms_distance_from_the_centroid() -> None:
    from memix_cut3r.demo import identity_pose_ate

    # centres 0, 1, 2 on x: centroid 1, squared distances 1, 0, 1
    assert identity_pose_ate(_poses(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]))) == (
        pytest.approx(np.sqrt(2 / 3))
    )


def test_state_dependence_prefix_table_ends_at_the_whole_stream(tr, capsys) -> None:
    sd = tr["state_dependence"]
    assert sd.main(["--seeds", "9000", "--frames", "8", "--prefixes", "4", "8"]) == 0
    out = capsys.readouterr().out
    mean = next(line for line in out.splitlines() if line.startswith("| mean |"))
    ate_streamed, ate_never, ate_identity = mean.split("|")[2:5]
    whole = next(line for line in out.splitlines() if line.startswith("| 8 |"))
    assert whole.split("|")[2:5] == [ate_streamed, ate_never, ate_identity]
    assert any(line.startswith("| 4 |") for line in out.splitlines())
    assert out.rstrip().splitlines()[-1].startswith("state_dependence: ")
    assert any(line.startswith("rotation error relative to frame 0") for line in out.splitlines())


def _poses_turning_about_z(degrees: list[float]) -> np.ndarray:
    out = np.repeat(np.eye(4)[None], len(degrees), 0)
    for i, d in enumerate(np.radians(degrees)):
        out[i, :2, :2] = [[np.cos(d), -np.sin(d)], [np.sin(d), np.cos(d)]]
        out[i, :3, 3] = [0.1 * i, 0.0, 0.2 * i]
    return out


def test_rotation_errors_are_relative_to_the_first_frame(tr) -> None:
    errors = tr["state_dependence"].rotation_errors_deg
    ref = _poses_turning_about_z([0.0, 10.0, 20.0])
    identity = np.repeat(np.eye(4)[None], 3, 0)
    assert errors(identity, ref) == pytest.approx(10.0)  # (0 + 10 + 20) / 3
    assert errors(ref, ref) == pytest.approx(0.0, abs=1e-6)
    moved = _poses_turning_about_z([35.0, 45.0, 55.0])  # another world frame: no error
    assert errors(moved, ref) == pytest.approx(0.0, abs=1e-6)
    half = _poses_turning_about_z([0.0, 5.0, 10.0])
    assert errors(half, ref) == pytest.approx(5.0)


def test_state_dependence_refuses_prefixes_outside_the_stream(tr, capsys) -> None:
    with pytest.raises(SystemExit):
        tr["state_dependence"].main(["--seeds", "9000", "--frames", "8", "--prefixes", "9"])
    assert "--prefixes must lie in [3, --frames = 8]" in capsys.readouterr().err


def test_state_dependence_refuses_training_seeds(tr, capsys) -> None:
    with pytest.raises(SystemExit):
        tr["state_dependence"].main(["--seeds", "10001"])
    assert "held-out scene seeds" in capsys.readouterr().err


def test_held_out_seeds_are_fixed(tr) -> None:
    """Issue #28's scenes were fixed before training; changing them would be tuning."""
    assert tr["state_dependence"].HELD_OUT_SEEDS == (101, 202, 303, 404, 505, 606, 707)
    assert np.all(np.diff(tr["state_dependence"].HELD_OUT_SEEDS) > 0)


# The state-dependence check on one small held-out stream (seed 101, 100 frames): issue
# #28's property test. The shipped default model, which barely uses its state (figure
# 0.059 here: ATE +0.1 %, Abs Rel +5.9 %; rotation as bad as identity poses), must fail
# it; the state-dependent model ``cut3r-synth-state`` (STATE_MODEL) must keep its figures
# there: ATE +13.6 % and a rotation error under 0.55x its never-write control's.
STATE_MODEL = (
    Path(__file__).resolve().parents[1] / "src/memix_cut3r/weights/cut3r-synth-state.safetensors"
)
CHECK_SEED, CHECK_FRAMES = 101, 100


def _rows(tr, weights: Path | None, seeds=(CHECK_SEED,), frames: int = CHECK_FRAMES):
    from memix_cut3r.demo import load_model

    sd = tr["state_dependence"]
    adapter, model = load_model(weights)
    return sd.measure(adapter, model, list(seeds), frames)


def _figure(tr, weights: Path | None):
    return tr["state_dependence"].dependence(_rows(tr, weights))


def test_the_shipped_model_fails_the_state_dependence_check(tr) -> None:
    from memix_cut3r.demo import baselines, held_out_stream

    sd = tr["state_dependence"]
    rows = _rows(tr, None)
    d = sd.dependence(rows)
    assert not d.meets_bar(), d
    assert d.figure == pytest.approx(0.059, abs=0.01)
    assert d.ate_worse < 0.02
    stream = held_out_stream(CHECK_FRAMES, CHECK_SEED)
    base = baselines(stream)
    identity = np.repeat(np.eye(4)[None], len(stream.poses), 0)
    assert rows[0][sd.BASELINE] == {
        "ate": base["ate_identity_poses"],
        "abs_rel": base["abs_rel_constant_depth"],
        sd.ROT: sd.rotation_errors_deg(identity, stream.poses),
    }
    rot = rows[0][sd.STREAMED][sd.ROT] / rows[0][sd.NEVER_WRITE][sd.ROT]
    assert rot == pytest.approx(1.0, abs=0.02)  # it turns no more than the control


def test_the_state_dependent_model_needs_its_state(tr) -> None:
    """``cut3r-synth-state`` on the small stream: its poses come through the state."""
    sd = tr["state_dependence"]
    rows = _rows(tr, STATE_MODEL)
    d = sd.dependence(rows)
    assert d.ate_worse == pytest.approx(0.136, abs=0.01), d
    rot = rows[0][sd.STREAMED][sd.ROT] / rows[0][sd.NEVER_WRITE][sd.ROT]
    assert rot < 0.55, rows[0]
    assert rows[0][sd.NEVER_WRITE][sd.ROT] == pytest.approx(rows[0][sd.BASELINE][sd.ROT], rel=0.03)


def test_the_state_dependent_model_meets_the_bar_on_the_held_out_scenes(tr) -> None:
    """Issue #28's bar, as measured for the model card (about a minute on one core): on the
    seven held-out scenes at 200 frames the never-write control is at least 15 % worse on
    ATE, and depth stays within 0.5x the constant-depth baseline."""
    sd = tr["state_dependence"]
    rows = _rows(tr, STATE_MODEL, sd.HELD_OUT_SEEDS, 200)
    d = sd.dependence(rows)
    assert d.meets_bar(), d
    assert d.ate_worse == pytest.approx(0.268, abs=0.005)
    constant = sd.mean_over(rows, sd.BASELINE, "abs_rel")
    assert d.abs_rel[0] <= 0.5 * constant
