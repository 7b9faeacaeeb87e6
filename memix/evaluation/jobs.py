"""Eval jobs and their on-disk result store.

A **job** is one ``(policy, stream, frames N)`` cell of an evaluation. Its result is a JSON file
``<out>/jobs/<stream>/<policy>/n<N>.json`` written atomically; a rerun with the same settings finds
it and skips the job. The settings that change a result (backbone, config, weights and their
content, stride, tasks, metric options) form a **fingerprint** stored in ``<out>/settings.json``
and in every job file; a rerun with different settings into the same folder is refused rather
than silently mixing results.

A **task** groups the jobs of one ``(policy, stream)`` pair: the stream is run once up to the
largest missing N and every N is scored on its prefix (see :mod:`memix.evaluation.scoring`).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from memix.atomic import write_json
from memix.errors import InputError

__all__ = [
    "EvalSettings",
    "JobStore",
    "Task",
    "file_fingerprint",
    "json_fingerprint",
    "policy_fingerprint",
    "safe_name",
    "weights_fingerprint",
]


def safe_name(text: str) -> str:
    """A file-system-safe label: path stem for files, ``[A-Za-z0-9_.-]`` otherwise."""
    stem = Path(text).stem if ("/" in text or text.endswith((".mcap", ".yaml", ".yml"))) else text
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem) or "unnamed"


@dataclass(frozen=True)
class EvalSettings:
    """Everything that changes a job's numbers (identical for every job of one eval)."""

    backbone: str
    config: str | None
    weights: str | None
    tasks: tuple[str, ...]
    stride: int
    scoring: dict[str, Any]
    streamer_options: dict[str, Any] = field(default_factory=dict)
    weights_content: str | None = None
    """:func:`file_fingerprint` of the weights file (None without one): a retrained file at the
    same path is other settings, so its folder's old results are never reused."""
    backbone_options: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of the backbone's ``build`` (``--backbone-option``, a spec's)."""
    adapter_options: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of the hook-file class (``--backbone-option adapter.KEY=…``)."""

    def to_dict(self) -> dict[str, Any]:
        out = {
            "backbone": self.backbone,
            "config": self.config,
            "weights": self.weights,
            "weights_content": self.weights_content,
            "tasks": list(self.tasks),
            "stride": self.stride,
            "scoring": dict(self.scoring),
            "streamer_options": dict(self.streamer_options),
        }
        # only when set, so evaluations without options keep their fingerprints (and resume)
        if self.backbone_options:
            out["backbone_options"] = dict(self.backbone_options)
        if self.adapter_options:
            out["adapter_options"] = dict(self.adapter_options)
        return out

    def fingerprint(self) -> str:
        return json_fingerprint(self.to_dict())


@dataclass(frozen=True)
class Task:
    """One (policy, stream) pair to stream once and score on each prefix in ``frames``."""

    policy: str
    policy_label: str
    stream: str
    stream_label: str
    frames: tuple[int, ...]
    settings: EvalSettings
    extra: dict[str, Any] = field(default_factory=dict)
    policy_fingerprint: str = ""
    """Hash of the resolved policy: a stored result of an edited policy file is recomputed."""
    stream_fingerprint: str = ""
    """Hash of the stream file (:func:`file_fingerprint`): a replaced stream is recomputed."""


def json_fingerprint(obj: Any) -> str:
    """A short hash of a JSON-serialisable object, independent of its keys' order."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def file_fingerprint(path: str | Path, chunk: int = 1 << 16) -> str:
    """A short hash identifying a file's content cheaply: its size, first and last 64 KiB (an
    MCAP file ends with its summary and CRCs; a safetensors file starts with its header and every
    trained tensor changes), independent of its path and mtime."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        h.update(str(size).encode())
        f.seek(0)
        h.update(f.read(chunk))
        f.seek(max(0, size - chunk))
        h.update(f.read(chunk))
    return h.hexdigest()[:16]


def weights_fingerprint(weights: str | Path | None) -> str | None:
    """:func:`file_fingerprint` of a weights file; None without weights or for a path that is not
    a file (the backbone's loader then reports it)."""
    if weights is None or not Path(weights).is_file():
        return None
    return file_fingerprint(weights)


def policy_fingerprint(policy: Any) -> str:
    """A short hash of a policy's resolved YAML (every parameter spelled out)."""
    return hashlib.sha256(policy.resolved().to_yaml().encode()).hexdigest()[:16]


class JobStore:
    """The ``<out>/jobs`` tree of one evaluation (see module docstring)."""

    def __init__(self, out: str | Path, settings: EvalSettings):
        self.out = Path(out)
        self.settings = settings
        self.fingerprint = settings.fingerprint()

    def bind(self) -> None:
        """Create the folder and record the settings; refuse a folder made with other settings."""
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / "settings.json"
        if path.exists():
            try:
                old = json.loads(path.read_text(encoding="utf-8"))
                if not isinstance(old, dict):
                    raise ValueError(f"expected a JSON object, got {type(old).__name__}")
            except (OSError, ValueError) as exc:
                raise InputError(
                    f"{path}: unreadable ({exc}); this output folder cannot be resumed. "
                    "Use a new --out folder or delete the old one."
                ) from exc
            if old.get("fingerprint") != self.fingerprint:
                raise InputError(
                    f"{path}: this output folder holds results made with other settings "
                    f"({json.dumps(old.get('settings'), sort_keys=True)}); now "
                    f"{json.dumps(self.settings.to_dict(), sort_keys=True)}. "
                    "Use a new --out folder or delete the old one."
                )
            return
        write_json(path, {"fingerprint": self.fingerprint, "settings": self.settings.to_dict()})

    def path(self, stream_label: str, policy_label: str, n: int) -> Path:
        return self.out / "jobs" / stream_label / policy_label / f"n{n}.json"

    def load(
        self,
        stream_label: str,
        policy_label: str,
        n: int,
        policy_fp: str = "",
        stream_fp: str = "",
    ) -> dict[str, Any] | None:
        """The stored result of a job, or None if absent, unreadable, from other settings or
        (``policy_fp`` / ``stream_fp`` given) from another version of the policy or stream."""
        p = self.path(stream_label, policy_label, n)
        if not p.exists():
            return None
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(data, dict) or data.get("fingerprint") != self.fingerprint:
            return None
        if policy_fp and data.get("policy_fingerprint") != policy_fp:
            return None
        if stream_fp and data.get("stream_fingerprint") != stream_fp:
            return None
        return data

    def missing(self, task: Task) -> tuple[int, ...]:
        """The prefixes of ``task`` that have no stored result yet."""
        return tuple(
            n
            for n in task.frames
            if self.load(
                task.stream_label,
                task.policy_label,
                n,
                task.policy_fingerprint,
                task.stream_fingerprint,
            )
            is None
        )

    def save(self, result: dict[str, Any]) -> Path:
        """Store one job result (must hold ``stream``, ``policy``, ``frames``) atomically."""
        p = self.path(result["stream"], result["policy"], int(result["frames"]))
        write_json(p, {**result, "fingerprint": self.fingerprint})
        return p

    def all_results(self) -> list[dict[str, Any]]:
        """Every stored job result with this fingerprint, sorted by stream, policy, frames."""
        out = []
        for p in sorted((self.out / "jobs").glob("*/*/n*.json")):
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise InputError(
                    f"{p}: unreadable job result ({exc}); delete it and rerun to recompute it"
                ) from exc
            if isinstance(data, dict) and data.get("fingerprint") == self.fingerprint:
                out.append(data)
        out.sort(key=lambda r: (r["stream"], r["policy"], int(r["frames"])))
        return out
