"""The one snapshot format of a stream, and the only module that composes and splits it.

A snapshot is one flat dict of CPU tensors (safetensors-ready) in one key layout,
``<namespace>.<key>``:

* ``model``: the backbone's recurrent stream state, from the streamer
  (:class:`memix.adapter.StreamingBackbone`);
* ``adapter``: the hook file's per-stream bookkeeping, owned by its seams of the attachment
  (e.g. CUT3R's stream clock);
* ``session``: the update session (frame index, generator, write counts, ``gate.*`` gate
  memory);
* ``run``: the driver's own (``memix run``'s ``run.frames_done``, an environment's episode
  position and random generator);
* ``format``: ``format.version`` (:data:`SNAPSHOT_VERSION`) and, for every namespace composed,
  ``format.entries.<namespace>`` (its number of entries), so that a missing or truncated
  namespace is told apart from an empty one.

Every stateful piece contributes through one method pair, :class:`Snapshottable`
(``snapshot_state()`` / ``restore_state(tensors)``), with keys *within* its namespace; the
pieces never see each other's entries. :func:`take` composes the pieces' states,
:func:`restore` checks a snapshot (version, layout, every namespace present, NaN / inf) and
restores each piece, putting back what it had when a later piece refuses its entries: a
refused snapshot changes nothing. Problem texts of the ``*_problem`` helpers let a piece list
every unfit entry in one error before it changes any state.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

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
    "restore",
    "restore_snapshot",
    "split",
    "take",
]

SNAPSHOT_VERSION = 2
"""The snapshot format version; a snapshot of another version is refused (:func:`check_version`).
Version 2: the streamers' entries hold the backbone state only (no ``policy.*``) and every
composed namespace is declared in ``format.entries.<namespace>``."""

VERSION_KEY = "format.version"
"""The entry holding :data:`SNAPSHOT_VERSION` (an int64 scalar) in a composed snapshot."""

ENTRIES_PREFIX = "format.entries."
"""``format.entries.<namespace>``: the number of entries a composed namespace holds."""

NAMESPACES = ("format", "model", "adapter", "session", "run")
"""The one key layout: ``<namespace>.<key>`` (see the module docstring)."""

RESTART_HINT = "rerun with --restart (or start the stream afresh)"


@runtime_checkable
class Snapshottable(Protocol):
    """A stateful piece of a stream: what it returns restores it bit-identically.

    ``snapshot_state()`` returns CPU tensors keyed *within* the piece's namespace (copies: a
    later frame never changes a snapshot taken earlier). ``restore_state(tensors)`` checks
    every entry first and raises (``KeyError`` / ``ValueError``, e.g.
    :class:`~memix.errors.InputError`) naming the entry without changing anything if one does
    not fit; afterwards the piece continues exactly as the one that was snapshotted."""

    def snapshot_state(self) -> dict[str, Tensor]: ...

    def restore_state(self, tensors: dict[str, Tensor]) -> None: ...


def compose(parts: Mapping[str, Mapping[str, Tensor]]) -> dict[str, Tensor]:
    """One snapshot from the pieces' tensors by namespace (:data:`NAMESPACES`), with
    :data:`VERSION_KEY` and ``format.entries.<namespace>`` added; every tensor contiguous on
    the CPU."""
    out: dict[str, Tensor] = {VERSION_KEY: torch.tensor(SNAPSHOT_VERSION, dtype=torch.int64)}
    for ns, tensors in parts.items():
        if ns not in NAMESPACES or ns == "format":
            raise ValueError(f"snapshot namespace {ns!r} is not one of {NAMESPACES[1:]}")
        out[ENTRIES_PREFIX + ns] = torch.tensor(len(tensors), dtype=torch.int64)
        for k, v in tensors.items():
            out[f"{ns}.{k}"] = v.detach().cpu().contiguous()
    return out


def take(pieces: Mapping[str, Snapshottable]) -> dict[str, Tensor]:
    """The snapshot of ``pieces`` (``{namespace: piece}``): :func:`compose` of each piece's
    ``snapshot_state()``."""
    return compose({ns: piece.snapshot_state() for ns, piece in pieces.items()})


def split(
    tensors: Mapping[str, Tensor],
    source: str | os.PathLike[str],
    require: tuple[str, ...] = (),
) -> dict[str, dict]:
    """The inverse of :func:`compose` after :func:`check_version`: ``{namespace: {key: t}}``
    (every namespace of the layout present, maybe empty).

    Raises :class:`InputError` naming ``source`` for an entry outside the layout, a namespace
    of ``require`` the snapshot does not declare (``format.entries.<namespace>``), or a
    declared namespace holding another number of entries than declared."""
    check_version(tensors, source)
    out: dict[str, dict] = {ns: {} for ns in NAMESPACES if ns != "format"}
    declared: dict[str, int] = {}
    for key, v in tensors.items():
        ns, dot, rest = key.partition(".")
        if key == VERSION_KEY:
            continue
        if key.startswith(ENTRIES_PREFIX) and key[len(ENTRIES_PREFIX) :] in out:
            if not isinstance(v, Tensor) or v.dim() != 0 or v.is_floating_point():
                raise InputError(f"{source}: {key} is not an integer scalar; {RESTART_HINT}")
            declared[key[len(ENTRIES_PREFIX) :]] = int(v)
            continue
        if not dot or ns not in out:
            raise InputError(
                f"{source}: entry {key!r} is outside the snapshot layout "
                f"(<namespace>.<key>, namespaces {', '.join(NAMESPACES)})"
            )
        out[ns][rest] = v
    missing = [ns for ns in require if ns not in declared]
    if missing:
        raise InputError(
            f"{source}: the snapshot lacks the namespace(s) {', '.join(missing)} "
            f"(it declares {', '.join(sorted(declared)) or 'none'}); {RESTART_HINT}"
        )
    for ns, n in declared.items():
        if len(out[ns]) != n:
            raise InputError(
                f"{source}: namespace {ns!r} holds {len(out[ns])} entries, the snapshot "
                f"declares {n} (truncated or edited); {RESTART_HINT}"
            )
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
            f"{SNAPSHOT_VERSION} (written by another memix version: {RESTART_HINT})"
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


def restore(
    pieces: Mapping[str, Snapshottable],
    tensors: Mapping[str, Any],
    source: str | os.PathLike[str] = "snapshot",
) -> None:
    """Restore the snapshot ``tensors`` (read from ``source``) into ``pieces``
    (``{namespace: piece}``, the same namespaces :func:`take` was given).

    Refused with one :class:`~memix.errors.InputError` naming ``source`` — before any piece
    changes — for another format version, an entry outside the layout, a missing namespace,
    NaN / inf values anywhere, and whatever a piece refuses (a missing entry, a wrong shape or
    dtype, a fractional count): the pieces restored before the refusing one get back the state
    they had."""
    check_version(tensors, source)
    bad = non_finite_keys(tensors)
    if bad:
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        raise InputError(
            f"{source}: tensor(s) {', '.join(bad[:5])}{more} hold NaN or inf values; the run "
            "diverged or the snapshot is damaged"
        )
    parts = split(tensors, source, require=tuple(pieces))
    homeless = [ns for ns, entries in parts.items() if entries and ns not in (*pieces, "run")]
    if homeless:
        raise InputError(
            f"{source}: the snapshot holds {' and '.join(homeless)} state this stream has no "
            f"place for (it restores {', '.join(pieces)}: was a policy attached when it was "
            "taken and none is now?)"
        )
    backups = {ns: piece.snapshot_state() for ns, piece in pieces.items()}
    done: list[str] = []
    for ns, piece in pieces.items():
        try:
            piece.restore_state(dict(parts[ns]))
        except (KeyError, ValueError) as e:  # MemixErrors of the pieces are ValueErrors
            for back in done:  # the refusing piece checked before it changed anything
                pieces[back].restore_state(backups[back])
            text = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
            raise InputError(f"{source}: {ns}: {text}") from None
        done.append(ns)


class _HasPieces(Protocol):
    def snapshot_pieces(self) -> dict[str, Snapshottable]: ...


def restore_snapshot(
    run: _HasPieces, tensors: dict[str, Any], source: str | os.PathLike[str]
) -> None:
    """:func:`restore` into ``run.snapshot_pieces()`` (``memix run --resume``)."""
    restore(run.snapshot_pieces(), tensors, source)
