"""memix/Reconstruction-v0 snapshots: an episode saved mid-way and restored into a fresh
environment continues bit-identically (observations, rewards, infos), with a random_k policy so
that the session's generator and gymnasium's ``np_random`` matter; an unfit snapshot is refused
before the environment changes."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import memix.envs  # noqa: F401  (registers the ids)
from memix.errors import InputError
from memix.snapshots import VERSION_KEY
from memix_stream import synth

POLICY = "ttt3r_memix_randomk"


@pytest.fixture(scope="module")
def synth_file(tmp_path_factory) -> str:
    path = str(tmp_path_factory.mktemp("synth") / "s.mcap")
    synth.write(path, 12, width=16, height=12, seed=5)
    return path


def _env(path: str) -> Any:
    return gym.make("memix/Reconstruction-v0", path=path, backbone="toy", policy=POLICY).unwrapped


def _actions(env: Any, n: int, seed: int) -> list[Any]:
    rng = np.random.default_rng(seed)
    out: list[Any] = []
    for i in range(n):
        if i % 3 == 0:
            out.append(None)
        elif i % 3 == 1:
            out.append({"mode": 2, "k": int(rng.integers(1, env.num_patches + 1))})
        else:
            out.append({"mode": 0})
    return out


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return set(a) == set(b) and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return type(a) is type(b) and a == b


def _steps(env: Any, actions: list[Any]) -> list[tuple]:
    return [env.step(a) for a in actions]


def test_an_episode_continues_bit_identically_after_restore(synth_file) -> None:
    n, m = 2, 4  # an episode of 6 frames (stride 2)
    env = _env(synth_file)
    actions = _actions(env, n + m, seed=2)
    env.reset(seed=11, options={"stride": 2})
    env.reset(options={"stride": 2})  # its generator seed is drawn from the seeded np_random
    _steps(env, actions[:n])
    snap = env.snapshot()
    assert {k.partition(".")[0] for k in snap} <= {"format", "model", "adapter", "session", "run"}
    want = _steps(env, actions[n:])
    want_next = env.reset()  # the next episode's seed comes from the restored np_random too
    env.close()

    fresh = _env(synth_file)
    fresh.restore(snap, "episode.safetensors")
    got = _steps(fresh, actions[n:])
    got_next = fresh.reset()
    fresh.close()
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert _equal(list(g), list(w))
    assert _equal(list(got_next), list(want_next))
    assert got[-1][2]  # the episode ran to its end


def test_an_unfit_episode_snapshot_changes_nothing(synth_file) -> None:
    env = _env(synth_file)
    env.reset(seed=3)
    _steps(env, [None, None])
    snap = env.snapshot()
    bad = {**snap, VERSION_KEY: torch.tensor(99)}
    before = env.snapshot()
    with pytest.raises(InputError, match=r"e\.safetensors: the snapshot has format version 99"):
        env.restore(bad, "e.safetensors")
    pos = {**snap, "run.pos": torch.tensor(500)}
    with pytest.raises(InputError, match="run: environment episode state: frames / pos"):
        env.restore(pos, "e.safetensors")
    after = env.snapshot()
    assert set(after) == set(before) and all(torch.equal(after[k], before[k]) for k in after)
    env.close()
