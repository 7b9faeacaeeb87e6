"""memix/Reconstruction-v0: check_env, actions, rewards, seeding, validation (moved from the
stream library's tests with the environment)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import memix.envs  # noqa: F401  (registers the ids)
import memix_stream as ms
from memix.envs.rewards import abs_rel_median, pose_errors
from memix_stream import synth


@pytest.fixture(scope="module")
def synth_file(tmp_path_factory) -> str:
    """A 12-frame 16x12 synthetic stream (rgb8, depth, intrinsics, poses)."""
    path = str(tmp_path_factory.mktemp("synth") / "s.mcap")
    synth.write(path, 12, width=16, height=12, seed=3)
    return path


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


def test_reconstruction_rejects_malformed_actions(synth_file):
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, policy="ttt3r_memix_topk", max_frames=3
    ).unwrapped
    p = env.num_patches
    env.reset(seed=0)
    bad = [
        (7, "action must be None or a dict with 'mode'"),
        ({"mask": np.ones(env.num_tokens)}, "action must be None or a dict with 'mode'"),
        ({"mode": 1}, "action mode 1 \\(mask\\) needs a 'mask' entry"),
        ({"mode": 2, "k": p + 1}, f"action k must be in 0..{p} \\(patches\\), got {p + 1}"),
        ({"mode": 2, "k": -1}, f"action k must be in 0..{p}"),
        ({"mode": 2, "k": 1.5}, "action k must be an integer, got 1.5"),
        ({"mode": 1.0, "mask": 0}, "action mode must be an integer"),
    ]
    for action, error in bad:
        with pytest.raises(ValueError, match=error):
            env.step(action)
    _, _, _, _, info = env.step({"mode": 2, "k": np.int64(p)})  # still usable
    assert info["frame_index"] == 1  # frame 0 ran now: the refused actions ran no frame
    assert info["tokens_written"] == env.num_tokens  # k = P patches: every token written
    env.close()


def test_failed_reconstruction_env_releases_the_model_and_the_file(synth_file, monkeypatch):
    """A refused action_mode used to leave the caller's model with the env's policy attached
    (so it could not be attached again) and the stream file open."""
    import memix
    from memix.testing import ToyAdapter
    from memix_stream.envs import replay

    opened = []

    class Recording(replay.Stream):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            opened.append(self)

    monkeypatch.setattr(replay, "Stream", Recording)
    model = ToyAdapter().build("toy-small")
    with pytest.raises(ValueError, match="action_mode 'k' needs a k-selector policy"):
        gym.make("memix/Reconstruction-v0", path=synth_file, model=model, policy="cut3r",
                 action_mode="k")  # fmt: skip
    assert len(opened) == 1 and opened[0]._mf._f.closed
    handle = memix.attach(model, "cut3r_memix", adapter=ToyAdapter())
    assert handle.attached
    handle.detach()


def _masks_of_episode(env, seed=None, steps=4) -> list[np.ndarray]:
    env.reset(seed=seed)
    out = []
    for _ in range(steps):
        env.step(None)
        out.append(env.session.last_step.mask[0].numpy().copy())
    return out


def test_seeded_random_k_episodes_repeat_by_seed_and_differ_between_seeds(synth_file):
    """random_k drew the same patches whatever reset(seed=...) said: the session's generator
    was reseeded from the policy's seed only."""
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, policy="ttt3r_memix_randomk", max_frames=5
    ).unwrapped
    a1, a2 = _masks_of_episode(env, seed=1), _masks_of_episode(env, seed=1)
    b = _masks_of_episode(env, seed=2)
    assert all(np.array_equal(x, y) for x, y in zip(a1, a2))  # repeat by seed
    assert not all(np.array_equal(x, y) for x, y in zip(a1[1:], b[1:]))  # differ by seed
    # later unseeded episodes continue the seeded sequence: they differ from the first ...
    c1 = _masks_of_episode(env)
    assert not all(np.array_equal(x, y) for x, y in zip(b[1:], c1[1:]))
    # ... and repeat when the whole sequence is replayed from the same seed
    _masks_of_episode(env, seed=2)
    c2 = _masks_of_episode(env)
    assert all(np.array_equal(x, y) for x, y in zip(c1, c2))
    env.close()


def test_unseeded_episodes_use_the_policy_seed(synth_file):
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, policy="ttt3r_memix_randomk", max_frames=5
    ).unwrapped
    a, b = _masks_of_episode(env), _masks_of_episode(env)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    env.close()


@pytest.mark.parametrize(
    "mask_value, error",
    [
        (2, "entry 0 is 2"),
        (-1, "entry 0 is -1"),
        (np.nan, "entry 0 is nan"),
        (0.5, "entry 0 is 0.5"),
    ],
)
@pytest.mark.parametrize("mode", ["dict", "mask"])
def test_mask_values_other_than_0_1_are_refused(synth_file, mode, mask_value, error):
    """They used to be cast to bool and read as 'write'."""
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, action_mode=mode, max_frames=3
    ).unwrapped
    env.reset(seed=0)
    mask = np.zeros(env.num_tokens, dtype=np.float64)
    mask[0] = mask_value
    action = {"mode": 1, "mask": mask} if mode == "dict" else mask
    with pytest.raises(ValueError, match=f"write mask entries must be 0 .*; {error}"):
        env.step(action)
    _, _, _, _, info = env.step(env.action_space.sample())  # nothing ran: still frame 0 next
    assert info["frame_index"] == 1
    env.close()


def test_out_of_space_actions_are_refused(synth_file):
    env = gym.make(  # ttt3r has no k-selector: mode 2 is outside its action space
        "memix/Reconstruction-v0", path=synth_file, policy="ttt3r", max_frames=3
    ).unwrapped
    env.reset(seed=0)
    s = env.num_tokens
    bad = [
        ({"mode": 2, "k": 1}, r"action mode must be in 0..1 \(0 policy, 1 mask; no k"),
        ({"mode": 1, "mask": np.ones(s + 1)}, f"must have {s} entries"),
        ({"mode": 1, "mask": np.ones((2, s))}, f"must have {s} entries"),
        ({"mode": 1, "mask": ["a"] * s}, "must hold numbers 0/1 or booleans"),
        ({"mode": 0, "mask": np.full(s, 3)}, "entry 0 is 3"),  # unused entries too
        ({"mode": 0, "extra": 1}, r"unknown action entries \['extra'\]"),
        ({"mode": -1}, "action mode must be in 0..1"),
    ]
    for action, error in bad:
        with pytest.raises(ValueError, match=error):
            env.step(action)
    env.close()
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, action_mode="policy", max_frames=2
    ).unwrapped
    env.reset()
    with pytest.raises(ValueError, match=r"action must be in 0\.\.0"):
        env.step(1)
    env.step(0)
    env.close()


def test_every_sample_of_the_action_space_is_accepted(synth_file):
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, policy="ttt3r_memix_topk", max_frames=4
    ).unwrapped
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(3):
        action = env.action_space.sample()
        _, _, _, _, info = env.step(action)
        if action["mode"] == 1:
            assert info["tokens_written"] == int(action["mask"].sum())
    env.close()


class _LazyResetStreamer:
    """A streamer that resets the session only when the next frame runs (the bug CUT3R had)."""

    def __init__(self, inner, session):
        self.inner, self.session, self.pending = inner, session, False

    def reset(self):
        self.inner.stream = None
        self.pending = True

    def step(self, image):
        if self.pending:
            self.session.reset()
            self.pending = False
        return self.inner.step(image)


def test_a_streamer_that_drops_the_action_is_reported(synth_file):
    env = gym.make(
        "memix/Reconstruction-v0", path=synth_file, action_mode="mask", max_frames=3
    ).unwrapped
    env.streamer = _LazyResetStreamer(env.streamer, env.session)
    env.reset()
    with pytest.raises(RuntimeError, match="streamer dropped the action's write mask"):
        env.step(np.zeros(env.num_tokens, dtype=np.int8))
    env.close()
