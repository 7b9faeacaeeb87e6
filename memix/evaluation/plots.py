"""Eval report plots (matplotlib `Figure` objects, no pyplot and no global backend switch;
written atomically as PNG).

* ``ate_vs_frames.png``: ATE (mean over streams) against the number of frames N, per policy.
* ``trajectories.png``: top-down (x–z plane of the world = first camera; y points down) GT and
  each policy's Sim(3)-aligned trajectory at the largest N, one panel per stream.
* ``depth_vs_horizon.png``: left, Abs Rel (mean over streams) against N; right, per-frame Abs Rel
  along the stream at the largest N (under that run's sequence alignment), first stream.
* ``write_counts.png``: per-token write-count histogram and sorted write counts at the largest N
  (paper Fig. A1; :func:`memix.diagnostics_io.plot_write_counts`), first stream.

MeMix variants are drawn dashed in their base rule's colour.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from memix.atomic import atomic_path
from memix.evaluation.report import base_policy

__all__ = ["write_plots"]


def _style(policies: Sequence[str]) -> dict[str, dict[str, Any]]:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    bases = [p for p in policies if base_policy(p, policies) is None]
    styles: dict[str, dict[str, Any]] = {}
    for i, p in enumerate(bases):
        styles[p] = {"color": cmap(i % 10), "linestyle": "-"}
    for p in policies:
        b = base_policy(p, policies)
        if b is not None:
            styles[p] = {"color": styles[b]["color"], "linestyle": "--"}
    return styles


def _save(fig: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")


def _subplots(*args: Any, figsize: tuple[float, float], **kw: Any) -> tuple[Any, Any]:
    """``(fig, axes)`` like ``pyplot.subplots``, on a ``matplotlib.figure.Figure`` (rendered by
    the Agg canvas on save; the global backend is never switched)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kw)


def _by(results: list[dict[str, Any]], task: str) -> dict[tuple[str, str, int], dict[str, Any]]:
    out = {}
    for r in results:
        cell = r["metrics"].get(task)
        if cell is not None and "skipped" not in cell:
            out[(r["stream"], r["policy"], int(r["frames"]))] = cell
    return out


def _metric_vs_frames(ax: Any, data: dict, policies: Sequence[str], key: str, styles: dict) -> None:
    streams = sorted({s for s, _, _ in data})
    for p in policies:
        ns = sorted({n for s, q, n in data if q == p})
        ys = [np.mean([data[(s, p, n)][key] for s in streams if (s, p, n) in data]) for n in ns]
        if ns:
            ax.plot(ns, ys, marker="o", label=p, **styles[p])
    ax.grid(alpha=0.3)


def write_plots(
    out_dir: str | Path, results: list[dict[str, Any]], policies: Sequence[str]
) -> list[Path]:
    """Write every plot whose data is present; returns the paths written."""
    out = Path(out_dir)
    styles = _style(policies)
    written: list[Path] = []
    pose = _by(results, "pose")
    if pose:
        fig, ax = _subplots(figsize=(6, 4))
        _metric_vs_frames(ax, pose, policies, "ate", styles)
        ax.set_xlabel("number of frames N")
        ax.set_ylabel("ATE (m, Sim(3)-aligned)")
        ax.set_title("ATE vs sequence length")
        ax.legend(fontsize=8)
        _save(fig, out / "ate_vs_frames.png")
        written.append(out / "ate_vs_frames.png")

        streams = sorted({s for s, _, _ in pose})
        fig, axes = _subplots(1, len(streams), figsize=(5 * len(streams), 4.5), squeeze=False)
        for ax, s in zip(axes[0], streams):
            n_max = max(n for q, _, n in pose if q == s)
            gt_drawn = False
            for p in policies:
                cell = pose.get((s, p, n_max))
                if cell is None:
                    continue
                if not gt_drawn:
                    g = np.asarray(cell["positions_gt"])
                    ax.plot(g[:, 0], g[:, 2], color="black", lw=2.2, label="ground truth")
                    ax.plot(g[0, 0], g[0, 2], "ko", ms=5)
                    gt_drawn = True
                e = np.asarray(cell["positions_pred"])
                ax.plot(e[:, 0], e[:, 2], lw=1.3, label=f"{p} (ATE {cell['ate']:.3f})", **styles[p])
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("z (m)")
            ax.set_title(f"{s}: top-down, N={n_max}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        _save(fig, out / "trajectories.png")
        written.append(out / "trajectories.png")
    depth = _by(results, "depth")
    if depth:
        fig, (ax1, ax2) = _subplots(1, 2, figsize=(11, 4))
        _metric_vs_frames(ax1, depth, policies, "abs_rel", styles)
        ax1.set_xlabel("number of frames N")
        ax1.set_ylabel("Abs Rel (mean over streams)")
        ax1.set_title("Depth error vs horizon")
        ax1.legend(fontsize=8)
        s0 = sorted({s for s, _, _ in depth})[0]
        n_max = max(n for s, _, n in depth if s == s0)
        for p in policies:
            cell = depth.get((s0, p, n_max))
            if cell is None:
                continue
            y = np.asarray(cell["per_frame_abs_rel"], dtype=float)
            ax2.plot(np.arange(1, len(y) + 1), y, lw=1.2, label=p, **styles[p])
        ax2.set_xlabel("frame index")
        ax2.set_ylabel("per-frame Abs Rel")
        ax2.set_title(f"{s0}, N={n_max}")
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8)
        _save(fig, out / "depth_vs_horizon.png")
        written.append(out / "depth_vs_horizon.png")
    counts = [r for r in results if r.get("write_counts")]
    if counts:
        from memix.diagnostics_io import plot_write_counts

        s0 = sorted({r["stream"] for r in counts})[0]
        runs = {}
        for p in policies:
            rs = [r for r in counts if r["stream"] == s0 and r["policy"] == p]
            if rs:
                r = max(rs, key=lambda x: int(x["frames"]))
                runs[f"{p} (N={int(r['frames'])})"] = np.asarray(r["write_counts"])
        plot_write_counts(runs, out / "write_counts.png", title=f"Per-token write counts ({s0})")
        written.append(out / "write_counts.png")
    return written
