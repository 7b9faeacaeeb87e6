"""Record (or recompute) the golden outputs of every preset on the shipped and toy models.

``python tests/golden/record.py`` writes ``tests/data/golden/outputs.npz``; the test
``tests/test_golden_outputs.py`` recomputes the same runs with :func:`compute` and compares.
Rerun the recorder only when a change is *meant* to alter a preset's outputs, and say so in
the commit.

Each run streams a fixed held-out stream through one backbone with one preset attached:

* ``cut3r``: the shipped ``cut3r-synth-tiny`` weights, synthetic scene seed 3, 10 frames;
  frame 6 is predicted with ``update=False`` and frame 8 with ``reset_after=True`` so the
  no-update and reset paths are covered.
* ``toy``: ``toy-tiny`` (seeded weights), 8 seeded random frames.
* ``latentmem``: its default configuration (seeded weights), 8 seeded random frames.

Per run the recorded keys are ``<backbone>/<preset>/<field>``: ``depth`` [T, H, W] float32,
``pose`` [T, 4, 4] float64 (camera-to-world), ``points_sum`` / ``conf_sum`` [T] float64
(sums of the world points and confidence), ``digest`` [T] (sha256 of every output array of
the frame, hex) and ``write_counts`` [S] int64 (per-token write counts of the session).
"""

from __future__ import annotations

import hashlib
import platform
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN_PATH = Path(__file__).resolve().parents[1] / "data" / "golden" / "outputs.npz"
PRESET_DIR = Path(__file__).resolve().parents[2] / "memix" / "presets"


def presets() -> list[str]:
    """Every preset shipped in ``memix/presets`` (sorted)."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def machine_fingerprint() -> str:
    """What decides float32 kernel choice: torch version, CPU capability, processor."""
    import torch

    return f"{torch.__version__}|{torch.backends.cpu.get_cpu_capability()}|{platform.machine()}"


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _collect(preds: list[Any], write_counts: Any) -> dict[str, np.ndarray]:
    return {
        "depth": np.stack([np.asarray(p.depth, np.float32) for p in preds]),
        "pose": np.stack([np.asarray(p.camera_pose, np.float64) for p in preds]),
        "points_sum": np.array([np.asarray(p.pts3d_world, np.float64).sum() for p in preds]),
        "conf_sum": np.array([np.asarray(p.conf, np.float64).sum() for p in preds]),
        "digest": np.array(
            [
                _digest(
                    np.asarray(p.depth),
                    np.asarray(p.pts3d_world),
                    np.asarray(p.conf),
                    np.asarray(p.camera_pose),
                )
                for p in preds
            ]
        ),
        "write_counts": np.asarray(write_counts.cpu().numpy(), np.int64).reshape(-1),
    }


def _run_cut3r(preset: str) -> dict[str, np.ndarray]:
    import torch
    from memix_cut3r.demo import INPUT_SIZE, held_out_stream, load_model

    adapter, model = load_model()
    stream = held_out_stream(10, seed=3)
    preds = []
    with adapter.streamer(model, preset, size=INPUT_SIZE) as st, torch.inference_mode():
        for i, img in enumerate(stream.rgb):
            preds.append(st.step(img, update=(i != 6), reset_after=(i == 8)))
        counts = st.session.diagnostics.write_counts
    return _collect(preds, counts)


def _run_random_frames(backbone: str, preset: str) -> dict[str, np.ndarray]:
    import torch

    import memix

    adapter = memix.get_registries().backbones.get(backbone)()
    model = adapter.build(None)
    h, w = _input_size(model)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(8, h, w, 3), dtype=np.uint8)
    with torch.no_grad(), memix.attach(model, preset, adapter=adapter) as handle:
        st = adapter.streamer(model)
        preds = [st.step(img) for img in images]
        counts = handle.session.diagnostics.write_counts
    return _collect(preds, counts)


def _input_size(model: Any) -> tuple[int, int]:
    """(H, W) the model takes unresized (toy: ``img_size``; LatentMem: ``image_size``)."""
    cfg = model.config
    h, w = getattr(cfg, "img_size", None) or cfg.image_size
    return int(h), int(w)


def runs() -> Iterator[tuple[str, str]]:
    """(backbone, preset) pairs recorded."""
    for backbone in ("cut3r", "toy", "latentmem"):
        for preset in presets():
            yield backbone, preset


def compute(backbone: str, preset: str) -> dict[str, np.ndarray]:
    """Recompute one run's recorded fields."""
    import torch

    torch.set_num_threads(1)
    if backbone == "cut3r":
        return _run_cut3r(preset)
    return _run_random_frames(backbone, preset)


def main() -> int:
    out: dict[str, np.ndarray] = {"machine": np.array(machine_fingerprint())}
    for backbone, preset in runs():
        for field, value in compute(backbone, preset).items():
            out[f"{backbone}/{preset}/{field}"] = value
        print(f"recorded {backbone} {preset}", file=sys.stderr)
    GOLDEN_PATH.parent.mkdir(parents=True, exist_ok=True)
    tmp = GOLDEN_PATH.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **out)
    tmp.replace(GOLDEN_PATH)
    print(f"wrote {GOLDEN_PATH} ({GOLDEN_PATH.stat().st_size} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
