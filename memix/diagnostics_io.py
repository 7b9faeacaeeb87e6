"""Export and plot a session's :class:`memix.session.Diagnostics`.

* :func:`export_diagnostics` writes per-token write counts (and, when the session recorded
  them, per-frame masks and gate values) to ``.npz`` or ``.json``; :func:`load_diagnostics`
  reads either back bit-exactly.
* :func:`plot_write_counts` draws the paper's Fig. A1 (per-token write-count histogram and
  the sorted write-count curve, one line per policy); :func:`plot_frames` draws the
  per-frame masks and gates of one run as token × frame images.

Every file is written atomically (temporary file in the target directory, then
``os.replace``), so a crash never leaves a half-written output. Importing this module does
not import torch; matplotlib is imported (Agg, no pyplot) only when plotting.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from memix.atomic import atomic_write

FORMAT = "memix-diagnostics"
FORMAT_VERSION = 1


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file + fsync + ``os.replace``)."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _np(x: Any) -> np.ndarray:
    """A tensor (any device) or array-like as a numpy array, without importing torch."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _stack(frames: list[Any], what: str, dtype: Any) -> np.ndarray | None:
    if not frames:
        return None
    arrays = [_np(f).astype(dtype, copy=False) for f in frames]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1:
        raise ValueError(f"recorded {what} have different shapes {sorted(shapes)}; cannot stack")
    return np.stack(arrays)


@dataclass
class DiagnosticsRecord:
    """Diagnostics as numpy arrays (what the export files hold).

    Attributes:
        write_counts: int64 [S], frames in which each token was written, summed over batch.
        frames: frames committed.
        masks: bool [T, B, S] per-frame write masks, or None if not recorded.
        gates: float32 [T, B, S] per-frame gates G, or None if not recorded.
        policy: the policy name, if given at export.
    """

    write_counts: np.ndarray
    frames: int
    masks: np.ndarray | None = None
    gates: np.ndarray | None = None
    policy: str | None = None

    @classmethod
    def from_diagnostics(cls, diagnostics: Any, policy: str | None = None) -> DiagnosticsRecord:
        """From a :class:`memix.session.Diagnostics` (or anything with its attributes)."""
        if isinstance(diagnostics, DiagnosticsRecord):
            return diagnostics
        return cls(
            write_counts=_np(diagnostics.write_counts).astype(np.int64),
            frames=int(diagnostics.frames),
            masks=_stack(list(getattr(diagnostics, "masks", []) or []), "masks", np.bool_),
            gates=_stack(list(getattr(diagnostics, "gates", []) or []), "gates", np.float32),
            policy=policy,
        )

    def to_diagnostics(self) -> Any:
        """A :class:`memix.session.Diagnostics` with torch tensors (imports torch)."""
        import torch

        from memix.session import Diagnostics

        return Diagnostics(
            write_counts=torch.from_numpy(self.write_counts.copy()),
            frames=self.frames,
            masks=[torch.from_numpy(m.copy()) for m in self.masks]
            if self.masks is not None
            else [],
            gates=[torch.from_numpy(g.copy()) for g in self.gates]
            if self.gates is not None
            else [],
        )


def export_diagnostics(
    diagnostics: Any,
    path: str | os.PathLike[str],
    *,
    policy: str | None = None,
    format: str | None = None,
) -> Path:
    """Write diagnostics to ``path`` as ``npz`` or ``json`` (default: from the suffix).

    Args:
        diagnostics: a :class:`memix.session.Diagnostics` (``session.diagnostics``) or a
            :class:`DiagnosticsRecord`.
        path: output file; parent directories are created.
        policy: a policy name stored with the data (plot labels).
        format: ``"npz"`` or ``"json"``; required if the suffix is neither.

    Returns:
        The path written.
    """
    path = Path(path)
    fmt = (format or path.suffix.lstrip(".")).lower()
    if fmt not in {"npz", "json"}:
        raise ValueError(f"{path}: unknown diagnostics format {fmt!r}; use .npz or .json")
    rec = DiagnosticsRecord.from_diagnostics(diagnostics, policy)
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "policy": rec.policy}
    if fmt == "json":
        doc = {
            **meta,
            "frames": rec.frames,
            "num_tokens": int(rec.write_counts.shape[0]),
            "write_counts": rec.write_counts.tolist(),
            "masks": rec.masks.tolist() if rec.masks is not None else None,
            "gates": rec.gates.tolist() if rec.gates is not None else None,
        }
        return atomic_write_text(path, json.dumps(doc) + "\n")
    arrays: dict[str, np.ndarray] = {
        "meta": np.asarray(json.dumps(meta)),
        "write_counts": rec.write_counts,
        "frames": np.asarray(rec.frames, dtype=np.int64),
    }
    if rec.masks is not None:
        arrays["masks"] = rec.masks
    if rec.gates is not None:
        arrays["gates"] = rec.gates
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_diagnostics(path: str | os.PathLike[str]) -> DiagnosticsRecord:
    """Read a file written by :func:`export_diagnostics` (``.npz`` or ``.json``).

    Raises:
        InputFileNotFoundError: the file is missing or is a folder (a ``FileNotFoundError``,
            as before these checks).
        InputError: the file is damaged, not a memix diagnostics file, or its arrays
            disagree (write counts not [S], masks / gates not [..., S]).
    """
    from memix.errors import InputError, InputFileNotFoundError

    path = Path(path)
    if path.is_dir():
        raise InputFileNotFoundError(f"{path}: is a folder; give a diagnostics .npz or .json file")
    if not path.is_file():
        raise InputFileNotFoundError(f"{path}: no such diagnostics file")
    try:
        record = _read_diagnostics(path)
    except InputError:
        raise
    except Exception as exc:  # damaged zip / JSON, missing entries, wrong types
        raise InputError(
            f"{path}: not a readable memix diagnostics file ({type(exc).__name__}: {exc})"
        ) from exc
    s = record.write_counts.shape
    bad = len(s) != 1 or any(
        a is not None and (a.ndim < 1 or a.shape[-1:] != s) for a in (record.masks, record.gates)
    )
    if bad:
        shapes = {k: getattr(getattr(record, k), "shape", None) for k in ("masks", "gates")}
        raise InputError(
            f"{path}: inconsistent diagnostics: write_counts has shape {s} (want [S]), "
            f"masks {shapes['masks']}, gates {shapes['gates']} (want [..., S])"
        )
    return record


def _read_diagnostics(path: Path) -> DiagnosticsRecord:
    from memix.errors import InputError

    if path.suffix.lower() == ".json":
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise InputError(f"{path}: not a memix diagnostics file")
        masks, gates = doc.get("masks"), doc.get("gates")
        return DiagnosticsRecord(
            write_counts=np.asarray(doc["write_counts"], dtype=np.int64),
            frames=int(doc["frames"]),
            masks=np.asarray(masks, dtype=np.bool_) if masks is not None else None,
            gates=np.asarray(gates, dtype=np.float32) if gates is not None else None,
            policy=doc.get("policy"),
        )
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"])) if "meta" in data else {}
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise InputError(f"{path}: not a memix diagnostics file")
        return DiagnosticsRecord(
            write_counts=data["write_counts"].astype(np.int64),
            frames=int(data["frames"]),
            masks=data.get("masks"),
            gates=data.get("gates"),
            policy=meta.get("policy"),
        )


def _counts(value: Any) -> np.ndarray:
    if hasattr(value, "write_counts"):
        value = value.write_counts
    return _np(value).astype(np.int64).reshape(-1)


def _save_figure(fig: Any, path: str | os.PathLike[str], dpi: int) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return atomic_write_bytes(path, buf.getvalue())


def plot_write_counts(
    runs: Mapping[str, Any],
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Fig. A1: per-token write-count histogram and sorted write-count curve, per policy.

    Args:
        runs: {label: Diagnostics | DiagnosticsRecord | write counts [S]}; one line each.
        path: PNG output path (written atomically).
        title: figure title.

    Returns:
        The path written.
    """
    from matplotlib.figure import Figure

    if not runs:
        raise ValueError("plot_write_counts needs at least one run")
    counts = {label: _counts(v) for label, v in runs.items()}
    top = max(int(c.max(initial=0)) for c in counts.values())
    edges = np.arange(top + 2) - 0.5
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_hist, ax_sorted = fig.subplots(1, 2)
    for label, c in counts.items():
        hist, _ = np.histogram(c, bins=edges)
        ax_hist.stairs(hist, edges, label=label)
        ax_sorted.plot(np.arange(c.size), np.sort(c)[::-1], label=label)
    ax_hist.set(
        xlabel="writes per token", ylabel="number of tokens", title="per-token write counts"
    )
    ax_sorted.set(
        xlabel="token rank (most written first)", ylabel="writes", title="sorted write counts"
    )
    ax_sorted.legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return _save_figure(fig, path, dpi)


def plot_frames(
    diagnostics: Any,
    path: str | os.PathLike[str],
    *,
    batch_index: int = 0,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Per-frame masks and gates of one recorded run as token × frame images (PNG).

    Raises:
        ValueError: the session did not record masks (attach with ``record=True``).
    """
    from matplotlib.figure import Figure

    rec = DiagnosticsRecord.from_diagnostics(diagnostics)
    if rec.masks is None:
        raise ValueError("no per-frame masks recorded; attach with record=True")
    panels = [("write mask M (white = written)", rec.masks[:, batch_index].astype(np.float32))]
    if rec.gates is not None:
        panels.append(("gate G", rec.gates[:, batch_index]))
    fig = Figure(figsize=(10, 2.2 * len(panels) + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(panels), 1))
    for ax, (name, image) in zip(axes, panels):
        im = ax.imshow(image, aspect="auto", interpolation="nearest", cmap="gray", vmin=0, vmax=1)
        ax.set(xlabel="state token", ylabel="frame", title=name)
        fig.colorbar(im, ax=ax)
    if title:
        fig.suptitle(title)
    return _save_figure(fig, path, dpi)
