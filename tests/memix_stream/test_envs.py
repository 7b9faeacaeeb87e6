"""Gymnasium environments: check_env, episodes, options, rewards, actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import memix_stream as ms


def test_replay_id_registered_on_import():
    assert "memix/StreamReplay-v0" in gym.envs.registry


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
