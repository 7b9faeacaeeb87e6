"""Choose a run's checkpoint on validation, by a rule fixed before looking at test numbers.

Usage::

    python plugins/memix-plugin-cut3r/training/select_weights.py RUN_DIR [RUN_DIR ...] \
        [--val-csv val.csv] [--rule sum|worse] [--copy OUT.safetensors]

Reads each ``RUN_DIR/val.csv`` (written by ``train.py``; run it with ``--val-frames 32
--keep-val-weights`` so every validated step also has ``weights_stepN.safetensors``), or
the file named by ``--val-csv`` in the same format (``revalidate.py`` writes one on a wider
validation set). Scores each validated step by two ratios on the validation streams
(seeds 9000, 9001, …, never the test seeds): Abs Rel / constant-depth Abs Rel and
ATE / identity-pose ATE; both trivial baselines score 1 on each. Lower is better.

``--rule sum`` (the default, and the rule of every choice up to docs/experiments.md §2.9)
ranks by the sum of the two ratios. ``--rule worse`` ranks by the larger of the two,
which matches issue #6's bars (each ratio at most 0.5 on its own): it keeps the step
furthest inside both; a tie goes to the smaller sum. Prints the table (Markdown), then
the chosen run and step as its last line, and with ``--copy`` copies that step's
weights. Remaining ties go to the run listed first, then to the earlier step.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Scored:
    run: Path
    step: int
    depth_ratio: float
    ate_ratio: float

    @property
    def total(self) -> float:
        return self.depth_ratio + self.ate_ratio

    @property
    def worse(self) -> float:
        return max(self.depth_ratio, self.ate_ratio)


def rank_key(rule: str) -> Callable[[Scored], tuple[float, ...]]:
    """Sort key of a rule: lower is better; ``rule`` is ``"sum"`` or ``"worse"``."""
    if rule == "sum":
        return lambda s: (s.total,)
    if rule == "worse":
        return lambda s: (s.worse, s.total)
    raise ValueError(f"rule must be 'sum' or 'worse', got {rule!r}")


def read_scores(run: Path, val_csv: str = "val.csv") -> list[Scored]:
    """One :class:`Scored` per row of ``run/val_csv`` whose weights file exists."""
    path = run / val_csv
    if not path.is_file():
        raise SystemExit(
            f"{path}: no validation log (train.py writes val.csv every --val-every; "
            "revalidate.py writes valN.csv)"
        )
    out = []
    with path.open() as f:
        for row in csv.DictReader(f):
            step = int(row["step"])
            if not (run / f"weights_step{step}.safetensors").is_file():
                continue
            out.append(
                Scored(
                    run,
                    step,
                    float(row["abs_rel"]) / float(row["abs_rel_const"]),
                    float(row["ate"]) / float(row["ate_identity"]),
                )
            )
    if not out:
        raise SystemExit(
            f"{run}: no validated step has weights_stepN.safetensors; train with --keep-val-weights"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--copy", type=Path, default=None, help="copy the chosen weights here")
    ap.add_argument("--val-csv", default="val.csv", help="validation file in each run")
    ap.add_argument(
        "--rule",
        choices=("sum", "worse"),
        default="sum",
        help="rank by the sum of the two ratios (default) or by the larger of them",
    )
    a = ap.parse_args(argv)
    scores = [s for run in a.runs for s in read_scores(run, a.val_csv)]
    key = rank_key(a.rule)
    best = min(scores, key=lambda s: (*key(s), a.runs.index(s.run), s.step))
    print("| run | step | Abs Rel / constant | ATE / identity | sum | worse |")
    print("|---|---|---|---|---|---|")
    for s in scores:
        mark = "**" if s is best else ""  # bold the chosen row's ranking column
        ms, mw = (mark, "") if a.rule == "sum" else ("", mark)
        print(
            f"| {s.run.name} | {s.step} | {s.depth_ratio:.3f} | {s.ate_ratio:.3f} | "
            f"{ms}{s.total:.3f}{ms} | {mw}{s.worse:.3f}{mw} |"
        )
    if a.copy is not None:
        tmp = a.copy.with_name(a.copy.name + ".tmp")
        shutil.copyfile(best.run / f"weights_step{best.step}.safetensors", tmp)
        tmp.replace(a.copy)
    print(f"chosen: {best.run.name} step {best.step}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
