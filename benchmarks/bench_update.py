"""Cost of one ``ttt3r_memix`` state update vs one CUT3R-sized state-decoder layer.

At CUT3R's released sizes (S = 768 state tokens, D = 768, N = 768 image tokens + 1 pose key,
B = 1, L = 12 state-decoder layers with 16 heads of d_h = 48), one update is what
:class:`memix.session.UpdateSession` does per frame for the ``ttt3r_memix`` preset:

* ``begin_frame``;
* 12 × ``attention(layer, q [1,16,768,48], k [1,16,769,48], scale)`` — the on-the-fly logit
  reduction (q and k are what the model computes anyway, so they are precomputed here; one
  q/k pair serves every layer, hot in cache as it is right after the model's projections);
* ``commit``: dot score of Ŝ_t against the mean image token (X_t precomputed, as the model's
  ``decoder_embed`` output), patch means, bottom-708 selection, TTT3R gate σ(mean logits),
  the exact blend.

The reference is one forward of a state-decoder block (self-attention, cross-attention to the
769 image-stream tokens, MLP 4×; D = 768, RoPE excluded), measured in the same run. Both are
timed under ``torch.no_grad`` as the median of interleaved repeats (one CPU thread by default,
which is the stable setting on a shared machine). The last line is
``update_vs_layer: <ratio>`` (target ≤ 0.05).

Usage: ``python benchmarks/bench_update.py [--device cpu|cuda] [--repeats N] [--threads T]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from memix.adapter import FrameTokens, StateSpec
from memix.policy import load_policy
from memix.session import UpdateSession
from memix.testing.toy import DecoderBlock

S, D, N, B, LAYERS, STATE_HEADS = 768, 768, 768, 1, 12, 16


def _time_interleaved(
    fns: list[Callable[[], object]], device: torch.device, repeats: int, warmup: int
) -> list[float]:
    """Median wall time of each function, alternating them so machine load hits all alike."""

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for _ in range(warmup):
        for fn in fns:
            fn()
    sync()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, bucket in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            sync()
            bucket.append(time.perf_counter() - t0)
    return [statistics.median(b) for b in times]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (default 1; 0: torch's default)"
    )
    ap.add_argument("--layer-heads", type=int, default=STATE_HEADS)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen).to(device)

    spec = StateSpec(num_tokens=S, dim=D, num_layers=LAYERS, grid=(S // 28, 28), num_prefix_keys=1)
    session = UpdateSession(load_policy("ttt3r_memix"), spec)
    dh = D // STATE_HEADS
    # On the fly, each layer's q and k are reduced right after the model computed them (hot in
    # cache); one q/k pair reused by every layer models that. Distinct scales keep the layers
    # distinct for the reduction.
    q_hot, k_hot = rand(B, STATE_HEADS, S, dh), rand(B, STATE_HEADS, N + 1, dh)
    qs = [q_hot] * LAYERS
    ks = [k_hot] * LAYERS
    prev, cand, x = rand(B, S, D), rand(B, S, D), rand(B, N, D)
    feat = rand(B, N, 1024)
    tokens = FrameTokens(False, prev, lambda: x, lambda: x, lambda: feat)

    def reductions() -> None:
        session.begin_frame(tokens)
        for layer in range(LAYERS):
            session.attention(layer, qs[layer], ks[layer], dh**-0.5 * (1 + layer / LAYERS))

    def update() -> torch.Tensor:
        reductions()
        return session.commit(prev, cand)

    block = DecoderBlock(D, args.layer_heads, 4).to(device).eval()
    state_in, image_in = rand(B, S, D), rand(B, N + 1, D)

    def layer() -> object:
        return block(state_in, image_in)

    with torch.no_grad():
        update()
        step = session.last_step
        assert step is not None
        written = int(step.mask.sum())
        assert written == 708, written
        t_update, t_red, t_layer = _time_interleaved(
            [update, reductions, layer], device, args.repeats, args.warmup
        )
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(f"device: {name} (torch {torch.__version__}, threads {torch.get_num_threads()})")
    print(f"sizes: S={S} D={D} N={N}(+1 pose key) B={B} layers={LAYERS} state heads={STATE_HEADS}")
    print(f"policy: ttt3r_memix (bottom_k 708/768 x ttt3r gate), tokens written: {written}")
    print(f"update (12 attention reductions + score/select/gate/blend): {t_update * 1e3:.3f} ms")
    print(f"  of which the 12 attention reductions: {t_red * 1e3:.3f} ms")
    print(f"state-decoder layer forward ({args.layer_heads} heads, mlp 4x): {t_layer * 1e3:.3f} ms")
    print(f"update_vs_layer: {t_update / t_layer:.4f}")


if __name__ == "__main__":
    main()
