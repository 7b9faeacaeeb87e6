"""The ``run`` namespace of a ``memix/Reconstruction-v0`` snapshot (:mod:`memix.snapshots`):
what the environment itself carries through an episode, beside the streamer, the hook file's
seams and the update session."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["EpisodeState"]


class EpisodeState:
    """The ``run`` namespace of a :class:`ReconstructionEnv` snapshot: the episode's frames and
    position, gymnasium's ``np_random``, the scores observed, the first frame's pose, whether
    episodes draw generator seeds, and the session's seed (a :class:`~memix.snapshots.
    Snapshottable`)."""

    KEYS = ("frames", "pos", "done", "ran_first", "scores", "seeded", "session_seed", "np_random")

    def __init__(self, env: Any) -> None:
        """``env``: the :class:`~memix.envs.reconstruction.ReconstructionEnv` (not imported:
        it imports this module)."""
        self.env = env

    def snapshot_state(self) -> dict[str, Any]:
        import json

        import torch

        env = self.env
        out = {
            "frames": torch.from_numpy(np.asarray(env._frames, dtype=np.int64).copy()),
            "pos": torch.tensor(env._pos, dtype=torch.int64),
            "done": torch.tensor(env._done),
            "ran_first": torch.tensor(env._ran_first),
            "scores": torch.from_numpy(env._scores.copy()),
            "seeded": torch.tensor(env._seeded),
            "session_seed": torch.tensor(env.session.seed, dtype=torch.int64),
            "np_random": torch.frombuffer(
                bytearray(json.dumps(env.np_random.bit_generator.state).encode()),
                dtype=torch.uint8,
            ).clone(),
        }
        if env._first_pose is not None:
            out["first_pose"] = torch.from_numpy(np.asarray(env._first_pose, np.float64).copy())
        return out

    def restore_state(self, tensors: dict[str, Any]) -> None:
        """Check every entry (names, dtypes, shapes, the frames within the stream, a valid
        generator state), then set them; an unfit entry is an InputError naming it."""
        import json

        import torch

        from memix.errors import InputError
        from memix.snapshots import bool_problem, count_problem
        from memix_stream.errors import StreamError

        env = self.env
        missing = [k for k in self.KEYS if k not in tensors]
        extra = sorted(set(tensors) - {*self.KEYS, "first_pose"})
        if missing or extra:
            raise KeyError(
                "environment episode state "
                + (f"lacks {missing}" if missing else f"has unknown entries {extra}")
            )
        t = tensors
        problems = [
            count_problem("pos", t["pos"], scalar=True),
            count_problem("frames", t["frames"], scalar=False),
            *(bool_problem(k, t[k]) for k in ("done", "ran_first", "seeded")),
        ]
        if t["scores"].dtype != torch.float32 or tuple(t["scores"].shape) != (env.num_tokens,):
            problems.append(f"scores must be float32 ({env.num_tokens},)")
        pose = t.get("first_pose")
        if pose is not None and (pose.dtype != torch.float64 or tuple(pose.shape) != (4, 4)):
            problems.append("first_pose must be float64 (4, 4)")
        frames = t["frames"]
        n = len(env.stream)
        if not any(problems) and (
            frames.dim() != 1
            or len(frames) == 0
            or int(frames.max()) >= n
            or not 0 <= int(t["pos"]) < len(frames)
        ):
            problems.append(f"frames / pos do not lie within this stream of {n} frames")
        rng = None
        try:
            state = json.loads(bytes(t["np_random"].to(torch.uint8).tolist()).decode())
            rng = np.random.Generator(type(env.np_random.bit_generator)())
            rng.bit_generator.state = state  # refuses another generator kind
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            problems.append(f"np_random is not a numpy generator state ({e})")
        found = [p for p in problems if p]
        if found:
            raise InputError("environment episode state: " + "; ".join(found))
        old = env._frames
        env._frames = frames.numpy().astype(np.int64)
        try:  # the one step that reads the stream: nothing else has changed if it fails
            current = env._load(int(t["pos"]))
        except StreamError as e:
            env._frames = old
            raise InputError(f"environment episode state: the current frame: {e}") from None
        except BaseException:
            env._frames = old
            raise
        env._pos = int(t["pos"])
        env._frame = current
        env._emitted = None
        env._done = bool(t["done"])
        env._ran_first = bool(t["ran_first"])
        env._scores = t["scores"].numpy().copy()
        env._seeded = bool(t["seeded"])
        env.session.seed = int(t["session_seed"])
        env._first_pose = None if pose is None else pose.numpy().copy()
        env._np_random = rng
