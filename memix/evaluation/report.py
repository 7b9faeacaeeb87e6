"""Eval report tables: the paper's layout in markdown, CSV and JSON.

Layout: one table per task (camera pose, video depth, reconstruction); rows are policies in the
order given on the command line, column groups are the horizons N (``--frames``), and each group
holds the task's metrics (pose: ATE / RPE-trans / RPE-rot°; depth: Abs Rel / δ<1.25;
reconstruction: Acc / Comp / NC). The first table per task is the mean over streams (pose and
reconstruction: equal weight per stream, as the official ``calculate_averages``; depth: weighted
by valid pixels, as the official ``result_{align}.json``), followed by one table per stream.

A MeMix variant is any policy named ``<base>_memix`` whose ``<base>`` is also evaluated
(``cut3r_memix`` vs ``cut3r``, ``ttt3r_memix`` vs ``ttt3r``, …): its cells carry the relative
change ``(value − base) / base`` in percent. The best value of each column is in bold.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from typing import Any

from memix.atomic import write_json, write_text

__all__ = ["METRICS", "base_policy", "build_table", "render_markdown", "write_report"]

# task -> [(key, label, higher_is_better)]
METRICS: dict[str, list[tuple[str, str, bool]]] = {
    "pose": [
        ("ate", "ATE↓", False),
        ("rpe_trans", "RPE-t↓", False),
        ("rpe_rot_deg", "RPE-r°↓", False),
    ],
    "depth": [("abs_rel", "AbsRel↓", False), ("delta_1", "δ<1.25↑", True)],
    "recon": [("acc", "Acc↓", False), ("comp", "Comp↓", False), ("nc", "NC↑", True)],
}
TASK_TITLES = {"pose": "Camera pose", "depth": "Video depth", "recon": "3D reconstruction"}
MEAN = "mean"


def _base_task(task: str) -> str:
    """``depth@scale&shift`` → ``depth`` (extra depth alignment modes share depth's metrics)."""
    return task.split("@", 1)[0]


def _task_order(task: str) -> int:
    return list(METRICS).index(_base_task(task))


def _title(task: str) -> str:
    base, _, mode = task.partition("@")
    return TASK_TITLES[base] + (f" ({mode} alignment)" if mode else "")


def base_policy(policy: str, policies: Sequence[str]) -> str | None:
    """The base rule of a MeMix variant (``x_memix`` → ``x``) if it is evaluated too."""
    if policy.endswith("_memix") and policy[: -len("_memix")] in policies:
        return policy[: -len("_memix")]
    return None


def _aggregate(task: str, cells: list[dict[str, Any]]) -> dict[str, float]:
    if _base_task(task) == "depth":
        w = [c.get("valid_pixels", 1) for c in cells]
        total = sum(w)
        return {
            k: sum(wi * c[k] for wi, c in zip(w, cells)) / total
            for k, _, _ in METRICS[_base_task(task)]
        }
    return {k: sum(c[k] for c in cells) / len(cells) for k, _, _ in METRICS[_base_task(task)]}


def build_table(results: list[dict[str, Any]], policies: Sequence[str]) -> dict[str, Any]:
    """Nested table ``{task: {stream|"mean": {N: {policy: {metric: {value, base, rel_change}}}}}}``.

    ``rel_change`` is in percent (None for non-variants); streams whose task was skipped are left
    out (the reason is kept under ``skipped``).
    """
    table: dict[str, Any] = {}
    skipped: dict[str, list[str]] = {}
    seen = dict.fromkeys(t for r in results for t in r["metrics"])  # first-seen order
    tasks = sorted(seen, key=_task_order)  # stable: depth modes keep the --depth-align order
    for task in tasks:
        per: dict[str, dict[int, dict[str, dict[str, float]]]] = {}
        for r in results:
            cell = r["metrics"].get(task)
            if cell is None:
                continue
            if "skipped" in cell:
                skipped.setdefault(task, []).append(f"{r['stream']}: {cell['skipped']}")
                continue
            per.setdefault(r["stream"], {}).setdefault(int(r["frames"]), {})[r["policy"]] = cell
        if not per:
            continue
        streams = sorted(per)
        horizons = sorted({n for s in streams for n in per[s]})
        mean: dict[int, dict[str, dict[str, float]]] = {}
        for n in horizons:
            for p in policies:
                cells = [per[s][n][p] for s in streams if n in per[s] and p in per[s][n]]
                if cells:
                    mean.setdefault(n, {})[p] = _aggregate(task, cells)
        task_table: dict[str, Any] = {}
        for stream, data in [(MEAN, mean)] + [(s, per[s]) for s in streams]:
            block: dict[int, dict[str, Any]] = {}
            for n in horizons:
                row: dict[str, Any] = {}
                for p in policies:
                    if p not in data.get(n, {}):
                        continue
                    base = base_policy(p, policies)
                    entry = {}
                    for key, _, _ in METRICS[_base_task(task)]:
                        v = float(data[n][p][key])
                        bv = float(data[n][base][key]) if base and base in data[n] else None
                        rel = (v - bv) / abs(bv) * 100.0 if bv not in (None, 0.0) else None
                        entry[key] = {"value": v, "base": base, "base_value": bv, "rel_change": rel}
                    row[p] = entry
                block[n] = row
            task_table[stream] = block
        table[task] = task_table
    if skipped:
        table["skipped"] = {t: sorted(set(v)) for t, v in skipped.items()}
    return table


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "nan"
    return f"{v:.4f}" if abs(v) < 100 else f"{v:.1f}"


def _md_block(task: str, block: dict[int, dict[str, Any]], policies: Sequence[str]) -> str:
    metrics = METRICS[_base_task(task)]
    horizons = sorted(block)
    head = ["Policy"] + [f"N={n} {label}" for n in horizons for _, label, _ in metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best: dict[tuple[int, str], float] = {}
    for n in horizons:
        for key, _, higher in metrics:
            vals = [block[n][p][key]["value"] for p in block[n]]
            vals = [v for v in vals if math.isfinite(v)]
            if vals:
                best[(n, key)] = max(vals) if higher else min(vals)
    for p in policies:
        cells = [p]
        for n in horizons:
            for key, _, _ in metrics:
                e = block[n].get(p, {}).get(key)
                if e is None:
                    cells.append("–")
                    continue
                txt = _fmt(e["value"])
                if best.get((n, key)) == e["value"] and len(block[n]) > 1:
                    txt = f"**{txt}**"
                if e["rel_change"] is not None:
                    txt += f" ({e['rel_change']:+.1f}%)"
                cells.append(txt)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def render_markdown(
    table: dict[str, Any], policies: Sequence[str], settings: dict[str, Any], title: str
) -> str:
    """The report as markdown (see module docstring)."""
    out = [f"# {title}", ""]
    s = settings
    model = f"config `{s['config']}`" if s.get("config") else "configuration from the weights"
    if s.get("weights"):
        model += f", weights `{os.path.basename(str(s['weights']))}`"
    out.append(
        f"Backbone `{s['backbone']}` ({model}), stride {s['stride']}, "
        f"depth alignment `{s['scoring']['depth_align']}`; every policy ran every stream under "
        "identical settings. Percentages: relative change of each MeMix variant to its base rule."
    )
    out.append("")
    for task in (t for t in table if t != "skipped"):
        out.append(f"## {_title(task)}")
        out.append("")
        blocks = list(table[task].items())
        if len(blocks) == 2:  # a single stream: its table is the mean
            blocks = blocks[1:]
        for stream, block in blocks:
            out.append(f"**{'Mean over streams' if stream == MEAN else 'Stream ' + stream}**")
            out.append("")
            out.append(_md_block(task, block, policies))
            out.append("")
    for task, reasons in table.get("skipped", {}).items():
        out.append(f"_{_title(task)} skipped for_ " + "; ".join(reasons))
        out.append("")
    return "\n".join(out)


def table_csv(table: dict[str, Any]) -> str:
    """Long-format CSV: task, stream, frames, policy, metric, value, base, base_value,
    rel_change_pct (one row per table cell)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "task",
            "stream",
            "frames",
            "policy",
            "metric",
            "value",
            "base",
            "base_value",
            "rel_change_pct",
        ]
    )
    for task in (t for t in table if t != "skipped"):
        for stream, block in table[task].items():
            for n, row in block.items():
                for p, entry in row.items():
                    for key, e in entry.items():
                        w.writerow(
                            [
                                task,
                                stream,
                                n,
                                p,
                                key,
                                repr(e["value"]),
                                e["base"] or "",
                                "" if e["base_value"] is None else repr(e["base_value"]),
                                "" if e["rel_change"] is None else repr(e["rel_change"]),
                            ]
                        )
    return buf.getvalue()


def write_report(
    out_dir: Any,
    results: list[dict[str, Any]],
    policies: Sequence[str],
    settings: dict[str, Any],
    title: str = "memix evaluation",
) -> dict[str, Any]:
    """Write ``report.md``, ``table.csv`` and ``table.json`` atomically; returns the table."""
    from pathlib import Path

    out = Path(out_dir)
    table = build_table(results, policies)
    write_text(out / "report.md", render_markdown(table, policies, settings, title))
    write_text(out / "table.csv", table_csv(table))
    write_json(
        out / "table.json", {"policies": list(policies), "settings": settings, "table": table}
    )
    return table
