"""memix/Reconstruction-v0 on the CUT3R backbone honours the episode's first action."""

from __future__ import annotations

import gymnasium as gym
import memix.envs  # noqa: F401  (registers the ids)
import numpy as np
import pytest
from memix_stream import synth


@pytest.fixture(scope="module")
def stream_file(tmp_path_factory) -> str:
    path = str(tmp_path_factory.mktemp("cut3r_env") / "s.mcap")
    synth.write(path, 4, width=32, height=24, seed=5)
    return path


@pytest.mark.parametrize("policy", ["cut3r_memix", "ttt3r"])
def test_write_nothing_is_honoured_from_the_first_step(tiny_linear, stream_file, policy):
    """The first action of each episode was dropped: the streamer reset the session lazily at
    the first frame, clearing the queued override (59 tokens written on step 1)."""
    env = gym.make(
        "memix/Reconstruction-v0",
        path=stream_file,
        backbone="cut3r",
        model=tiny_linear,
        policy=policy,
        action_mode="mask",
        max_frames=3,
    ).unwrapped
    nothing = np.zeros(env.num_tokens, dtype=np.int8)
    for _episode in range(2):
        env.reset()
        written = [env.step(nothing)[4]["tokens_written"] for _ in range(3)]
        assert written == [0, 0, 0]
    env.close()
