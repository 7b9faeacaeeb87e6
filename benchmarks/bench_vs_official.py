"""Per-frame latency and peak memory of memix's CUT3R against the official code, side by side.

Both models hold **one** set of seeded random weights (the state dict of our model, built
with ``memix_cut3r.loading.random_init_``, loaded into the official ``ARCroco3DStereo`` with
``assign=True``: the very same tensors), get the same frames (smooth random colour fields,
``memix_cut3r.testing.make_views``) and run in one process, **interleaved frame by frame**:
the official streaming entry point (CUT3R/TTSA3R ``forward_recurrent``, TTT3R
``forward_recurrent_lighter``, unmodified) pulls its views from a generator, and between two
views the generator runs our frame: on even frames ours first, on odd frames the official
first. Ours is the plugin's ``Cut3rModel.forward_step`` with the memix preset ``--variant``
attached through the CUT3R hook file (so the hooks' cost is included).

Checks: every output of every frame agrees with the official one within the oracle
tolerance (p99.9 of |a − x| / (|x| + mean |x|) ≤ 5e-3); a mismatch exits with status 1.

Reported per frame (frame 0 is warm-up and excluded): median wall time, the **median of
per-frame ratios** ours/official (paired: load drifts of a shared machine cancel), and the
frame memory. Memory is measured after the timing, each model **alone** for
``--memory-frames`` frames (ours first, then the official loop, both keeping their outputs as
the official loop does): the median over frames 1.. of the frame's peak RSS (``VmHWM`` reset
before the frame) above the RSS before that model's first frame, so the shared weights are
excluded and whatever a loop still holds from its previous frame is counted. (Measured
interleaved, the official frame would be credited with its loop freeing the previous frame's
decoder outputs mid-frame: 29 MiB at 512×384.) The last line is
``ours_vs_official: <ratio>``.

Usage: ``python benchmarks/bench_vs_official.py --tree DIR [--variant cut3r|ttt3r|ttsa3r]
[--config 224-linear|512-dpt|NAME] [--threads N] [--frames N] [--size HxW]``
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import official_tree

CONFIGS = {"224-linear": ("cut3r-224-linear", (224, 224)), "512-dpt": ("cut3r-512-dpt", (384, 512))}
RTOL = 5e-3
# what our model must do to follow each official streaming path (memix_cut3r.oracle.tree_behaviour)
VARIANTS = {
    "cut3r": dict(pose_query_after_reset="retriever", state_write_rule="masked", reset=True),
    "ttt3r": dict(pose_query_after_reset="pose_token", state_write_rule="masked", reset=True),
    "ttsa3r": dict(pose_query_after_reset="retriever", state_write_rule="ttsa3r", reset=True),
}


def _parse_size(text: str) -> tuple[int, int]:
    h, _, w = text.lower().partition("x")
    return int(h), int(w or h)


def _views(n: int, h: int, w: int, seed: int) -> list[dict]:
    from memix_cut3r.testing import make_views

    views = make_views(n, h, w, seed=seed)
    for v in views:  # the official loop reads these keys; the NaN ray map is never used
        v["ray_map"] = torch.full((1, h, w, 6), float("nan"))
        v["true_shape"] = torch.tensor([[h, w]])
    return views


@contextlib.contextmanager
def _peak_above(base_kb: int, into: list[float], enabled: bool):
    """Append to ``into`` the peak RSS (MiB) of the ``with`` body above ``base_kb``."""
    from memix.evaluation.procmem import reset_peak_rss, status_kb

    reset_peak_rss()
    yield
    into.append((status_kb("VmHWM") - base_kb) / 1024 if enabled else float("nan"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path, help="upstream source tree (CUT3R, TTT3R or TTSA3R)")
    ap.add_argument("--variant", default=None, choices=sorted(VARIANTS), help="default: the tree's")
    ap.add_argument("--config", default="224-linear", help="224-linear, 512-dpt or a config name")
    ap.add_argument("--size", default=None, help="frame size HxW (default 224x224 / 384x512)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=6, help="frames, the first one untimed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--memory-frames",
        type=int,
        default=3,
        help="frames each model runs alone for the memory figure (≥ 2; frame 0 is warm-up)",
    )
    ap.add_argument(
        "--clock",
        default="cpu",
        choices=("cpu", "wall"),
        help="what the ratios compare: process CPU time (default; other processes on a shared "
        "machine inflate it far less than wall time) or wall time",
    )
    args = ap.parse_args(argv)
    if args.tree is None:
        print(f"bench_vs_official: no --tree given; {official_tree.how_to_get()}", file=sys.stderr)
        return 2
    if args.frames < 2:
        ap.error("--frames must be at least 2 (frame 0 is warm-up)")
    if args.memory_frames < 2:
        ap.error("--memory-frames must be at least 2 (frame 0 is warm-up)")
    if os.environ.get("MALLOC_MMAP_THRESHOLD_") is None and sys.platform.startswith("linux"):
        # glibc then returns freed blocks at once: the per-frame peak RSS is what a frame allocates
        env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536")
        argv = sys.argv[1:] if argv is None else argv
        os.execve(sys.executable, [sys.executable, os.path.abspath(__file__), *argv], env)
    torch.set_num_threads(args.threads)

    from memix_cut3r.adapter import Cut3rAdapter
    from memix_cut3r.loading import build_model
    from memix_cut3r.oracle import frame_statistic

    import memix
    from memix.evaluation.procmem import reset_peak_rss, status_kb

    try:
        official, kind, variant = official_tree.open_tree(args.tree, args.variant)
    except official_tree.OfficialTreeError as e:
        print(f"bench_vs_official: {e}", file=sys.stderr)
        return 2
    config, size = CONFIGS.get(args.config, (args.config, None))
    h, w = _parse_size(args.size) if args.size else (size or (224, 224))
    opts = VARIANTS[variant]

    t0 = time.perf_counter()
    ours = build_model(
        config,
        seed=args.seed,
        pose_query_after_reset=opts["pose_query_after_reset"],
        state_write_rule=opts["state_write_rule"],
    )
    theirs = official_tree.build_official(official, ours.config, ours.state_dict(), kind)
    if kind == "ttt3r":
        theirs.config.model_update_type = variant
    handle = memix.attach(ours, variant, adapter=Cut3rAdapter(reset_starts_stream=opts["reset"]))
    views = _views(args.frames, h, w, args.seed)
    n_params = sum(p.numel() for p in ours.parameters()) / 1e6
    print(
        f"# {config} ({n_params:.0f} M parameters), {variant} vs the official {kind} tree "
        f"{args.tree}, {h}x{w} frames, {args.frames} frames, {args.threads} thread(s), "
        f"setup {time.perf_counter() - t0:.1f} s"
    )
    peak_ok = reset_peak_rss()
    t_ours: list[float] = []
    t_theirs: list[float] = []
    w_ours: list[float] = []
    w_theirs: list[float] = []
    m_ours: list[float] = []
    m_theirs: list[float] = []
    outs: list[dict] = []
    state = {"rs": None}

    def run_ours(view: dict) -> None:
        t, c = time.perf_counter(), time.process_time()
        if state["rs"] is None:
            state["rs"] = ours.initial_state(1)
        res, state["rs"] = ours.forward_step(view, state["rs"])
        t_ours.append(time.process_time() - c)
        w_ours.append(time.perf_counter() - t)
        outs.append(res)

    def feed():
        for i, view in enumerate(views):
            if i % 2 == 0:
                run_ours(view)
            t, c = time.perf_counter(), time.process_time()
            yield view  # the official loop runs frame i until it asks for the next view
            t_theirs.append(time.process_time() - c)
            w_theirs.append(time.perf_counter() - t)
            if i % 2 == 1:
                run_ours(view)

    with torch.no_grad():
        ress, _ = official_tree.official_stream(theirs, kind, feed())

        # memory: each model alone (see the module docstring), ours first
        mem_views = _views(args.memory_frames, h, w, args.seed)
        kept: list = []
        base = status_kb("VmRSS")
        rs = None
        for view in mem_views:
            with _peak_above(base, m_ours, peak_ok):
                rs = ours.initial_state(1) if rs is None else rs
                res, rs = ours.forward_step(view, rs)
                kept.append(res)
        del kept, res, rs
        gc.collect()
        base = status_kb("VmRSS")

        def theirs_alone():
            for view in mem_views:
                with _peak_above(base, m_theirs, peak_ok):
                    yield view  # the official loop runs the frame until it asks for the next

        official_tree.official_stream(theirs, kind, theirs_alone())
    handle.detach()

    worst = 0.0
    for a, b in zip(outs, ress, strict=True):
        for key, ref in b.items():
            if key in a:
                worst = max(worst, frame_statistic(a[key].numpy(), ref.numpy(), "p999"))
    mine, ref = (t_ours, t_theirs) if args.clock == "cpu" else (w_ours, w_theirs)
    ratios = [a / b for a, b in zip(mine[1:], ref[1:], strict=True)]
    wall_ratio = statistics.median(a / b for a, b in zip(w_ours[1:], w_theirs[1:], strict=True))
    mem_o, mem_t = statistics.median(m_ours[1:]), statistics.median(m_theirs[1:])
    print(f"outputs agree: worst p99.9 relative error {worst:.2e} (tolerance {RTOL:g})")
    print(f"{'':10} {'cpu ms':>10} {'wall ms':>10} {'frame MiB':>10}")
    for name, c, wl, m in (
        ("ours", t_ours, w_ours, mem_o),
        ("official", t_theirs, w_theirs, mem_t),
    ):
        med_c, med_w = statistics.median(c[1:]), statistics.median(wl[1:])
        print(f"{name:10} {1000 * med_c:10.1f} {1000 * med_w:10.1f} {m:10.1f}")
    print(
        f"per-frame {args.clock}-time ratios ours/official: " + " ".join(f"{r:.3f}" for r in ratios)
    )
    print(f"wall-time ratio ours/official (median of pairs): {wall_ratio:.3f}")
    print(f"frame memory ours/official: {mem_o / mem_t:.3f}")
    if not worst <= RTOL:
        print(f"bench_vs_official: outputs differ beyond the tolerance ({worst:.3g})")
        return 1
    print(f"ours_vs_official: {statistics.median(ratios):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
