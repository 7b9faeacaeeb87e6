"""Gymnasium environments: check_env, episodes, options, rewards, actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import memix_stream as ms
from memix_stream.envs.metrics import abs_rel_median, pose_errors


def test_ids_registered_on_import():
    assert (
        "memix/StreamReplay-v0" in gym.envs.registry
        and "memix/Reconstruction-v0" in gym.envs.registry
    )


def test_replay_check_env_and_episode(synth_file):
    env = gym.make("memix/StreamReplay-v0", path=synth_file, render_mode="rgb_array")
    check_env(env.unwrapped)
    s = ms.open(synth_file)
    obs, info = env.reset()
    assert info["frame_index"] == 0 and obs["image"].tobytes() == s[0].image.tobytes()
    steps, term = 0, False
    while not term:
        obs, r, term, trunc, info = env.step(0)
        steps += 1
        assert r == 0.0 and trunc is False
    assert steps == len(s) - 1 and info["frame_index"] == len(s) - 1
    assert int(obs["timestamp"]) == s[len(s) - 1].timestamp_ns
    np.testing.assert_array_equal(info["depth"], s[len(s) - 1].depth)
    np.testing.assert_array_equal(info["pose"], s[len(s) - 1].pose)
    np.testing.assert_array_equal(obs["intrinsics"], s[0].intrinsics)
    assert env.render().shape == obs["image"].shape
    with pytest.raises(RuntimeError, match="terminated"):
        env.step(0)
    obs, info = env.reset(options={"start": 3, "stride": 4, "max_frames": 2})
    assert info["frame_index"] == 3
    _, _, term, _, info = env.step(0)
    assert info["frame_index"] == 7 and term
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": 99})
    env.close()
    env.close()


def test_metrics():
    gt = np.array([[1.0, 2.0], [0.0, 4.0]], dtype=np.float32)
    assert abs_rel_median(gt * 3, gt) == pytest.approx(0.0)
    pred = np.array([[1.0, 1.0], [1.0, 1.0]])
    # valid gt 1, 2, 4 (median 2), pred median 1 → s = 2: |2-1|/1, 0, |2-4|/4
    assert abs_rel_median(pred, gt) == pytest.approx((1 + 0 + 0.5) / 3)
    assert abs_rel_median(pred, np.zeros((2, 2))) is None
    a = np.eye(4)
    b = np.eye(4)
    b[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    a[:3, 3], b[:3, 3] = [1, 0, 0], [0, 2, 0]
    rot, tdir = pose_errors(a, b)
    assert rot == pytest.approx(np.pi / 2) and tdir == pytest.approx(np.pi / 2)


@pytest.fixture(scope="module")
def recon(synth_file):
    env = gym.make("memix/Reconstruction-v0", path=synth_file, backbone="toy", max_frames=4)
    yield env.unwrapped
    env.close()


def test_reconstruction_check_env(recon):
    check_env(recon)


def test_reconstruction_actions_and_reward(recon, synth_file):
    s = ms.open(synth_file)
    obs, info = recon.reset(seed=0)
    assert obs["scores"].shape == (recon.num_tokens,) and not obs["scores"].any()
    mask = np.zeros(recon.num_tokens, dtype=np.int8)
    mask[[0, 3, 5]] = 1
    obs, r, term, _, info = recon.step({"mode": 1, "mask": mask, "k": 0})
    assert info["tokens_written"] == 3 and info["reward_kind"] == "depth_abs_rel"
    assert r == pytest.approx(-info["abs_rel"]) and r < 0
    obs, r, term, _, info = recon.step({"mode": 2, "mask": mask, "k": 5})
    assert info["tokens_written"] == 5
    obs, r, term, _, info = recon.step(None)  # policy decides; scores observed
    assert obs["scores"].any() and info["frame_index"] == 3
    obs, r, term, _, info = recon.step({"mode": 0, "mask": mask, "k": 0})
    assert term and info["frame_index"] == 3
    # the reward is the Abs Rel of the backbone's prediction for the frame stepped
    recon.reset(seed=0)
    recon.step(None)
    stream = recon.streamer
    stream.reset()
    import torch

    with torch.no_grad():
        pred = stream.step(s[0].image)
    recon.reset(seed=0)
    _, r0, *_ = recon.step(None)
    assert r0 == pytest.approx(-abs_rel_median(pred.depth, s[0].depth))


def test_reconstruction_mask_mode_check_env(synth_file):
    env = gym.make("memix/Reconstruction-v0", path=synth_file, action_mode="mask", max_frames=3)
    check_env(env.unwrapped)
    env.close()


def test_reconstruction_pose_reward_and_missing_calibration(tmp_path):
    from memix_stream import synth

    path = tmp_path / "pose_only.mcap"
    frames = list(synth.generate(3, width=16, height=12, seed=9))
    with ms.Recorder(path) as rec:
        for f in frames:
            rec.add_frame(f.timestamp_ns, f.image, pose=f.pose)
    env = gym.make("memix/Reconstruction-v0", path=str(path), action_mode="policy").unwrapped
    obs, _ = env.reset()
    assert not obs["intrinsics"].any()  # no calibration in the file → zeros
    rewards = []
    for _ in range(3):
        _, r, term, _, info = env.step(None)
        assert info["reward_kind"] == "pose"
        assert r == pytest.approx(-(info["rot_err_rad"] + info["trans_dir_err_rad"]))
        rewards.append(r)
    assert term and rewards[0] <= 0.0
    env.close()


def test_replay_rejects_bad_reset_options(synth_file):
    env = gym.make("memix/StreamReplay-v0", path=synth_file).unwrapped
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"begin": 1})
    with pytest.raises(ValueError, match="max_frames"):
        env.reset(options={"max_frames": 0})
    obs, _ = env.reset(options={"max_frames": 1})
    obs2, _, term, _, _ = env.step(0)  # one-frame episode: the frame again, terminated
    assert (
        term
        and obs2["image"] is not obs["image"]
        and obs2["image"].tobytes() == obs["image"].tobytes()
    )
    env.close()


def test_reconstruction_with_a_prebuilt_model(synth_file):
    from memix.testing import ToyAdapter

    model = ToyAdapter().build("toy-small")
    env = gym.make("memix/Reconstruction-v0", path=synth_file, model=model, max_frames=2).unwrapped
    assert env.model is model and env.num_tokens == 32
    assert env.observation_space["scores"].shape == (32,)
    env.reset()
    _, r, _, _, info = env.step({"mode": 1, "mask": np.ones(32, dtype=np.int8), "k": 0})
    assert info["tokens_written"] == 32 and r < 0
    env.close()
    assert env.handle.attached is False  # close detaches the policy from the model


def test_observations_stay_in_the_space_with_a_negative_principal_point(tmp_path):
    """A crop can put the principal point left of the image: cx < 0 is a valid K."""
    path = tmp_path / "crop.mcap"
    k = np.array([[500.0, 0.0, -3.0], [0.0, 500.0, 2.0], [0.0, 0.0, 1.0]])
    with ms.Recorder(path) as rec:
        rec.add_frame(0, np.zeros((4, 6, 3), np.uint8), intrinsics=k)
    env = gym.make("memix/StreamReplay-v0", path=str(path)).unwrapped
    obs, _ = env.reset()
    assert env.observation_space.contains(obs) and obs["intrinsics"][0, 2] == -3.0
    env.close()


def test_pose_reward_needs_the_episodes_first_frame_to_have_a_pose(tmp_path):
    """Predicted poses are relative to the episode's first frame; with no GT pose there, the
    later frames' GT cannot be put in the same frame, so no pose reward is computed (it used
    to be measured against the first frame that had a pose)."""
    from memix_stream import synth

    path = tmp_path / "late_pose.mcap"
    frames = list(synth.generate(3, width=16, height=12, seed=9))
    with ms.Recorder(path) as rec:
        for i, f in enumerate(frames):
            rec.add_frame(f.timestamp_ns, f.image, pose=f.pose if i else None)
    env = gym.make("memix/Reconstruction-v0", path=str(path), action_mode="policy").unwrapped
    env.reset()
    kinds = [env.step(None)[4]["reward_kind"] for _ in range(3)]
    assert kinds == ["none", "none", "none"]
    env.close()
