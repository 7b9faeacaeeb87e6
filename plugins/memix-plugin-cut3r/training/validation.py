"""Held-out validation of a training network: the streams and the metrics on them.

Validation streams are ``memix stream synth`` scenes with seeds 9000, 9001, … (held out:
training seeds start at 10 000; the tests, the demo's default and the experiment use seeds
below 1000). Each stream is scored with Abs Rel (one median scale per sequence) and ATE
(Sim(3)), and so are the trivial baselines on the same stream (a constant depth map,
identity poses). The reported numbers are means over the streams.
"""

from __future__ import annotations

import numpy as np
import torch
from data import render_sequence, to_batch
from rollout import rollout
from synthrooms import SynthSequence
from valmetrics import abs_rel, ate

VAL_SEED_BASE = 9000
MAX_VAL_STREAMS = 1000  # seeds 9000–9999: never a training seed (≥ 10 000)
VAL_FIELDS = ["step", "abs_rel", "ate", "abs_rel_const", "ate_identity"]


def val_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` validation seeds (``n`` in 1..1000)."""
    if not 1 <= n <= MAX_VAL_STREAMS:
        raise ValueError(f"number of validation streams must be in 1..{MAX_VAL_STREAMS}, got {n}")
    return tuple(range(VAL_SEED_BASE, VAL_SEED_BASE + n))


def val_streams(source: str, n: int, frames: int) -> list[SynthSequence]:
    """The first ``n`` validation streams, ``frames`` frames each."""
    return [render_sequence(source, s, frames) for s in val_seeds(n)]


@torch.no_grad()
def validate(model: torch.nn.Module, streams: list[SynthSequence]) -> dict[str, float]:
    """Means over ``streams`` of Abs Rel, ATE (m) and the two baselines' values.

    Keys: ``abs_rel``, ``ate``, ``abs_rel_const``, ``ate_identity``. The model is left in
    the train/eval mode it was in.
    """
    was_training = model.training
    device = next(model.parameters()).device
    model.eval()
    ar, at, arc, ati = [], [], [], []
    for s in streams:
        b = to_batch(s.rgb[None], s.depth[None], s.c2w[None], s.K)
        r = rollout(model, b.imgs.to(device))
        depth = r.pts_self[0, ..., 2].cpu().numpy()
        ar.append(abs_rel(depth, s.depth))
        arc.append(abs_rel(np.ones_like(s.depth), s.depth))
        gt_c = (np.linalg.inv(s.c2w[0]) @ s.c2w)[:, :3, 3]
        at.append(ate(r.pose[0, :, :3].double().cpu().numpy(), gt_c))
        ati.append(ate(np.zeros_like(gt_c), gt_c))
    model.train(was_training)
    return {
        "abs_rel": float(np.mean(ar)),
        "ate": float(np.mean(at)),
        "abs_rel_const": float(np.mean(arc)),
        "ate_identity": float(np.mean(ati)),
    }
