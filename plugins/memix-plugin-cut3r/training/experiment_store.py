"""Where ``run_experiment.py`` keeps its results: resumable partial files and merges.

A long-stream run is hours of single-thread work on a CPU, split into units: one (stream
length, scene seed) pair run with every policy. After each unit the whole run so far is
written, atomically, to ``results.partial.json`` beside the final ``results.json``; a
rerun with the same settings skips the units already there, so a killed run loses at most
the unit in progress. Settings are the run's identity: the weights file's SHA-256 (not its
path, which may move), the policies and the lengths. A partial file of other settings is
refused, naming what differs, unless the caller discards it.

Runs over disjoint seed sets with the same settings (e.g. one per CPU core) merge into
the run over their union, bit for bit the same as one run over all of them, except the
``fps`` measurements.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

PARTIAL = "results.partial.json"
FINAL = "results.json"


class StoreError(ValueError):
    """A results file that cannot be resumed or merged, with the reason and the file."""


def weights_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of the weights file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def settings(weights_path: str, policies: list[str], lengths: list[int]) -> dict[str, Any]:
    """The identity of a run: what must match for units to be resumed or merged."""
    return {
        "weights_sha256": weights_sha256(weights_path),
        "policies": list(policies),
        "lengths": [int(n) for n in lengths],
    }


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` atomically (a temporary file, then a rename)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise StoreError(f"{path}: not a readable results file ({exc})") from None
    if not isinstance(data, dict) or not {"results", "curves", "settings"} <= set(data):
        raise StoreError(
            f"{path}: not a run_experiment.py results file with settings (keys "
            f"'results', 'curves', 'settings'); older files cannot be resumed or merged"
        )
    return data


def _differences(a: dict, b: dict) -> list[str]:
    return [
        f"{k}: {a.get(k)!r} vs {b.get(k)!r}"
        for k in sorted(set(a) | set(b))
        if a.get(k) != b.get(k)
    ]


def load_partial(out_dir: Path, want: dict, discard: bool) -> dict:
    """The partial run in ``out_dir`` to continue (empty if none, or if ``discard``).

    Raises :class:`StoreError` for a partial file of other settings, naming the differences.
    """
    path = out_dir / PARTIAL
    empty = {"settings": want, "results": [], "curves": {}, "units": []}
    if discard or not path.exists():
        return empty
    data = _read(path)
    if differ := _differences(data["settings"], want):
        raise StoreError(
            f"{path} holds a run with other settings ({'; '.join(differ)}); rerun with "
            "--restart to discard it, or use another --out"
        )
    data.setdefault("units", [])
    return data


def unit_done(data: dict, frames: int, seed: int) -> bool:
    return [frames, seed] in data["units"]


def add_unit(out_dir: Path, data: dict, frames: int, seed: int, rows: list, curves: dict) -> None:
    """Record one finished unit in ``data`` and write the partial file."""
    data["results"].extend(rows)
    data["curves"].update(curves)
    data["units"].append([frames, seed])
    write_json(out_dir / PARTIAL, data)


def finish(out_dir: Path, data: dict, seeds: list[int]) -> dict:
    """Write ``results.json`` (units in length, then seed order) and drop the partial file."""
    final = _ordered(data, seeds)
    write_json(out_dir / FINAL, final)
    (out_dir / PARTIAL).unlink(missing_ok=True)
    return final


def _ordered(data: dict, seeds: list[int]) -> dict:
    st = data["settings"]
    pol_rank = {p: i for i, p in enumerate(st["policies"])}
    len_rank = {n: i for i, n in enumerate(st["lengths"])}
    seed_rank = {s: i for i, s in enumerate(seeds)}
    rows = sorted(
        data["results"],
        key=lambda r: (len_rank[r["frames"]], seed_rank[r["seed"]], pol_rank[r["policy"]]),
    )
    return {
        "settings": st,
        "results": rows,
        "curves": dict(sorted(data["curves"].items())),
        "policies": list(st["policies"]),
        "lengths": list(st["lengths"]),
        "seeds": list(seeds),
    }


def merge(dirs: list[Path]) -> dict:
    """The run over the union of the finished runs in ``dirs`` (their ``results.json``).

    Raises :class:`StoreError` when their settings differ or a seed appears twice.
    """
    if not dirs:
        raise StoreError("--merge needs at least one folder holding a results.json")
    runs = [(d / FINAL, _read(d / FINAL)) for d in dirs]
    first_path, first = runs[0]
    seeds: list[int] = []
    merged = {"settings": first["settings"], "results": [], "curves": {}}
    for path, data in runs:
        if differ := _differences(data["settings"], first["settings"]):
            raise StoreError(f"{path} and {first_path} differ: {'; '.join(differ)}")
        if twice := sorted(set(seeds) & set(data["seeds"])):
            raise StoreError(f"{path}: seeds {twice} are already in another merged run")
        seeds += data["seeds"]
        merged["results"] += data["results"]
        merged["curves"].update(data["curves"])
    return _ordered(merged, sorted(seeds))
