"""Checks for the tensors of a stream snapshot (what a streamer's and an update session's
``state_tensors()`` return, and ``memix run --resume`` reads back from
``.work/snapshot.safetensors``).

A snapshot is a file: it can be damaged, edited, or written by another version. Each check
returns a problem text (None when the tensor is fine) so that a loader can list every problem
in one error of its own type and refuse the snapshot *before* changing any state: a tensor of
the wrong dtype would otherwise fail deep inside torch on the next frame, a NaN would spread
through the run, a fractional count or a negative frame index would be silently accepted.
:func:`restore_snapshot` is the resume entry point: it names the snapshot file in its error.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, Protocol

import torch
from torch import Tensor

from memix.errors import InputError

__all__ = [
    "NAMESPACES",
    "SNAPSHOT_VERSION",
    "VERSION_KEY",
    "Snapshottable",
    "bool_problem",
    "check_version",
    "compose",
    "count_problem",
    "float_problem",
    "non_finite_keys",
    "restore_snapshot",
    "session_snapshot_problems",
    "split",
]

SNAPSHOT_VERSION = 1
"""The snapshot format version; a snapshot of another version is refused (:func:`check_version`)."""

VERSION_KEY = "format.version"
"""The entry holding :data:`SNAPSHOT_VERSION` (an int64 scalar) in a composed snapshot."""

NAMESPACES = ("format", "model", "adapter", "session", "run")
"""The one key layout: ``<namespace>.<key>``. ``model``: the backbone's recurrent stream state
(the streamer's); ``adapter``: the hook file's per-stream bookkeeping (e.g. CUT3R's stream
clock, owned by its seam); ``session``: the update session (frame index, RNG, write counts,
``session.gate.*`` gate memory); ``run``: the driver's own (``run.frames_done``)."""


class Snapshottable(Protocol):
    """A stateful piece of a stream: what it returns restores it bit-identically.

    ``snapshot_state()`` returns CPU tensors keyed *within* the piece's namespace;
    ``restore_state(tensors)`` checks every entry first and raises (``KeyError`` /
    ``ValueError``) without changing anything if one does not fit."""

    def snapshot_state(self) -> dict[str, Tensor]: ...

    def restore_state(self, tensors: dict[str, Tensor]) -> None: ...


def compose(parts: Mapping[str, Mapping[str, Tensor]]) -> dict[str, Tensor]:
    """One snapshot from the pieces' tensors by namespace (:data:`NAMESPACES`), with
    :data:`VERSION_KEY` added; every tensor contiguous on the CPU."""
    out: dict[str, Tensor] = {VERSION_KEY: torch.tensor(SNAPSHOT_VERSION, dtype=torch.int64)}
    for ns, tensors in parts.items():
        if ns not in NAMESPACES or ns == "format":
            raise ValueError(f"snapshot namespace {ns!r} is not one of {NAMESPACES[1:]}")
        for k, v in tensors.items():
            out[f"{ns}.{k}"] = v.detach().cpu().contiguous()
    return out


def split(tensors: Mapping[str, Tensor], source: str | os.PathLike[str]) -> dict[str, dict]:
    """The inverse of :func:`compose` after :func:`check_version`: ``{namespace: {key: t}}``
    (every namespace present, maybe empty). An entry outside the layout is an
    :class:`InputError` naming ``source``."""
    check_version(tensors, source)
    out: dict[str, dict] = {ns: {} for ns in NAMESPACES if ns != "format"}
    for key, v in tensors.items():
        ns, dot, rest = key.partition(".")
        if key == VERSION_KEY:
            continue
        if not dot or ns not in out:
            raise InputError(
                f"{source}: entry {key!r} is outside the snapshot layout "
                f"(<namespace>.<key>, namespaces {', '.join(NAMESPACES)})"
            )
        out[ns][rest] = v
    return out


def check_version(tensors: Mapping[str, Any], source: str | os.PathLike[str]) -> None:
    """Refuse a snapshot without :data:`VERSION_KEY` or of another version, naming
    ``source`` and both versions."""
    v = tensors.get(VERSION_KEY)
    found = None
    if isinstance(v, Tensor) and v.dim() == 0 and not v.is_floating_point():
        found = int(v)
    if found != SNAPSHOT_VERSION:
        what = "has no format version" if v is None else f"has format version {found or v!r}"
        raise InputError(
            f"{source}: the snapshot {what}; this memix reads snapshot format "
            f"{SNAPSHOT_VERSION} (written by another memix version: rerun with --restart)"
        )


def _name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def float_problem(key: str, t: Tensor, dtype: torch.dtype) -> str | None:
    """``t`` must have exactly ``dtype`` (the live state's; a resumed stream then continues
    bit-identically) and hold no NaN or ±inf."""
    if t.dtype != dtype:
        return f"{key} is {_name(t.dtype)}; this model's state is {_name(dtype)}"
    if t.numel() and not bool(torch.isfinite(t).all()):
        return f"{key} holds NaN or inf values (the run diverged or the snapshot is damaged)"
    return None


def count_problem(key: str, t: Tensor, *, scalar: bool) -> str | None:
    """``t`` must be an integer tensor (a scalar if ``scalar``) of values ≥ 0: a frame index,
    a frame count, per-token write counts."""
    what = "an integer scalar ≥ 0" if scalar else "an integer tensor of counts ≥ 0"
    if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
        return f"{key} is {_name(t.dtype)}; expected {what}"
    if scalar and t.dim() != 0:
        return f"{key} has shape {tuple(t.shape)}; expected {what}"
    if t.numel() and int(t.min()) < 0:
        found = f"is {int(t)}" if scalar else f"holds {int(t.min())}"
        return f"{key} {found}; expected {what}"
    return None


def bool_problem(key: str, t: Tensor, shape: tuple[int, ...] | None = ()) -> str | None:
    """``t`` must be a bool tensor of ``shape`` (``()``: a scalar; None: any shape)."""
    if t.dtype != torch.bool:
        return f"{key} is {_name(t.dtype)}; expected bool"
    if shape is not None and tuple(t.shape) != shape:
        return f"{key} has shape {tuple(t.shape)}; expected {shape}"
    return None


def non_finite_keys(tensors: Mapping[str, Any]) -> list[str]:
    """The names of the floating-point tensors in ``tensors`` holding NaN or ±inf."""
    return [
        k
        for k, v in tensors.items()
        if isinstance(v, Tensor)
        and v.is_floating_point()
        and v.numel()
        and not bool(torch.isfinite(v).all())
    ]


def session_snapshot_problems(
    tensors: Mapping[str, Tensor], num_tokens: int, generator: torch.Generator
) -> list[str]:
    """What is unfit in an :class:`~memix.session.UpdateSession` snapshot (its keys already
    checked) for a state of ``num_tokens`` tokens and a CPU ``generator`` like the live one;
    empty when it can be restored."""
    problems = [
        count_problem(k, tensors[k], scalar=True) for k in ("frame_index", "diagnostic_frames")
    ]
    counts = tensors["write_counts"]
    if counts.shape != (num_tokens,):
        problems.append(
            f"write_counts has shape {tuple(counts.shape)}, expected "
            f"({num_tokens},): the snapshot is from another backbone size"
        )
    else:
        problems.append(count_problem("write_counts", counts, scalar=False))
    gen, want = tensors["generator"], generator.get_state()
    if gen.dtype != torch.uint8 or gen.shape != want.shape:
        problems.append(
            f"generator is {_name(gen.dtype)} {tuple(gen.shape)}; "
            f"expected the CPU generator state, uint8 {tuple(want.shape)}"
        )
    else:
        try:
            torch.Generator(device="cpu").set_state(gen.cpu())
        except RuntimeError as e:
            problems.append(f"generator is not a valid CPU generator state ({e})")
    gate = {k: v for k, v in tensors.items() if k.startswith("gate.")}
    problems += [f"{k} holds NaN or inf values" for k in non_finite_keys(gate)]
    return [p for p in problems if p]


class _Restorable(Protocol):
    def load_snapshot_tensors(self, tensors: dict[str, Any], source: Any = ...) -> None: ...


def restore_snapshot(
    run: _Restorable, tensors: dict[str, Any], source: str | os.PathLike[str]
) -> None:
    """Check ``tensors`` (read from the snapshot file ``source``) and restore them into ``run``.

    Raises :class:`~memix.errors.InputError` naming ``source`` and the tensor: for NaN / inf
    values anywhere, and for whatever the streamer or the update session refuses (a missing
    entry, a wrong shape or dtype, a fractional count, a negative frame index) — they check
    before they change any state.
    """
    check_version(tensors, source)
    bad = non_finite_keys(tensors)
    if bad:
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        raise InputError(
            f"{source}: tensor(s) {', '.join(bad[:5])}{more} hold NaN or inf values; the run "
            "diverged or the snapshot is damaged"
        )
    try:
        run.load_snapshot_tensors(tensors, source)
    except (KeyError, ValueError) as e:  # MemixErrors of the loaders are ValueErrors
        text = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        raise InputError(f"{source}: {text}") from None
