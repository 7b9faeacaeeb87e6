"""The CSV logs of a training run (``log.csv``, ``val.csv``): appended row by row, widened
when a newer ``train.py`` adds a column, and cut back to a checkpoint's step on ``--resume``.
Every rewrite is atomic (a temporary file, then a rename)."""

from __future__ import annotations

import csv
import os
from pathlib import Path


def append_csv(path: Path, fields: list[str], row: dict) -> None:
    """Append ``row`` to the CSV at ``path``, writing the header first if the file is new.

    A file written by an older ``train.py`` (a resumed run) whose header lacks some of
    ``fields`` is first rewritten, atomically, with those columns added (empty in its old
    rows), so every row stays under a header that names its values.
    """
    new = not path.exists()
    header = fields if new else _widen_header(path, fields)
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header, restval="")
        if new:
            w.writeheader()
        w.writerow(row)


def _widen_header(path: Path, fields: list[str]) -> list[str]:
    """The header of the CSV at ``path``, with any of ``fields`` it lacks appended (the file
    rewritten atomically to it if so)."""
    with path.open(newline="") as f:
        old = next(csv.reader(f), [])
    missing = [k for k in fields if k not in old]
    if not missing:
        return old
    header = old + missing
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header, restval="")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)
    return header


def _logged_step(row: dict[str, str | None]) -> int | None:
    """The row's step, or None for a torn row (a missing field or a non-integer step)."""
    if None in row.values() or None in row:
        return None
    try:
        return int(row["step"] or "")
    except ValueError:
        return None


def drop_rows_after(path: Path, step: int) -> None:
    """Atomically drop the rows of the CSV at ``path`` logged after ``step`` (for a resume).

    A run killed between checkpoints has logged steps its checkpoint never reached; the
    resumed run logs them again, so without this they would appear twice. A row torn by
    the kill (no integer step, or missing fields) is dropped too.
    """
    if not path.exists():
        return
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or []
        rows = [r for r in reader if (n := _logged_step(r)) is not None and n <= step]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)
