"""Re-score a run's kept checkpoints on a wider validation set, for checkpoint choice.

Usage::

    python plugins/memix-plugin-cut3r/training/revalidate.py RUN_DIR [RUN_DIR ...] \
        [--streams 16] [--frames 32] [--min-step 0] [--name val16.csv]

For every ``RUN_DIR/weights_stepN.safetensors`` (``train.py --keep-val-weights``) with
N ≥ ``--min-step``, runs :func:`validation.validate` on the first ``--streams`` validation
streams (seeds 9000, 9001, …; never a training or test seed) and appends a row to
``RUN_DIR/NAME`` in ``val.csv``'s format, so ``select_weights.py --val-csv NAME`` can choose
on it. Resumable: steps already in ``NAME`` are skipped. Rows are appended one by one
(each row is flushed before the next checkpoint starts), so an interrupted run loses at
most the checkpoint in progress.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch
from model_io import load_weights
from run_log import append_csv
from validation import VAL_FIELDS, val_streams, validate

_STEP_FILE = re.compile(r"weights_step(\d+)\.safetensors$")


def kept_steps(run: Path, min_step: int) -> list[int]:
    """Steps N ≥ ``min_step`` with a ``weights_stepN.safetensors`` in ``run``, ascending."""
    if not run.is_dir():
        raise SystemExit(f"{run}: not a run directory")
    steps = sorted(
        int(m.group(1)) for p in run.iterdir() if (m := _STEP_FILE.match(p.name)) is not None
    )
    steps = [s for s in steps if s >= min_step]
    if not steps:
        raise SystemExit(
            f"{run}: no weights_stepN.safetensors with N >= {min_step}; "
            "train with --keep-val-weights"
        )
    return steps


def done_steps(path: Path) -> set[int]:
    """Steps already scored in ``path`` (empty if it does not exist)."""
    if not path.is_file():
        return set()
    with path.open() as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != VAL_FIELDS:
            raise SystemExit(f"{path}: columns {reader.fieldnames}, expected {VAL_FIELDS}")
        return {int(row["step"]) for row in reader}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--streams", type=int, default=16, help="validation streams (seeds 9000…)")
    ap.add_argument("--frames", type=int, default=32, help="frames per validation stream")
    ap.add_argument("--min-step", type=int, default=0, help="skip checkpoints before this step")
    ap.add_argument("--name", default=None, help="output file in each run (default valN.csv)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", choices=["synth", "rooms"], default="synth")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    name = a.name or f"val{a.streams}.csv"
    try:
        streams = val_streams(a.data, a.streams, a.frames)
    except ValueError as exc:
        raise SystemExit(f"--streams: {exc}") from None
    todo = []
    for run in a.runs:
        have = done_steps(run / name)
        todo += [(run, s) for s in kept_steps(run, a.min_step) if s not in have]
    print(f"{len(todo)} checkpoints; {a.streams} streams × {a.frames} frames each", flush=True)
    t0 = time.time()
    for i, (run, step) in enumerate(todo, 1):
        model, _ = load_weights(run / f"weights_step{step}.safetensors")
        v = validate(model, streams)
        append_csv(run / name, VAL_FIELDS, {"step": step, **v})
        eta = (time.time() - t0) / i * (len(todo) - i)
        print(
            f"[{i}/{len(todo)}] {run.name} step {step}: depth ratio "
            f"{v['abs_rel'] / v['abs_rel_const']:.3f}, ATE ratio "
            f"{v['ate'] / v['ate_identity']:.3f} (eta {eta:.0f} s)",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
