"""Plot a training run's ``log.csv`` / ``val.csv`` to ``curves.png`` (atomic write).

Usage: ``python plot_curves.py RUN_DIR [--mark STEP ...] [--out PNG]`` (``--mark`` draws
vertical lines, e.g. at phase changes or the shipped checkpoint).
"""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path


def _read(path: Path) -> dict[str, list[float]]:
    if not path.exists():
        return {}
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in (rows[0] if rows else {})}


def _smooth(y: list[float], k: int = 10) -> list[float]:
    """Trailing moving average over k logged points (the logged values are single batches)."""
    out, acc = [], []
    for v in y:
        acc.append(v)
        if len(acc) > k:
            acc.pop(0)
        out.append(sum(acc) / len(acc))
    return out


def plot(
    run: Path,
    marks: tuple[int, ...] = (),
    out: Path | None = None,
    val_csv: str = "val.csv",
    val_label: str = "",
) -> Path:
    """Draw ``run``'s curves into ``out`` (default ``run/curves.png``); returns the path.

    ``val_csv`` names the validation file drawn in the third panel, ``val_label`` describes
    its streams in the panel's title (e.g. ``"4 streams × 32 frames"``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, val = _read(run / "log.csv"), _read(run / val_csv)
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    if log:
        s = log["step"]
        for k in ("loss", "self_pts", "world_pts"):
            (line,) = ax[0].plot(s, _smooth(log[k]), label=k)
            ax[0].plot(s, log[k], color=line.get_color(), alpha=0.15)
        ax[0].set_title("training loss (conf-weighted; moving average of 10 logs)")
        for k in ("self_err", "world_err", "pose_t", "pose_q"):
            ax[1].plot(s, _smooth(log[k]), label=k)
        ax[1].set_yscale("log")
        ax[1].set_title("normalised errors / pose terms (moving average)")
    if val:
        s = val["step"]
        ax[2].plot(s, val["abs_rel"], "o-", label="Abs Rel (model)")
        ax[2].plot(s, val["abs_rel_const"], "--", label="Abs Rel (constant depth)")
        ax[2].plot(s, val["ate"], "s-", label="ATE (model)")
        ax[2].plot(s, val["ate_identity"], ":", label="ATE (identity poses)")
        ax[2].set_title(f"held-out validation ({val_label or val_csv})")
    for a in ax:
        for m in marks:
            a.axvline(m, color="grey", ls=":", lw=1)
        a.set_xlabel("step")
        a.grid(alpha=0.3)
        if a.lines:
            a.legend(fontsize=8)
    fig.tight_layout()
    out = out or run / "curves.png"
    tmp = out.with_name(out.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, out)
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--mark", type=int, nargs="*", default=[])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--val-csv", default="val.csv", help="validation file to draw")
    ap.add_argument("--val-label", default="", help="what the validation streams are")
    a = ap.parse_args(sys.argv[1:])
    print(plot(a.run, tuple(a.mark), a.out, a.val_csv, a.val_label))
