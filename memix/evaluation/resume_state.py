"""The resume state of a partial ``memix run``, committed as one atomic unit.

``DIR/.work`` holds segment files (``seg_<first frame>.npz``: the per-frame outputs since the
previous commit), snapshot files (``snapshot_<frames done>.safetensors``: the recurrent
state after that many frames) and the manifest ``progress.json``, which names the snapshot,
the number of frames done and every segment with its first frame, frame count and SHA-256.

:meth:`ResumeState.commit` writes, in this order, each file under a name no committed file
has (temp file + ``os.replace``): the new segment, the new snapshot, then ``progress.json``.
That last ``os.replace`` is the commit: before it the previous manifest and the files it names
are untouched, after it the new ones are complete. Files no manifest names (left by a crash
between two steps) are removed after the commit and before a resume. :meth:`ResumeState.load`
verifies that the manifest, every segment's checksum and frame range, and the snapshot's own
frame count (``run.frames_done``) agree before anything continues; a mismatch is a
:class:`ResumeError` naming the file. :func:`open_partial` decides, for ``memix run`` under its
folder lock, whether a run starts fresh, resumes, or is refused.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from memix.atomic import write_bytes, write_json
from memix.errors import InputError, MemixError

__all__ = [
    "FORMAT",
    "PROGRESS",
    "ResumeError",
    "ResumeState",
    "RunWriteError",
    "SegmentEntry",
    "kept_text",
    "open_partial",
    "sha256_of",
]

PROGRESS = "progress.json"
FORMAT = 1
FRAMES_DONE_KEY = "run.frames_done"


class ResumeError(MemixError, ValueError):
    """The committed resume state is inconsistent or damaged (the message names the file)."""


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class SegmentEntry:
    """One committed segment: file name, first frame, number of frames, SHA-256."""

    name: str
    first: int
    frames: int
    sha256: str


@dataclass
class ResumeState:
    """What ``progress.json`` in ``work`` commits (see module docstring)."""

    work: Path
    fingerprint: str
    frames_done: int = 0
    snapshot: str | None = None
    snapshot_sha256: str | None = None
    segments: list[SegmentEntry] = field(default_factory=list)

    @property
    def path(self) -> Path:
        return self.work / PROGRESS

    def names(self) -> set[str]:
        """The files the committed state consists of."""
        out = {PROGRESS} | {s.name for s in self.segments}
        if self.snapshot:
            out.add(self.snapshot)
        return out

    def commit(self, segment: Any, snapshot: dict[str, Any]) -> None:
        """Store ``segment`` (a :class:`~memix.evaluation.run_outputs.Segment` starting at
        :attr:`frames_done`) and ``snapshot`` (the tensors after its last frame) and commit
        them with one ``os.replace`` of ``progress.json``."""
        import torch
        from safetensors.torch import save

        if segment.first != self.frames_done:
            raise ValueError(f"segment starts at {segment.first}, expected {self.frames_done}")
        done = self.frames_done + len(segment)
        seg_name = f"seg_{segment.first:08d}.npz"
        seg_path = self.work / seg_name
        segment.save(seg_path)
        snap_name = f"snapshot_{done:08d}.safetensors"
        tensors = {**snapshot, FRAMES_DONE_KEY: torch.tensor(done, dtype=torch.int64)}
        data = save(tensors, metadata={"format": str(FORMAT)})  # I/O below: plain OSErrors
        write_bytes(self.work / snap_name, data)
        entry = SegmentEntry(seg_name, segment.first, len(segment), sha256_of(seg_path))
        new = ResumeState(
            self.work,
            self.fingerprint,
            done,
            snap_name,
            sha256_of(self.work / snap_name),
            [*self.segments, entry],
        )
        write_json(new.path, new.to_json())  # the commit
        self.frames_done, self.snapshot, self.snapshot_sha256 = done, snap_name, new.snapshot_sha256
        self.segments = new.segments
        self.remove_debris()

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "fingerprint": self.fingerprint,
            "frames_done": self.frames_done,
            "snapshot": self.snapshot,
            "snapshot_sha256": self.snapshot_sha256,
            "segments": [vars(s) for s in self.segments],
        }

    def remove_debris(self) -> None:
        """Remove the files of uncommitted or superseded steps (never a committed one)."""
        keep = self.names()
        for p in self.work.iterdir():
            if p.name not in keep and p.is_file():
                p.unlink(missing_ok=True)

    @classmethod
    def load(cls, work: Path, fingerprint: str, total: int) -> ResumeState:
        """Read and verify the committed state (see module docstring).

        Raises :class:`ResumeError` naming the file that disagrees; ``OSError`` /
        ``ValueError`` for an unreadable ``progress.json``."""
        path = work / PROGRESS
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT:
            raise ResumeError(
                f"{path}: resume format {data.get('format')!r}, this memix writes {FORMAT} "
                "(written by another memix version)"
            )
        try:
            state = cls(
                work,
                str(data["fingerprint"]),
                int(data["frames_done"]),
                str(data["snapshot"]),
                str(data["snapshot_sha256"]),
                [
                    SegmentEntry(
                        str(s["name"]), int(s["first"]), int(s["frames"]), str(s["sha256"])
                    )
                    for s in data["segments"]
                ],
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ResumeError(f"{path}: malformed resume manifest ({exc!r})") from None
        if state.fingerprint != fingerprint:
            return state  # the caller refuses other settings with its own message
        state.verify(total)
        return state

    def verify(self, total: int) -> None:
        """Check frame counts, segment order and every file's checksum."""
        if not 0 < self.frames_done <= total:
            raise ResumeError(f"{self.path}: frames_done {self.frames_done} is not in 1..{total}")
        expect = 0
        for s in self.segments:
            if s.first != expect or s.frames < 1 or s.name != f"seg_{s.first:08d}.npz":
                raise ResumeError(
                    f"{self.path}: segment {s.name} covers frames {s.first}..{s.first + s.frames}"
                    f" but the previous ones end at frame {expect}"
                )
            expect += s.frames
            self._check_file(s.name, s.sha256, "segment")
        if expect != self.frames_done:
            raise ResumeError(
                f"{self.path}: the segments hold {expect} frames, the manifest says "
                f"{self.frames_done}"
            )
        assert self.snapshot is not None and self.snapshot_sha256 is not None
        self._check_file(self.snapshot, self.snapshot_sha256, "snapshot")

    def _check_file(self, name: str, sha: str, what: str) -> None:
        p = self.work / name
        if not p.is_file():
            raise ResumeError(f"{p}: {what} file missing")
        if sha256_of(p) != sha:
            raise ResumeError(
                f"{p}: {what} file changed since it was committed (checksum mismatch: damaged "
                "or swapped)"
            )

    def read_snapshot(self) -> dict[str, Any]:
        """The committed snapshot's tensors, without ``run.frames_done`` once it is checked to
        equal :attr:`frames_done`."""
        from safetensors.torch import load_file

        assert self.snapshot is not None
        p = self.work / self.snapshot
        tensors = load_file(str(p))
        own = tensors.pop(FRAMES_DONE_KEY, None)
        if own is None or own.dim() != 0 or int(own) != self.frames_done:
            found = "none" if own is None else repr(own.tolist())
            raise ResumeError(
                f"{p}: the snapshot's own frame count ({found}) is not the manifest's "
                f"{self.frames_done}"
            )
        return tensors

    def segment_paths(self) -> list[Path]:
        """The committed segment files in frame order."""
        return [self.work / s.name for s in self.segments]


class RunWriteError(InputError):
    """Writing the run's files failed (disk full, read-only folder); the message says what
    was kept and how to continue."""


def _read_json(path: Path, instead: str) -> dict[str, Any]:
    """A JSON object written by an earlier run, or :class:`InputError` saying what to rerun
    ``instead``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
    except (OSError, ValueError) as exc:
        raise InputError(
            f"{path}: unreadable ({exc}); {instead} (discards the earlier run) or use another --out"
        ) from exc
    return data


def _frames_done(prog_path: Path) -> str:
    """`` (N frames done)`` from a partial run's ``progress.json``, or "" if unreadable."""
    try:
        done = int(json.loads(prog_path.read_text(encoding="utf-8"))["frames_done"])
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    return f" ({done} frames done)"


def kept_text(work: Path) -> str:
    """What a failed run leaves to resume, in words."""
    done = _frames_done(work / PROGRESS)
    if not done:
        return "no frames were committed yet; rerun the same command once the cause is fixed"
    return (
        f"the frames committed so far{done} are safe in {work}; fix the cause (free disk "
        "space, make the folder writable) and rerun the same command with --resume"
    )


def open_partial(
    run: Any, out: Path, fp: str, total: int, *, resume: bool, restart: bool
) -> tuple[ResumeState, dict[str, Any] | None]:
    """Decide, under the folder's lock, what this run starts from; returns the resume state
    (``frames_done`` 0 for a fresh start; else ``run`` is restored to it) and, for a resumed
    finished run, its summary."""
    from memix.snapshots import restore_snapshot  # imports torch

    work = out / ".work"
    prog_path = work / PROGRESS
    done_path = out / "run.json"
    if done_path.exists() and not prog_path.exists():
        if resume:
            prev = _read_json(done_path, "rerun with --restart instead of --resume")
            if prev.get("fingerprint") == fp:
                if work.exists():  # left by a crash after run.json was written: not resumable
                    shutil.rmtree(work)
                return ResumeState(work, fp), prev
            raise InputError(
                f"{done_path}: the finished run in {out} used other settings; rerun with "
                "--restart instead of --resume (replaces its outputs) or use another --out"
            )
        if not restart:
            raise InputError(
                f"{out}: holds a finished run; pass --restart to replace its outputs, or use "
                "another --out to keep both"
            )
        print(
            f"{out}: replacing a finished run (--restart; its outputs are kept until this run "
            "completes)",
            file=sys.stderr,
        )
    if resume and prog_path.exists():
        prog = _read_json(prog_path, "rerun with --restart instead of --resume")
        if prog.get("fingerprint") != fp:
            raise InputError(
                f"{prog_path}: the partial run in {out} used other settings; "
                "rerun with --restart instead of --resume (discards it) or use another --out"
            )
        try:
            state = ResumeState.load(work, fp, total)
            run.reset()
            restore_snapshot(run, state.read_snapshot(), work / str(state.snapshot))
        except Exception as exc:
            raise InputError(
                f"{work}: the partial run cannot be resumed ({type(exc).__name__}: {exc}); "
                "rerun with --restart instead of --resume (discards it) or use another --out"
            ) from exc
        state.remove_debris()
        return state, None
    if work.exists():
        if prog_path.exists() and not restart:  # never throw resumable work away unasked
            raise InputError(
                f"{out}: holds a partial run{_frames_done(prog_path)}; pass --resume to "
                "continue it, --restart to discard it and start over, or use another --out"
            )
        if prog_path.exists():
            print(f"{work}: discarding a partial run (--restart)", file=sys.stderr)
        shutil.rmtree(work)  # the folder's manifest says memix made it
    return ResumeState(work, fp), None
