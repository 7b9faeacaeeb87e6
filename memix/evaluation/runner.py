"""Stream one backbone with one policy over one memix stream, frame by frame.

:class:`PolicyRun` owns the model, the attached policy (``memix.attach``) and the adapter's
:class:`~memix.adapter.StreamingBackbone`; :func:`iter_stream` reads frames with
``memix_stream.open``. Both ``memix run`` and ``memix eval`` build on them; torch is imported
here, so this module is only imported inside command functions and worker processes.

Snapshots (:meth:`PolicyRun.snapshot_tensors`, the one layout of :mod:`memix.snapshots`) hold
the streamer's recurrent state under ``model.``, the hook file's seams' under ``adapter.`` and
the update session's per-stream state (frame counter, generator, write counts, gate memory)
under ``session.``, so a restored run continues bit-identically.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from memix.errors import InputError, InputFileNotFoundError
from memix.options import parse_options
from memix.output_paths import check_out_dir, check_out_file

__all__ = [
    "FrameData",
    "PolicyRun",
    "check_device",
    "check_out_dir",
    "check_out_file",
    "check_stream_file",
    "check_stride_frames",
    "iter_stream",
    "parse_options",
    "policy_label",
    "stream_length",
]


def check_stream_file(path: str | os.PathLike[str], flag: str = "--stream") -> None:
    """Raise :class:`InputFileNotFoundError` unless ``path`` is an existing file."""
    if not os.fspath(path):
        raise InputFileNotFoundError(f"{flag}: empty path; give a stream .mcap file")
    p = Path(path)
    if p.is_dir():
        raise InputFileNotFoundError(f"{flag} {path}: is a folder; give a stream .mcap file")
    if not p.is_file():
        raise InputFileNotFoundError(f"{flag} {path}: no such file")


def check_stride_frames(stride: int, frames: int | None) -> None:
    """Raise :class:`InputError` for ``--stride`` < 1 or ``--frames`` < 1."""
    if stride < 1:
        raise InputError(f"--stride must be ≥ 1 (every k-th frame), got {stride}")
    if frames is not None and frames < 1:
        raise InputError(f"--frames must be ≥ 1 (or left out for the whole stream), got {frames}")


def check_device(device: str, flag: str = "--device") -> None:
    """Raise :class:`InputError` unless ``device`` names a torch device usable here."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise InputError(
            f"{flag} {device!r}: not a torch device; e.g. cpu, cuda, cuda:1, mps ({exc})"
        ) from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(f"{flag} {device}: CUDA is not available here; use --device cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise InputError(
                f"{flag} {device}: only {torch.cuda.device_count()} CUDA device(s) "
                f"(cuda:0..cuda:{torch.cuda.device_count() - 1})"
            )
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise InputError(f"{flag} {device}: MPS is not available here; use --device cpu")


@contextlib.contextmanager
def _stream_errors() -> Iterator[None]:
    """Re-raise memix_stream's errors (they name the file and frame) as :class:`InputError`."""
    from memix_stream.errors import StreamError

    try:
        yield
    except StreamError as exc:
        raise InputError(str(exc)) from exc


@dataclass
class FrameData:
    """One input frame in memix conventions.

    Attributes:
        index: 0-based index in the (strided) stream.
        image: [H, W, 3] uint8 RGB.
        intrinsics: [3, 3] float64 pinhole K at the image resolution, or None.
        depth: [H, W] float32 GT depth in metres (≤ 0 / NaN invalid), or None.
        pose: [4, 4] float64 GT camera-to-world, or None.
        timestamp_ns: integer nanoseconds, or None.
    """

    index: int
    image: np.ndarray
    intrinsics: np.ndarray | None
    depth: np.ndarray | None
    pose: np.ndarray | None
    timestamp_ns: int | None


def iter_stream(
    path: str, *, stride: int = 1, max_frames: int | None = None, start: int = 0
) -> Iterator[FrameData]:
    """Frames ``start, start + 1, …`` of ``memix_stream.open(path, stride=…, max_frames=…)``.

    ``start`` counts frames after striding (it is the frame index to resume from).

    Raises:
        InputError: ``stride`` or ``max_frames`` < 1, or the stream cannot be read: a
            ``memix_stream.StreamError`` (not MCAP, no image topic, damage at a byte) becomes
            an InputError with the same message, the original kept as ``__cause__``.
    """
    check_stride_frames(stride, max_frames)
    import memix_stream

    with _stream_errors(), memix_stream.open(path, stride=stride, max_frames=max_frames) as stream:
        for frame in stream.iter_frames(start):
            yield FrameData(
                index=int(frame.index),
                image=np.asarray(frame.image, dtype=np.uint8),
                intrinsics=None
                if frame.intrinsics is None
                else np.asarray(frame.intrinsics, np.float64),
                depth=None if frame.depth is None else np.asarray(frame.depth, np.float32),
                pose=None if frame.pose is None else np.asarray(frame.pose, np.float64),
                timestamp_ns=int(frame.timestamp_ns),
            )


def stream_length(path: str, *, stride: int = 1, max_frames: int | None = None) -> int:
    """Number of frames :func:`iter_stream` yields from ``start = 0`` (same errors)."""
    check_stride_frames(stride, max_frames)
    import memix_stream

    with _stream_errors(), memix_stream.open(path, stride=stride, max_frames=max_frames) as stream:
        return len(stream)


def policy_label(policy: Any, spec: str) -> str:
    """A short label for a policy: its ``name`` field, else the preset name / file stem."""
    from memix.evaluation.jobs import safe_name

    name = getattr(policy, "name", None)
    return safe_name(name) if name else safe_name(spec)


class PolicyRun:
    """A built backbone with an attached policy, ready to stream.

    Args:
        backbone: registered backbone name (``toy``, ``cut3r``, …).
        config / weights: passed to the adapter's ``build``.
        policy: preset name, YAML path or YAML text (``memix.load_policy``).
        device: torch device for the model (default CPU).
        threads: if given, ``torch.set_num_threads(threads)`` (process-wide). Tiny models on a
            busy CPU run far faster with 1 thread.
        streamer_options: keyword arguments for the adapter's ``streamer(model, **options)``
            (e.g. CUT3R's ``crop=False``, the official video-depth preprocessing).
        backbone_options: keyword arguments for the adapter's ``build`` (a run spec's
            ``backbone.options``, e.g. CUT3R's ``state_write_rule``).
        adapter_options: keyword arguments of the hook-file class (a run spec's
            ``backbone.adapter``, e.g. CUT3R's ``reset_starts_stream``).
    """

    def __init__(
        self,
        backbone: str,
        policy: str,
        *,
        config: str | None = None,
        weights: str | None = None,
        device: str = "cpu",
        threads: int | None = None,
        streamer_options: dict[str, Any] | None = None,
        backbone_options: dict[str, Any] | None = None,
        adapter_options: dict[str, Any] | None = None,
    ) -> None:
        import memix

        check_device(device)
        if threads is not None:
            import torch

            if threads < 1:
                raise InputError(f"--threads must be ≥ 1, got {threads}")
            torch.set_num_threads(threads)

        self.policy_spec = policy
        self.policy = memix.load_policy(policy)
        self.label = policy_label(self.policy, policy)
        from memix.run_spec import BackboneSpec, RunSpec

        spec = RunSpec(
            backbone=BackboneSpec(
                name=backbone,
                config=config,
                weights=weights,
                options=dict(backbone_options or {}),
                adapter=dict(adapter_options or {}),
            )
        )
        try:
            self.adapter = spec.make_adapter()
        except TypeError as exc:
            raise InputError(f"backbone.adapter {spec.backbone.adapter}: {exc}") from exc
        build_kw: dict[str, Any] = dict(spec.backbone.options)
        if device != "cpu":
            build_kw["device"] = device
        try:
            self.model = self.adapter.build(config, weights, **build_kw)
        except TypeError as exc:  # an option the backbone's build() does not take
            raise InputError(
                f"backbone {backbone!r} refused the build options "
                f"{sorted(spec.backbone.options)} (--backbone-option / a run spec's "
                f"backbone.options): {exc}"
            ) from exc
        self.model.eval()
        self.handle = memix.attach(self.model, self.policy, adapter=self.adapter)
        options = dict(streamer_options or {})
        try:
            self.streamer = self.adapter.streamer(self.model, **options)
        except (TypeError, ValueError) as exc:
            self.handle.detach()
            if not options or isinstance(exc, InputError):
                raise
            given = ", ".join(f"{k}={v!r}" for k, v in options.items())
            raise InputError(
                f"--streamer-opt {given}: backbone {backbone!r} refused it: {exc}"
            ) from exc

    @classmethod
    def from_spec(cls, spec: Any, **kwargs: Any) -> PolicyRun:
        """A run of a :class:`memix.run_spec.RunSpec` (its backbone and policy; the stream is
        the caller's). ``kwargs``: ``device``, ``threads``, ``streamer_options``."""
        b = spec.backbone
        return cls(
            b.name,
            spec.policy_source(),
            config=b.config,
            weights=b.weights,
            backbone_options=dict(b.options),
            adapter_options=dict(b.adapter),
            **kwargs,
        )

    @property
    def session(self) -> Any:
        return self.handle.session

    def reset(self) -> None:
        """Start a new stream (backbone state and per-stream policy memory)."""
        self.streamer.reset()
        self.session.reset()

    def step(self, image: np.ndarray) -> Any:
        """Run one frame; returns the adapter's :class:`~memix.adapter.FramePrediction`.

        A frame the backbone cannot take raises :class:`~memix.errors.FrameSizeError`; callers
        name the frame with :func:`memix.frame_checks.at_frame`."""
        import torch

        with torch.inference_mode():
            return self.streamer.step(image)

    def write_counts(self) -> np.ndarray:
        """Per-token write counts so far, [S] int64."""
        return self.session.diagnostics.write_counts.detach().cpu().numpy().astype(np.int64)

    def last_mask(self) -> np.ndarray | None:
        """The last frame's write mask [S] (batch item 0), or None before the first frame."""
        rec = self.session.last_step
        if rec is None:
            return None
        return rec.mask.detach().cpu().numpy().reshape(-1, rec.mask.shape[-1])[0].astype(bool)

    def snapshot_pieces(self) -> dict[str, Any]:
        """The run's stateful pieces by snapshot namespace: the streamer (``model``) and the
        attachment's (``adapter``, ``session``)."""
        return {"model": self.streamer, **self.handle.snapshot_pieces()}

    def snapshot_tensors(self) -> dict[str, Any]:
        """Everything needed to continue this stream bit-identically, in the one snapshot
        layout of :mod:`memix.snapshots` (:func:`~memix.snapshots.take` of
        :meth:`snapshot_pieces`)."""
        from memix.snapshots import take

        return take(self.snapshot_pieces())

    def load_snapshot_tensors(
        self, tensors: dict[str, Any], source: str | os.PathLike[str] = "snapshot"
    ) -> None:
        """Restore :meth:`snapshot_tensors` (:func:`memix.snapshots.restore`): another format
        version, a missing namespace or an entry that does not fit is an :class:`InputError`
        naming ``source``, raised before the run changes."""
        from memix.snapshots import restore

        restore(self.snapshot_pieces(), tensors, source)

    def close(self) -> None:
        """Detach the policy (the model is left as it was)."""
        self.handle.detach()


DEFAULT_BACKBONE = "cut3r"
"""``--backbone`` of ``memix run / eval / bench`` when not given: CUT3R, which then loads its
shipped trained weights ``cut3r-synth-tiny`` (see :func:`resolve_backbone_weights`)."""

DEFAULT_THREADS = 1
"""``--threads`` of ``memix run / eval / bench / demo``: one torch thread. The tiny shipped
model runs about 4× faster single-threaded than with torch's default on a 2-core machine, and
CPU numbers do not then depend on the machine's core count."""

THREADS_HELP = (
    "torch threads (default 1: small models run fastest single-threaded and CPU numbers do not "
    "depend on the core count; raise it for the full-size CUT3R configurations)"
)


def add_backbone_arguments(p: Any) -> None:
    """``--backbone``, ``--config``, ``--weights``, ``--threads`` with the shared defaults."""
    p.add_argument(
        "--backbone",
        default=DEFAULT_BACKBONE,
        help=f"registered backbone name (default: {DEFAULT_BACKBONE}; `memix plugins` lists them)",
    )
    p.add_argument(
        "--config",
        default=None,
        help="backbone configuration name; given without --weights the model has seeded "
        "random weights",
    )
    p.add_argument(
        "--weights",
        default=None,
        help="weights file or shipped name (default: the backbone's shipped weights, for "
        "cut3r: cut3r-synth-tiny, configuration implied)",
    )
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS, help=THREADS_HELP)


def _adapter(backbone: str) -> Any:
    import memix

    cls = memix.get_registries().backbones.get(backbone)
    return cls() if isinstance(cls, type) else cls


def resolve_backbone_weights(
    backbone: str, config: str | None, weights: str | None
) -> tuple[str | None, str | None]:
    """``(weights path, note)`` for ``memix run / eval / bench / check``.

    A shipped weights name (the adapter's ``named_weights``) becomes its file. Without
    ``weights`` and ``config`` the adapter's ``default_weights`` are used (CUT3R: the trained
    ``cut3r-synth-tiny``); without weights otherwise the model has seeded random weights and
    the note says so. The note (or None) is for stderr.
    """
    adapter = _adapter(backbone)
    if weights is not None:
        return adapter.resolve_weights(weights), None
    default = adapter.default_weights
    if config is None and default:
        return adapter.resolve_weights(default), (
            f"note: no --weights given: backbone {backbone!r} uses its shipped trained weights "
            f"{default!r} (pass --weights FILE for others)"
        )
    return None, random_weights_note(backbone, config, None, tuple(adapter.named_weights()))


def random_weights_note(
    backbone: str, config: str | None, weights: str | None, named: tuple[str, ...] = ()
) -> str | None:
    """The stderr note for ``memix run`` / ``eval`` without ``--weights``, else None.

    Without weights an adapter builds seeded random weights (for tests and speed checks), so
    the predictions are not a reconstruction, and a full-size default configuration can take
    minutes per frame on a CPU; a researcher who forgot ``--weights`` should learn that at
    once, not from the numbers.
    """
    if weights is not None:
        return None
    what = f"configuration {config!r}" if config else "its default configuration"
    return (
        f"note: no --weights given: backbone {backbone!r} runs {what} with seeded random "
        "weights, so its predictions are not a reconstruction (pass --weights FILE"
        + "".join(f" or --weights {n}" for n in named)
        + "; `memix plugins` lists the backbones)"
    )
