"""``memix/Reconstruction-v0``: a backbone + update policy run on a stream, one frame per step.

The backbone is built from the registry (``backbone``, ``config``, ``weights``), the policy is
attached with :func:`memix.attach`, and frames go through the adapter's ``streamer()``.
``reset()`` observes the episode's first frame without running it; each ``step(action)`` runs
the currently observed frame with the action's write decision, scores it against ground
truth, and observes the next frame (on the last frame it observes that frame again and sets
``terminated``). An episode of N frames is N steps.

Action (``action_mode``):

* ``"dict"`` (default): ``Dict(mode=Discrete(3), mask=MultiBinary(S), k=Discrete(P + 1))``;
  mode 0 = use the policy, 1 = write exactly the tokens where ``mask`` is 1, 2 = the policy's
  k-selector with ``k`` patches (needs a k-selector policy).
* ``"mask"``: ``MultiBinary(S)``, the write mask. ``"k"``: ``Discrete(P + 1)``.
  ``"policy"``: ``Discrete(1)``, ignored.
* In every mode ``None`` means "use the policy".
* An action outside the action space is refused with a ``ValueError`` naming the entry and
  what is valid (a mask value other than 0/1 — 2, −1, NaN —, a mask of another length, a mode
  or k out of range, an unknown dict key); nothing runs and the episode can go on.
* Every action is honoured, the episode's first included: ``reset()`` resets the streamer and
  the update session before it returns, so the override queued by the first ``step`` applies
  to the first frame (a backbone that drops an override is reported, not ignored).

Seeding: ``reset(seed=s)`` seeds gymnasium's ``np_random`` and, from it, the session's
generator (the only source of randomness of memix components, e.g. ``random_k``) for that
episode; later ``reset()`` calls without a seed draw a new generator seed from ``np_random``, so
seeded runs repeat by seed and differ between seeds. Until a seed is given, every episode uses
the policy's own ``seed`` (the behaviour of ``memix run``).

Observation: ``image``, ``intrinsics``, ``timestamp`` as in StreamReplay-v0, plus ``scores``:
Box(−1e6, 1e6, (S,), float32), the per-token scores the policy's score component computed at
the previous step (``session.last_step.scores``; zeros before the first step or when the
mask came from an override). Values are clipped into the box, NaN → 0.

Reward: ``−AbsRel`` of the predicted depth after median scaling against the frame's
ground-truth depth (resized to the prediction by nearest neighbour; valid = finite and > 0),
when the frame has depth; else, when it has a pose, ``−(rotation error + translation
direction error)`` in radians of the predicted pose against the ground-truth pose relative to
the episode's first frame (none when that frame has no pose: the predictions are relative to
it); else 0. ``info`` holds ``abs_rel`` / ``rot_err_rad`` /
``trans_dir_err_rad``, ``reward_kind``, ``tokens_written`` and the replay info.

Snapshots: ``snapshot()`` returns the episode's state in the one layout of
:mod:`memix.snapshots` (the streamer under ``model``, the hook file's seams under ``adapter``,
the update session under ``session``, the episode itself — frame position, ``np_random``, the
observed scores, the first pose, the seeding flag — under ``run``); ``restore(snapshot)`` on an
environment of the same stream, backbone and policy continues that episode bit-identically
(same observations, rewards and infos) and returns the current observation and info.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from memix.envs.actions import binary_mask, discrete_value
from memix.envs.episode_state import EpisodeState
from memix.envs.rewards import abs_rel_median, pose_errors
from memix.errors import FrameSizeError
from memix.frame_checks import at_frame
from memix_stream.envs.replay import StreamReplayEnv

MODES = ("dict", "mask", "k", "policy")


class ReconstructionEnv(StreamReplayEnv):
    """Run ``backbone`` with ``policy`` on the frames of ``path``.

    Args:
        path: the stream file.
        backbone: a registered backbone name (``toy`` is memix.testing's toy model).
        policy: a policy preset name, YAML path/text or ``UpdatePolicy``.
        config, weights: passed to the adapter's ``build`` (with ``build_options``).
        model: an already built model of that backbone (then nothing is built).
        spec: a run spec (:mod:`memix.run_spec`: file, registered name, YAML text or
            ``RunSpec``); its backbone (name, config, weights, build and hook-file options)
            is used, and its policy unless ``policy`` is given; ``backbone``, ``config``,
            ``weights`` and ``build_options`` must then be left out.
        action_mode: ``dict`` | ``mask`` | ``k`` | ``policy``.
        render_mode: None or ``rgb_array``.
        stream_options: for :class:`memix_stream.Stream`.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        backbone: str | None = None,
        policy: Any = None,
        config: str | None = None,
        weights: str | None = None,
        action_mode: str = "dict",
        render_mode: str | None = None,
        model: Any = None,
        build_options: dict[str, Any] | None = None,
        spec: Any = None,
        **stream_options: Any,
    ):
        if action_mode not in MODES:
            raise ValueError(f"action_mode must be one of {MODES}, got {action_mode!r}")
        adapter_options: dict[str, Any] = {}
        if spec is not None:
            from memix.run_spec import load_run_spec

            named = (("backbone", backbone), ("config", config), ("weights", weights))
            given = [n for n, v in (*named, ("build_options", build_options)) if v is not None]
            if given:
                raise ValueError(f"give either spec or {', '.join(given)}, not both")
            spec = load_run_spec(spec)
            b = spec.backbone
            backbone, config, weights = b.name, b.config, b.weights
            build_options, adapter_options = dict(b.options), dict(b.adapter)
            policy = spec.policy_source() if policy is None else policy
        backbone = "toy" if backbone is None else backbone
        policy = "cut3r_memix" if policy is None else policy
        super().__init__(path, render_mode=render_mode, **stream_options)
        try:
            self._build(
                backbone,
                policy,
                config,
                weights,
                action_mode,
                model,
                build_options,
                adapter_options,
            )
        except BaseException:  # a bad backbone, policy or mode leaves no file open and the
            handle = getattr(self, "handle", None)  # caller's model without our policy
            if handle is not None:
                handle.detach()
            self._stream.close()
            raise

    def _build(
        self,
        backbone: str,
        policy: Any,
        config: str | None,
        weights: str | None,
        action_mode: str,
        model: Any,
        build_options: dict[str, Any] | None,
        adapter_options: dict[str, Any],
    ) -> None:
        import torch

        import memix
        from memix.registry import get_registries

        self._torch = torch
        self.backbone = backbone
        adapter = get_registries().backbones.get(backbone)(**adapter_options)
        if model is None:
            model = adapter.build(config, weights, **(build_options or {}))
        self.model = model
        self.handle = memix.attach(self.model, policy, adapter=adapter)
        self.session = self.handle.session
        self.streamer = adapter.streamer(self.model)
        self.num_tokens = int(self.session.spec.num_tokens)
        self.num_patches = int(self.session.partition.num_patches)
        self.supports_k = bool(self.session.selector.supports_k)
        if action_mode == "k" and not self.supports_k:
            raise ValueError(f"action_mode 'k' needs a k-selector policy; {policy!r} has none")
        self.action_mode = action_mode
        s, p = self.num_tokens, self.num_patches
        if action_mode == "dict":
            self.action_space = spaces.Dict(
                {
                    "mode": spaces.Discrete(3 if self.supports_k else 2),
                    "mask": spaces.MultiBinary(s),
                    "k": spaces.Discrete(p + 1),
                }
            )
        elif action_mode == "mask":
            self.action_space = spaces.MultiBinary(s)
        elif action_mode == "k":
            self.action_space = spaces.Discrete(p + 1)
        else:
            self.action_space = spaces.Discrete(1)
        obs = dict(self.observation_space.spaces)
        obs["scores"] = spaces.Box(-1e6, 1e6, (s,), np.float32)
        self.observation_space = spaces.Dict(obs)
        self._scores = np.zeros(s, dtype=np.float32)
        self._first_pose: np.ndarray | None = None  # GT pose of the episode's first frame
        self._ran_first = False
        self._seeded = False  # reset(seed=...) seen: episodes draw generator seeds

    def _obs(self, fr: Any, fresh: bool = True) -> dict[str, np.ndarray]:
        obs = super()._obs(fr, fresh)
        obs["scores"] = self._scores.copy()
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._scores = np.zeros(self.num_tokens, dtype=np.float32)
        self._first_pose = None
        self._ran_first = False
        result = super().reset(seed=seed, options=options)  # seeds np_random when seed given
        if seed is not None:
            self._seeded = True
        if self._seeded:  # one generator seed per episode, drawn from the seeded np_random
            self.session.seed = int(self.np_random.integers(0, 2**63 - 1))
        self.streamer.reset()
        self.session.reset()  # reseeded before reset() returns: the first action applies
        return result

    # ------------------------------------------------------------------ snapshots
    def snapshot_pieces(self) -> dict[str, Any]:
        """The episode's stateful pieces by snapshot namespace (:mod:`memix.snapshots`)."""
        return {
            "model": self.streamer,
            **self.handle.snapshot_pieces(),
            "run": EpisodeState(self),
        }

    def snapshot(self) -> dict[str, Any]:
        """The state of the running episode as one snapshot (CPU tensors, safetensors-ready);
        :meth:`restore` continues it. Needs a started episode (``reset()`` first)."""
        if self._frame is None:
            raise RuntimeError("ReconstructionEnv: call reset() before snapshot()")
        from memix.snapshots import take

        return take(self.snapshot_pieces())

    def restore(
        self, snapshot: Mapping[str, Any], source: str | os.PathLike = "snapshot"
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Continue the episode of :meth:`snapshot` (taken on an environment of the same
        stream, backbone and policy); returns the observation and info of its current frame.

        A snapshot of another format version, with a missing namespace, or that does not fit
        this environment is a :class:`~memix.errors.InputError` naming ``source``, raised
        before anything changes."""
        from memix.snapshots import restore

        restore(self.snapshot_pieces(), snapshot, source)
        assert self._frame is not None
        return self._obs(self._frame), self._info(self._frame)

    def _apply(self, action: Any) -> np.ndarray | None:
        """Validate ``action`` and queue its override; returns the queued mask, if any."""
        if action is None:
            return None
        if self.action_mode == "policy":
            discrete_value(action, 1, "action", "policy mode: the only action is 0")
            return None
        if self.action_mode == "mask":
            return self._mask(action)
        if self.action_mode == "k":
            self._k(action)
            return None
        if not isinstance(action, Mapping) or "mode" not in action:
            raise ValueError(
                "action must be None or a dict with 'mode' (0 policy, 1 mask, 2 k) and the "
                f"'mask' / 'k' it uses, got {action!r}"
            )
        unknown = sorted(str(key) for key in action if key not in ("mode", "mask", "k"))
        if unknown:
            raise ValueError(f"unknown action entries {unknown} (valid: mode, mask, k)")
        modes = "0 policy, 1 mask" + (", 2 k" if self.supports_k else "; no k: not a k-selector")
        mode = discrete_value(action["mode"], 3 if self.supports_k else 2, "action mode", modes)
        # every entry given must lie in its space, also the one this mode does not use
        mask = binary_mask(action["mask"], self.num_tokens) if "mask" in action else None
        k = self._k_value(action["k"]) if "k" in action else None
        if mode == 1:
            if mask is None:
                raise ValueError("action mode 1 (mask) needs a 'mask' entry")
            self.session.override_next_frame(mask=self._torch.from_numpy(mask))
            return mask
        if mode == 2:
            if k is None:
                raise ValueError("action mode 2 (k) needs a 'k' entry")
            self.session.override_next_frame(k=k)
        return None

    def _k_value(self, k: Any) -> int:
        p = self.num_patches
        return discrete_value(k, p + 1, "action k", "patches")

    def _k(self, k: Any) -> None:
        self.session.override_next_frame(k=self._k_value(k))

    def _mask(self, m: Any) -> np.ndarray:
        mask = binary_mask(m, self.num_tokens)
        self.session.override_next_frame(mask=self._torch.from_numpy(mask))
        return mask

    def step(self, action: Any):
        if self._frame is None:
            raise RuntimeError("ReconstructionEnv: call reset() before step()")
        if self._done:
            raise RuntimeError("ReconstructionEnv: the episode has terminated; call reset()")
        fr = self._frame
        queued = self._apply(action)
        try:
            with self._torch.no_grad():
                pred = self.streamer.step(fr.image)
        except FrameSizeError as exc:
            raise at_frame(exc, fr.index) from None
        rec = self.session.last_step
        if queued is not None and (
            rec is None or not np.array_equal(rec.mask[0].cpu().numpy(), queued)
        ):
            raise RuntimeError(
                f"ReconstructionEnv: the {self.backbone!r} backbone's streamer dropped the "
                "action's write mask (its reset() must reset the update session before it "
                "returns, so that an override queued afterwards reaches the next frame)"
            )
        extra: dict[str, Any] = {"reward_kind": "none", "tokens_written": None}
        if rec is not None:
            extra["tokens_written"] = int(rec.mask[0].sum())
            if rec.scores is not None:
                sc = rec.scores[0].detach().to(self._torch.float32).cpu().numpy()
                self._scores = np.clip(np.nan_to_num(sc, nan=0.0), -1e6, 1e6).astype(np.float32)
            else:
                self._scores = np.zeros(self.num_tokens, dtype=np.float32)
        reward = 0.0
        if not self._ran_first:  # the model's poses are relative to the episode's first frame
            self._ran_first, self._first_pose = True, fr.pose
        if fr.depth is not None:
            err = abs_rel_median(np.asarray(pred.depth), fr.depth)
            if err is not None:
                reward, extra["abs_rel"], extra["reward_kind"] = -err, err, "depth_abs_rel"
        elif fr.pose is not None and self._first_pose is not None:
            gt_rel = np.linalg.inv(self._first_pose) @ fr.pose
            rot, tdir = pose_errors(np.asarray(pred.camera_pose, dtype=np.float64), gt_rel)
            reward = -(rot + tdir)
            extra.update(rot_err_rad=rot, trans_dir_err_rad=tdir, reward_kind="pose")
        terminated = self._pos + 1 >= len(self._frames)  # the frame just run was the last
        if not terminated:
            self._pos += 1
            self._frame = self._load(self._pos)
        self._done = terminated
        obs, info = self._emit(self._frame)
        info.update(extra)
        return obs, float(reward), terminated, False, info

    def close(self) -> None:
        handle = getattr(self, "handle", None)
        if handle is not None:
            handle.detach()
        super().close()
