"""The long-stream experiment of docs/experiments.md, reproducible by one command::

    python plugins/memix-plugin-cut3r/training/run_experiment.py --out docs/experiments

Held-out ``memix stream synth`` scenes (seeds fixed below, all < 10 000, never used in
training) at 50, 200 and 500 frames, each run with every policy and the shipped weights
(default) or ``--weights``. Per run: ATE, RPE (Sim(3), evo definitions), Abs Rel and
δ<1.25 (one L1 scale per sequence, CUT3R's ``--align scale``), fps.
``ttt3r_memix_no_update`` (k = 0: the state is never written) is a control: it shows how
much the network's outputs depend on its recurrent state at all. Writes ``results.json``,
``results.md`` (mean over scenes per length, and the MeMix − base change),
``ate_vs_length.png``, ``absrel_vs_length.png`` and ``per_frame_500.png`` (per-frame depth
error and position error on the 500-frame streams).

Each (length, seed) unit is saved when done (``results.partial.json``), so rerunning the
same command continues a killed run; ``--restart`` discards it. Runs over disjoint
``--seeds`` (one per core) combine with ``--merge DIR …`` (experiment_store.py).

The scene seeds and lengths were fixed before any result was seen; nothing is tuned on them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import experiment_store as store
import numpy as np

SEEDS = (101, 202, 303)
LENGTHS = (50, 200, 500)
POLICIES = (
    "cut3r",
    "cut3r_memix",
    "ttt3r",
    "ttt3r_memix",
    "ttsa3r",
    "ttsa3r_memix",
    "ttt3r_memix_no_update",  # control: the state is never written (k = 0)
)
PAIRS = (("cut3r", "cut3r_memix"), ("ttt3r", "ttt3r_memix"), ("ttsa3r", "ttsa3r_memix"))
METRICS = ("ate", "rpe_trans", "rpe_rot_deg", "abs_rel", "delta_1", "fps")


def _per_frame(out, stream) -> tuple[list[float], list[float]]:
    """Per-frame Abs Rel (one scale per sequence, the demo's ``DEPTH_ALIGN``) and position
    error (one Sim(3) per sequence)."""
    from memix.metrics import align_depth, align_trajectory

    from memix_cut3r.demo import DEPTH_ALIGN

    s, _ = align_depth(out.depth, stream.depth, DEPTH_ALIGN)
    ar = (np.abs(s * out.depth - stream.depth) / stream.depth).reshape(len(out.depth), -1)
    aligned, _ = align_trajectory(out.poses, stream.poses)
    pe = np.linalg.norm(aligned[:, :3, 3] - stream.poses[:, :3, 3], axis=1)
    return ar.mean(1).tolist(), pe.tolist()


def _weights_path(weights: str | None) -> str:
    """The file ``weights`` names (a path or a shipped name; None: the shipped default)."""
    from memix_cut3r.named_weights import resolve_weights, shipped_weights

    return resolve_weights(weights) or str(shipped_weights())


def run(
    out_dir: Path,
    weights: str | None,
    policies,
    lengths,
    seeds,
    threads: int,
    restart: bool = False,
) -> dict:
    """Run every (length, seed) unit not already in ``out_dir``'s partial file (each unit
    written there when done: experiment_store.py), then write ``results.json``."""
    import torch

    from memix_cut3r.demo import baselines, held_out_stream, load_model, run_policy, score

    path = _weights_path(weights)
    if not os.path.isfile(path):
        raise SystemExit(f"--weights: no file at {path}")
    out_dir.mkdir(parents=True, exist_ok=True)
    data = store.load_partial(out_dir, store.settings(path, policies, lengths), restart)
    todo = [(n, s) for n in lengths for s in seeds if not store.unit_done(data, n, s)]
    if len(todo) < len(lengths) * len(seeds):
        done = len(lengths) * len(seeds) - len(todo)
        print(f"resuming {out_dir / store.PARTIAL}: {done} of {done + len(todo)} units done")
    torch.set_num_threads(threads)
    adapter, model = load_model(path)
    for unit, (n, seed) in enumerate(todo, 1):
        stream = held_out_stream(n, seed)
        base = baselines(stream)
        rows, curves = [], {}
        for pol in policies:
            t0 = time.time()
            o = run_policy(adapter, model, pol, stream.rgb)
            r = score(o, stream)
            rows.append({"frames": n, "seed": seed, "policy": pol, **r, **base})
            if n == max(lengths):
                curves[f"{pol}/{seed}"] = list(_per_frame(o, stream))  # as JSON reads it
            print(
                f"[{unit}/{len(todo)}] {n:4d} frames seed {seed} {pol:13s} ATE {r['ate']:.4f} "
                f"AbsRel {r['abs_rel']:.4f} ({time.time() - t0:.0f}s)",
                flush=True,
            )
        store.add_unit(out_dir, data, n, seed, rows, curves)
    return store.finish(out_dir, data, list(seeds))


def summarise(data: dict) -> str:
    """Markdown: mean over seeds per (length, policy), then MeMix − base deltas."""
    res, pols = data["results"], data["policies"]
    lines = [
        "| frames | policy | ATE (m) | RPE trans (m) | RPE rot (°) | Abs Rel | δ<1.25 | fps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    mean = {}
    for n in data["lengths"]:
        for p in pols:
            rows = [r for r in res if r["frames"] == n and r["policy"] == p]
            m = {k: float(np.mean([r[k] for r in rows])) for k in METRICS}
            mean[(n, p)] = m
            lines.append(
                f"| {n} | {p} | {m['ate']:.4f} | {m['rpe_trans']:.4f} | "
                f"{m['rpe_rot_deg']:.3f} | {m['abs_rel']:.4f} | {m['delta_1']:.4f} | "
                f"{m['fps']:.1f} |"
            )
        b = [r for r in res if r["frames"] == n and r["policy"] == pols[0]]
        lines.append(
            f"| {n} | *identity pose / constant depth* | "
            f"{np.mean([r['ate_identity_poses'] for r in b]):.4f} | – | – | "
            f"{np.mean([r['abs_rel_constant_depth'] for r in b]):.4f} | – | – |"
        )
    lines += [
        "",
        "MeMix variant vs its base rule (mean over scenes; negative = MeMix lower; "
        "wins = scenes where MeMix is lower):",
        "",
        "| frames | pair | ΔATE (m) | ATE wins | ΔAbs Rel | Abs Rel wins |",
        "|---|---|---|---|---|---|",
    ]
    for n in data["lengths"]:
        for base, mx in PAIRS:
            if base not in pols or mx not in pols:
                continue
            d_ate = mean[(n, mx)]["ate"] - mean[(n, base)]["ate"]
            d_ar = mean[(n, mx)]["abs_rel"] - mean[(n, base)]["abs_rel"]
            w_ate = w_ar = 0
            for s in data["seeds"]:
                rb = next(r for r in res if (r["frames"], r["seed"], r["policy"]) == (n, s, base))
                rm = next(r for r in res if (r["frames"], r["seed"], r["policy"]) == (n, s, mx))
                w_ate += rm["ate"] < rb["ate"]
                w_ar += rm["abs_rel"] < rb["abs_rel"]
            k = len(data["seeds"])
            lines.append(
                f"| {n} | {mx} vs {base} | {d_ate:+.4f} | {w_ate}/{k} | {d_ar:+.4f} | {w_ar}/{k} |"
            )
    return "\n".join(lines)


def plot(data: dict, out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res, pols, lengths = data["results"], data["policies"], data["lengths"]
    for key, fname, title in (
        ("ate", "ate_vs_length.png", "ATE (m, Sim(3))"),
        ("abs_rel", "absrel_vs_length.png", "depth Abs Rel (per-sequence L1 scale)"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        for p in pols:
            ys = [
                np.mean([r[key] for r in res if r["frames"] == n and r["policy"] == p])
                for n in lengths
            ]
            ax.plot(lengths, ys, "o-" if "memix" in p else "s--", label=p)
        ax.set(xlabel="stream length (frames)", title=f"{title}, mean over scenes", xscale="log")
        ax.set_xticks(lengths, [str(n) for n in lengths])
        ax.set_xticks([], minor=True)  # a log axis would also label 60, 300, 400
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=100)
        plt.close(fig)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    for p in pols:
        ar = np.mean([data["curves"][f"{p}/{s}"][0] for s in data["seeds"]], axis=0)
        pe = np.mean([data["curves"][f"{p}/{s}"][1] for s in data["seeds"]], axis=0)
        style = "-" if "memix" in p else "--"
        ax[0].plot(ar, style, label=p)
        ax[1].plot(pe, style, label=p)
    ax[0].set(title=f"{max(lengths)} frames: per-frame Abs Rel (mean over scenes)", xlabel="frame")
    ax[1].set(title=f"{max(lengths)} frames: camera position error (m)", xlabel="frame")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / f"per_frame_{max(lengths)}.png", dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--weights", default=None, help="default: the shipped weights")
    ap.add_argument("--policies", nargs="+", default=list(POLICIES))
    ap.add_argument("--lengths", nargs="+", type=int, default=list(LENGTHS))
    ap.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--replot", action="store_true", help="only re-read results.json and plot")
    ap.add_argument(
        "--restart",
        action="store_true",
        help=f"discard a partial run in --out ({store.PARTIAL}) instead of continuing it",
    )
    ap.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        metavar="DIR",
        help="write into --out the union of finished runs over disjoint seeds (each DIR's "
        "results.json, same weights, policies and lengths), then summarise and plot",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / store.FINAL
    try:
        if args.replot:
            data = json.loads(path.read_text())
        elif args.merge:
            data = store.merge(args.merge)
            store.write_json(path, data)
        else:
            data = run(
                args.out,
                args.weights,
                args.policies,
                args.lengths,
                args.seeds,
                args.threads,
                args.restart,
            )
    except store.StoreError as exc:
        print(f"run_experiment: {exc}", file=sys.stderr)
        return 2
    md = summarise(data)
    (args.out / "results.md").write_text(md + "\n")
    plot(data, args.out)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
