"""``memix/StreamReplay-v0``: replay a stream file one frame per step (the action is ignored).

Observation (``spaces.Dict``):

* ``image``: Box(0, 255, (H, W, 3), uint8), RGB; H, W from the stream's first frame.
* ``intrinsics``: Box(−1e6, 1e6, (3, 3), float64), pinhole K in pixels (a principal point
  may lie outside a cropped image); zeros when the stream has no calibration.
* ``timestamp``: Box(0, 2^63 − 1, (), int64), the frame's log time in ns.

``reset()`` observes the episode's first frame; each ``step`` advances one frame and sets
``terminated`` on the episode's last frame (an episode of one frame: the first step returns
that frame again, terminated). ``truncated`` is never set (wrap with ``TimeLimit`` for that).
``info``: ``frame_index`` (index in the file's stream), ``step``, ``timestamp_ns`` and, when the
file has them, the ground truth ``depth`` ([H, W] float32 m, 0/NaN invalid) and ``pose``
([4, 4] float64 camera-to-world). Reset options: ``start`` (first frame index), ``stride``,
``max_frames``. Returned arrays are never shared between calls (each frame is decoded
into new arrays; a frame returned twice is copied).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from memix_stream.errors import StreamError
from memix_stream.reader import Frame, Stream

INT64_MAX = np.iinfo(np.int64).max


def integer_value(v: Any, what: str) -> int:
    """``v`` as an int: a Python or numpy integer, or a 0-d integer array (what gymnasium's
    ``Discrete.sample()`` gives). Booleans, floats (even 2.0) and strings are a ValueError
    naming ``what``: no silent rounding."""
    a = np.asarray(v)
    if a.shape != () or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    return int(a)


def _int_option(opts: Mapping[str, Any], name: str, default: int | None) -> int | None:
    """Integer reset option ``name`` (``default`` when absent or None)."""
    v = opts.get(name)
    return default if v is None else integer_value(v, f"reset option {name}")


class StreamReplayEnv(gym.Env):
    """Replay ``path`` frame by frame. ``stream_options`` go to :class:`memix_stream.Stream`."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self, path: str | os.PathLike, render_mode: str | None = None, **stream_options: Any
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._stream = Stream(path, **stream_options)
        if len(self._stream) == 0:
            self._stream.close()
            raise StreamError(f"{self._stream.path}: the stream has no frames to replay")
        if self._stream.damage is not None:
            gym.logger.warn(
                f"{self._stream.path}: damaged at byte {self._stream.damage.position} "
                f"({self._stream.damage.reason}); replaying the {len(self._stream)} readable frames"
            )
        try:
            first = self._stream[0]
        except BaseException:
            self._stream.close()
            raise
        self.height, self.width = first.image.shape[:2]
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (self.height, self.width, 3), np.uint8),
                "intrinsics": spaces.Box(-1e6, 1e6, (3, 3), np.float64),
                "timestamp": spaces.Box(0, INT64_MAX, (), np.int64),
            }
        )
        self.action_space = spaces.Discrete(1)
        self._frames: np.ndarray = np.arange(len(self._stream))
        self._pos = 0
        self._frame: Frame | None = None
        self._emitted: Frame | None = None
        self._done = False

    # ------------------------------------------------------------------ helpers
    @property
    def stream(self) -> Stream:
        return self._stream

    def _episode(self, options: dict[str, Any] | None) -> np.ndarray:
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(
                f"reset options must be a dict (keys: start, stride, max_frames), got {options!r}"
            )
        opts = dict(options or {})
        unknown = set(opts) - {"start", "stride", "max_frames"}
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown)} (valid: start, stride, max_frames)"
            )
        n = len(self._stream)
        start, stride = _int_option(opts, "start", 0), _int_option(opts, "stride", 1)
        if not 0 <= start < n:
            raise ValueError(f"reset option start={start} out of range: the stream has {n} frames")
        if stride < 1:
            raise ValueError(f"reset option stride must be >= 1, got {stride}")
        frames = np.arange(start, n, stride)
        mf = _int_option(opts, "max_frames", None)
        if mf is not None:
            if mf < 1:
                raise ValueError(f"reset option max_frames must be >= 1, got {mf}")
            frames = frames[:mf]
        return frames

    def _load(self, pos: int) -> Frame:
        fr = self._stream[int(self._frames[pos])]
        if fr.image.shape[:2] != (self.height, self.width):
            raise StreamError(
                f"{self._stream.path}: frame {fr.index} is "
                f"{fr.image.shape[1]}x{fr.image.shape[0]}, "
                f"the environment's observation space is {self.width}x{self.height}"
            )
        return fr

    def _fresh(self, fr: Frame) -> bool:
        """True the first time ``fr`` is emitted: its arrays are the reader's fresh copies and
        can be handed out as they are. A frame emitted again is copied, so consecutive
        observations never share an array."""
        fresh = fr is not self._emitted
        self._emitted = fr
        return fresh

    def _obs(self, fr: Frame, fresh: bool = True) -> dict[str, np.ndarray]:
        k = fr.intrinsics if fr.intrinsics is not None else np.zeros((3, 3))
        return {
            "image": fr.image if fresh else fr.image.copy(),
            "intrinsics": np.array(k, dtype=np.float64),
            "timestamp": np.array(fr.timestamp_ns, dtype=np.int64),
        }

    def _info(self, fr: Frame, fresh: bool = True) -> dict[str, Any]:
        info: dict[str, Any] = {
            "frame_index": fr.index,
            "step": self._pos,
            "timestamp_ns": fr.timestamp_ns,
        }
        if fr.depth is not None:
            info["depth"] = fr.depth if fresh else fr.depth.copy()
        if fr.pose is not None:
            info["pose"] = fr.pose.copy()
        return info

    def _emit(self, fr: Frame) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        fresh = self._fresh(fr)
        return self._obs(fr, fresh), self._info(fr, fresh)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._frames = self._episode(options)
        self._pos = 0
        self._done = False
        self._frame = self._load(0)
        self._emitted = None
        return self._emit(self._frame)

    def step(self, action: Any):
        if self._frame is None:
            raise RuntimeError("StreamReplayEnv: call reset() before step()")
        if self._done:
            raise RuntimeError("StreamReplayEnv: the episode has terminated; call reset()")
        if self._pos + 1 < len(self._frames):
            self._pos += 1
            self._frame = self._load(self._pos)
        terminated = self._pos + 1 >= len(self._frames)
        self._done = terminated
        obs, info = self._emit(self._frame)
        return obs, 0.0, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self._frame is not None:
            return self._frame.image.copy()
        return None

    def close(self) -> None:
        self._stream.close()
