"""Per-frame profile of memix's CUT3R and of the official code, by part of the model.

Parts (module names are the same in both models, so one mapping serves both):

* encoder: ``patch_embed``, ``enc_blocks``, ``enc_norm``
* ray-map encoder: ``patch_embed_ray_map``, ``enc_blocks_ray_map``, ``enc_norm_ray_map``
  (not run for image frames)
* decoder: ``decoder_embed``, ``dec_blocks`` (image stream), ``dec_blocks_state`` (state
  stream), ``dec_norm``, ``dec_norm_state``
* pose retriever: ``pose_retriever`` (its read and write blocks)
* heads: ``downstream_head``
* rest: the frame's time outside those modules (the streaming loop, masks, the commit)
* memix hooks (ours only): the paired median difference between our model with the preset
  attached and the bare model; ``--variant cut3r`` attaches the ``cut3r`` preset.

Times are process CPU time (all threads of this process), medians over frames 1.. (frame 0
is warm-up), each model stepped in turn on the same frames. FLOPs per part come from
``torch.utils.flop_counter.FlopCounterMode`` on one frame (matmuls, convolutions,
attention); achieved GFLOP/s = FLOPs / CPU time, next to this machine's float32 matmul
throughput at the same thread count and on the same clock (best of 5 runs of a 2048³
``torch.mm``; printed): GFLOP per second of process CPU time, which a loaded machine
inflates far less than wall time.

Usage: ``python benchmarks/profile_cut3r.py --tree DIR [--variant cut3r|ttt3r|ttsa3r]
[--config 224-linear|512-dpt] [--threads N] [--frames N]``; the last line is
``ours_vs_official_cpu: <ratio of the medians of the frame totals>``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import official_tree
from bench_vs_official import CONFIGS, VARIANTS, _parse_size, _views

PARTS = {
    "encoder": ("patch_embed", "enc_blocks", "enc_norm"),
    "ray-map encoder": ("patch_embed_ray_map", "enc_blocks_ray_map", "enc_norm_ray_map"),
    "decoder": ("decoder_embed", "dec_blocks", "dec_blocks_state", "dec_norm", "dec_norm_state"),
    "pose retriever": ("pose_retriever",),
    "heads": ("downstream_head",),
}


def matmul_peak_gflops(threads: int, n: int = 2048, repeats: int = 5) -> float:
    """Best float32 ``torch.mm`` throughput of an n×n×n product, in GFLOP per second of
    process CPU time (the clock the parts are timed with)."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        torch.mm(a, b)
        best = min(best, time.process_time() - t)
    return 2 * n**3 / best / 1e9


def _part_of(name: str) -> str | None:
    top = name.split(".", 1)[0]
    for part, tops in PARTS.items():
        if top in tops:
            return part
    return None


class PartTimer:
    """Accumulates a clock (default: process CPU time) per part through hooks on the parts'
    top modules."""

    def __init__(self, model: torch.nn.Module, clock=time.process_time) -> None:
        self.clock = clock
        self.total: dict[str, float] = defaultdict(float)
        self._handles = []
        for name, mod in model.named_children():
            part = _part_of(name)
            if part is None:
                continue
            # a ModuleList is never called itself: hook its blocks
            for m in mod if isinstance(mod, torch.nn.ModuleList) else (mod,):
                self._handles.append(m.register_forward_pre_hook(self._pre))
                self._handles.append(m.register_forward_hook(self._post(part)))
        # the pose retriever is used through methods, not forward: time its blocks
        pr = model.pose_retriever
        for mod in (*pr.read_blocks, *pr.write_blocks, pr.proj_q):
            self._handles.append(mod.register_forward_pre_hook(self._pre))
            self._handles.append(mod.register_forward_hook(self._post("pose retriever")))
        self._start: list[float] = []

    def _pre(self, *_: object) -> None:
        self._start.append(self.clock())

    def _post(self, part: str):
        def hook(*_: object) -> None:
            self.total[part] += self.clock() - self._start.pop()

        return hook

    def take(self) -> dict[str, float]:
        out, self.total = dict(self.total), defaultdict(float)
        return out

    def remove(self) -> None:
        for h in self._handles:
            h.remove()


def part_flops(step, model: torch.nn.Module) -> dict[str, float]:
    """FLOPs per part (and ``total``) of one call of ``step()``."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        counter = PartTimer(model, clock=fc.get_total_flops)
        step()
        counter.remove()
    out = counter.take()
    out["total"] = float(fc.get_total_flops())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path)
    ap.add_argument("--variant", default=None, choices=sorted(VARIANTS))
    ap.add_argument("--config", default="224-linear")
    ap.add_argument("--size", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.tree is None:
        print(f"profile_cut3r: no --tree given; {official_tree.how_to_get()}", file=sys.stderr)
        return 2
    try:
        official, kind, variant = official_tree.open_tree(args.tree, args.variant)
    except official_tree.OfficialTreeError as e:
        print(f"profile_cut3r: {e}", file=sys.stderr)
        return 2
    peak = matmul_peak_gflops(args.threads)
    print(f"# float32 matmul peak, {args.threads} thread(s): {peak:.1f} GFLOP/s")

    from memix_cut3r.adapter import Cut3rAdapter
    from memix_cut3r.loading import build_model

    import memix

    config, size = CONFIGS.get(args.config, (args.config, None))
    h, w = _parse_size(args.size) if args.size else (size or (224, 224))
    opts = VARIANTS[variant]
    ours = build_model(
        config,
        seed=args.seed,
        pose_query_after_reset=opts["pose_query_after_reset"],
        state_write_rule=opts["state_write_rule"],
    )
    ours.requires_grad_(False)  # inference; the FLOP counter hooks autograd otherwise
    theirs = official_tree.build_official(official, ours.config, ours.state_dict(), kind)
    if kind == "ttt3r":
        theirs.config.model_update_type = variant
    views = _views(args.frames, h, w, args.seed)

    # ours with the preset attached, and a bare twin holding the same tensors, in turn
    from memix_cut3r.model import Cut3rModel

    with torch.device("meta"):
        twin = Cut3rModel(ours.config)
    twin.load_state_dict(ours.state_dict(), strict=True, assign=True)
    twin.eval().requires_grad_(False)
    theirs.requires_grad_(False)
    handle = memix.attach(ours, variant, adapter=Cut3rAdapter(reset_starts_stream=opts["reset"]))
    models = {"ours": ours, "bare": twin}
    states: dict[str, object] = {"ours": None, "bare": None}
    timers = {name: PartTimer(m) for name, m in models.items()}
    rows: dict[str, list[dict[str, float]]] = {"ours": [], "bare": [], "official": []}

    def step(name: str, view: dict) -> None:
        m = models[name]
        if states[name] is None:
            states[name] = m.initial_state(1)
        _, states[name] = m.forward_step(view, states[name])

    with torch.no_grad():
        flops = part_flops(lambda: twin.forward_step(views[0], twin.initial_state(1)), twin)
        for i, view in enumerate(views):
            for name in ("bare", "ours") if i % 2 == 0 else ("ours", "bare"):
                c = time.process_time()
                step(name, view)
                parts = timers[name].take()
                parts["frame"] = time.process_time() - c
                rows[name].append(parts)
        handle.detach()

        otimer = PartTimer(theirs)
        clock = {"t": 0.0}

        def feed():
            for view in views:
                clock["t"] = time.process_time()
                yield view
                parts = otimer.take()
                parts["frame"] = time.process_time() - clock["t"]
                rows["official"].append(parts)

        official_tree.official_stream(theirs, kind, feed())
        otimer.remove()

    def med(name: str, part: str) -> float:
        return statistics.median(r.get(part, 0.0) for r in rows[name][1:])

    print(
        f"# {config}, {variant}, {h}x{w} frames, {args.threads} thread(s), "
        f"median of frames 1..{args.frames - 1}"
    )
    print(
        f"{'part':<16} {'GFLOP':>8} {'ours ms':>9} {'GFLOP/s':>8} {'% peak':>7} "
        f"{'official ms':>12} {'GFLOP/s':>8} {'% peak':>7}"
    )
    for part in (*PARTS, "rest", "memix hooks", "frame"):
        g = flops.get(part, 0.0) / 1e9 if part != "frame" else flops["total"] / 1e9
        if part == "rest":
            o = med("ours", "frame") - sum(med("ours", p) for p in PARTS)
            t = med("official", "frame") - sum(med("official", p) for p in PARTS)
        elif part == "memix hooks":
            o = statistics.median(
                a["frame"] - b["frame"]
                for a, b in zip(rows["ours"][1:], rows["bare"][1:], strict=True)
            )
            t = float("nan")
        else:
            o, t = med("ours", part), med("official", part)

        def rate(sec: float, g: float = g) -> str:
            return (
                f"{g / sec:8.1f} {100 * g / sec / peak:7.1f}" if g and sec > 0 else f"{'':8} {'':7}"
            )

        print(f"{part:<16} {g:8.1f} {1000 * o:9.1f} {rate(o)} {1000 * t:12.1f} {rate(t)}")
    print(f"ours_vs_official_cpu: {med('ours', 'frame') / med('official', 'frame'):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
