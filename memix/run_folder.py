"""Output folders and files that memix owns: the one mechanism every writing command uses.

A **memix run folder** is marked by the manifest ``.memix-run.json`` (``tool: "memix"``, the
memix version, the command that owns it, its inputs and its state). The promises
(docs/guarantees.md):

* memix deletes or replaces files only in a folder that carries this manifest. A folder
  without it that already holds a name the command would write (``.work``, ``points.ply``, …)
  is *foreign* and refused; a missing or empty folder becomes a run folder.
* An output is never an input: an output folder that is, or contains, an input file, and an
  output file that is one of the inputs, are refused before anything is written.
* One writer per folder: :meth:`RunFolder.lock` holds an exclusive ``fcntl.flock`` on the
  folder itself for the whole command; the kernel drops it when the process ends, even on a
  crash or ``kill -9``. A second writer is told which pid holds it.

Light (no torch, no numpy), like :mod:`memix.output_paths`.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import json
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from memix.errors import InputError

__all__ = [
    "MANIFEST",
    "FolderInUseError",
    "RunFolder",
    "check_file_not_input",
    "check_folder_not_input",
    "check_replaceable_file",
    "is_mcap",
    "is_safetensors",
]

MANIFEST = ".memix-run.json"


class FolderInUseError(InputError):
    """Another process holds the folder's lock."""


def glob_escape(name: str) -> str:
    """``name`` with glob metacharacters quoted."""
    import glob

    return glob.escape(name)


def _resolved(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.abspath(os.path.realpath(os.fspath(path))))


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return _resolved(a) == _resolved(b)


def check_folder_not_input(
    out: str | os.PathLike[str], inputs: Mapping[str, str | os.PathLike[str] | None], flag: str
) -> None:
    """Raise :class:`InputError` if the output folder ``out`` is, or contains, one of
    ``inputs`` (``{flag: path}``; None entries and paths that are not files are ignored)."""
    target = _resolved(out)
    for in_flag, path in inputs.items():
        if path is None or not os.fspath(path) or not Path(path).exists():
            continue
        src = _resolved(path)
        if src == target or target in src.parents:
            raise InputError(
                f"{flag} {out}: contains the input {in_flag} {path}; memix would overwrite its "
                "own input; give an output folder outside the inputs"
            )


def check_file_not_input(
    out: str | os.PathLike[str], inputs: Mapping[str, str | os.PathLike[str] | None], flag: str
) -> None:
    """Raise :class:`InputError` if the output file ``out`` is one of ``inputs`` (the same
    file, through any path or link)."""
    for in_flag, path in inputs.items():
        if path is None or not os.fspath(path):
            continue
        if _same_file(Path(out), Path(path)):
            raise InputError(
                f"{flag} {out}: is the input {in_flag} {path}; writing it would replace the "
                "input; give another output file name"
            )


MCAP_MAGIC = b"\x89MCAP"


def is_mcap(head: bytes) -> bool:
    """Whether a file starting with ``head`` is an MCAP file."""
    return head.startswith(MCAP_MAGIC)


def is_safetensors(head: bytes) -> bool:
    """Whether a file starting with ``head`` (≥ 9 bytes) is a safetensors file: an 8-byte
    little-endian header length, then the JSON header's ``{``."""
    size = int.from_bytes(head[:8], "little") if len(head) >= 9 else 0
    return 2 <= size < 1 << 30 and head[8:9] == b"{"


def check_replaceable_file(
    out: str | os.PathLike[str],
    flag: str,
    *,
    is_kind: Callable[[bytes], bool],
    kind: str,
    inputs: Mapping[str, str | os.PathLike[str] | None] | None = None,
) -> None:
    """Refuse an output file whose writing would destroy something that is not this command's
    kind of output: a folder, one of ``inputs``, or an existing non-empty file whose first
    bytes fail ``is_kind`` (``kind`` names it in the message, e.g. "an MCAP file")."""
    p = Path(out)
    if p.is_dir():
        raise InputError(f"{flag} {out}: is a folder; give a file name")
    check_file_not_input(p, inputs or {}, flag)
    if not p.exists() or p.stat().st_size == 0:
        return
    try:
        with open(p, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise InputError(f"{flag} {out}: exists and cannot be read ({exc})") from exc
    if not is_kind(head):
        raise InputError(
            f"{flag} {out}: exists and is not {kind}; memix replaces only its own kind of "
            "file; remove it or give another name"
        )


class RunFolder:
    """One output folder owned by one memix ``command`` (``"run"``, ``"eval"``, …).

    ``outputs`` are the names (files or folders, relative to the folder) the command writes;
    :meth:`claim` refuses a foreign folder holding any of them. Use::

        folder = RunFolder(out, "run", outputs=("run.json", ".work", ...))
        folder.check_inputs({"--stream": stream})     # before any work
        with folder.lock():                            # creates the folder if needed
            folder.claim(inputs)                       # foreign → InputError
            ...
            folder.set_state("complete")
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        command: str,
        outputs: Iterable[str],
        flag: str = "--out",
    ) -> None:
        self.path = Path(path)
        self.command = command
        self.outputs = tuple(outputs)
        self.flag = flag
        self._fd: int | None = None
        self._inputs: dict[str, str] = {}

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    def check_inputs(self, inputs: Mapping[str, str | os.PathLike[str] | None]) -> None:
        """Refuse an output folder that is, or contains, one of ``inputs``."""
        check_folder_not_input(self.path, inputs, self.flag)

    def read_manifest(self) -> dict[str, Any] | None:
        """The manifest, or None if the folder has none. An unreadable one is an
        :class:`InputError` (the folder's owner cannot be told)."""
        p = self.manifest_path
        if not p.exists():
            return None
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
            if not isinstance(data, dict) or data.get("tool") != "memix":
                raise ValueError("not a memix run manifest")
        except (OSError, ValueError) as exc:
            raise InputError(
                f"{p}: unreadable run manifest ({exc}); memix will not write into {self.path}; "
                "remove the folder or give another " + self.flag
            ) from exc
        return data

    def foreign_names(self) -> list[str]:
        """The names of :attr:`outputs` present in a folder without a manifest."""
        if not self.path.is_dir() or self.manifest_path.exists():
            return []
        return sorted(n for n in self.outputs if os.path.lexists(self.path / n))

    def check_owned(self) -> None:
        """Raise :class:`InputError` unless the folder is missing, holds none of this command's
        outputs, or is a run folder of this command (checked before any work; no side effect)."""
        foreign = self.foreign_names()
        if foreign:
            shown = ", ".join(foreign[:4]) + (" …" if len(foreign) > 4 else "")
            raise InputError(
                f"{self.flag} {self.path}: not a memix {self.command} folder (no {MANIFEST}) but "
                f"holds {shown}; memix never overwrites files it did not write; give an empty "
                "or new folder"
            )
        manifest = self.read_manifest()
        if manifest is not None and manifest.get("command") != self.command:
            raise InputError(
                f"{self.flag} {self.path}: is a memix {manifest.get('command')!r} folder, not a "
                f"{self.command!r} one; give another {self.flag}"
            )

    @contextlib.contextmanager
    def lock(self) -> Iterator[RunFolder]:
        """Create the folder if needed and hold its exclusive lock until the block ends.

        Raises :class:`FolderInUseError` ("folder D is in use by pid N") if another process
        holds it. The lock is on the folder itself, so no lock file is left behind."""
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise FolderInUseError(
                f"{self.flag} {self.path}: folder {self.path} is in use by {self._holder()}; "
                "wait for it to finish or give another " + self.flag
            ) from None
        self._fd = fd
        try:
            yield self
        finally:
            self._fd = None
            os.close(fd)  # releases the lock

    def _holder(self) -> str:
        with contextlib.suppress(InputError):
            m = self.read_manifest()
            if m and isinstance(m.get("pid"), int):
                return f"pid {m['pid']} (memix {m.get('command')})"
        return "another process"

    def claim(self, inputs: Mapping[str, Any] | None = None, state: str = "running") -> None:
        """Check ownership (:meth:`check_owned`) and write the manifest naming this process;
        call it while holding :meth:`lock`."""
        self.check_owned()
        self._remove_stale_temps(own=self.manifest_path.exists())
        self._inputs = {k: str(v) for k, v in (inputs or {}).items() if v is not None}
        self.set_state(state)

    def _remove_stale_temps(self, own: bool) -> None:
        """Remove the temporary files (``.<name>.<random>.tmp``, :mod:`memix.atomic`) that a
        killed process left for the manifest and, in a folder that is ``own``, the outputs."""
        for name in (*(self.outputs if own else ()), MANIFEST):
            for p in self.path.glob(f".{glob_escape(name)}.*.tmp"):
                with contextlib.suppress(OSError):
                    p.unlink()

    def set_state(self, state: str, **extra: Any) -> None:
        """Rewrite the manifest (atomically) with ``state`` (``running``, ``partial``,
        ``complete``, ``failed``) and ``extra`` fields."""
        from memix import __version__
        from memix.atomic import write_json

        write_json(
            self.manifest_path,
            {
                "tool": "memix",
                "version": __version__,
                "command": self.command,
                "inputs": self._inputs,
                "state": state,
                "pid": os.getpid(),
                "updated": datetime.datetime.now(datetime.timezone.utc).isoformat(
                    timespec="seconds"
                ),
                **extra,
            },
        )

    def remove_if_only_manifest(self) -> None:
        """Remove the manifest and the folder when nothing else is left (a refused or failed
        command that created the folder leaves no trace)."""
        with contextlib.suppress(OSError):
            if {p.name for p in self.path.iterdir()} <= {MANIFEST}:
                self.manifest_path.unlink(missing_ok=True)
                self.path.rmdir()
