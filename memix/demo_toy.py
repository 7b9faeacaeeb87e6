"""``memix demo`` on the CPU toy model: every base preset over one short random stream.

For each of the six base presets (docs/method.md §9) the same toy model (same weights) reads the
same random frames with the policy attached through :func:`memix.attach`; the write
statistics of :attr:`memix.session.UpdateSession.diagnostics` are printed as a table.
With ``out_dir`` the diagnostics are also exported (``<preset>.npz``) and Fig. A1 is
plotted (``write_counts.png``).

This is the placeholder demo until the CUT3R backbone is available.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from memix.demo import DemoOptions

DEMO_PRESETS: tuple[str, ...] = (
    "cut3r",
    "ttt3r",
    "ttsa3r",
    "cut3r_memix",
    "ttt3r_memix",
    "ttsa3r_memix",
)


@dataclass(frozen=True)
class PresetStats:
    """Write statistics of one preset over one stream.

    Attributes:
        preset: the preset name.
        tokens: S, state tokens of the model.
        frames: frames run.
        written_fraction: mean over frames of the fraction of tokens with G ≠ 0.
        mean_gate: mean of G over frames and tokens.
        min_writes / max_writes: extreme per-token write counts.
        never_written: tokens never written during the stream.
    """

    preset: str
    tokens: int
    frames: int
    written_fraction: float
    mean_gate: float
    min_writes: int
    max_writes: int
    never_written: int


def run_preset(
    preset: str,
    frames: int = 8,
    seed: int = 0,
    config: str = "toy-tiny",
    out_dir: str | Path | None = None,
) -> tuple[PresetStats, object]:
    """Run ``preset`` over ``frames`` random frames; returns (stats, diagnostics)."""
    import torch

    import memix
    from memix.testing.toy_adapter import ToyAdapter

    adapter = ToyAdapter()
    model = adapter.build(config)
    h, w = model.config.img_size
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(frames, h, w, 3), dtype=np.uint8)
    with torch.no_grad(), memix.attach(model, preset, adapter=adapter, record=True) as handle:
        streamer = adapter.streamer(model)
        for image in images:
            streamer.step(image)
        diag = handle.session.diagnostics
    masks = torch.stack(diag.masks).float()  # [T, B, S]
    gates = torch.stack(diag.gates).float()
    counts = diag.write_counts
    stats = PresetStats(
        preset=preset,
        tokens=int(counts.numel()),
        frames=int(diag.frames),
        written_fraction=float(masks.mean()),
        mean_gate=float(gates.mean()),
        min_writes=int(counts.min()),
        max_writes=int(counts.max()),
        never_written=int((counts == 0).sum()),
    )
    if out_dir is not None:
        from memix.diagnostics_io import export_diagnostics

        export_diagnostics(diag, Path(out_dir) / f"{preset}.npz", policy=preset)
    return stats, diag


def format_table(rows: Sequence[PresetStats]) -> str:
    """The demo's text table."""
    head = (
        f"{'preset':<14} {'S':>3} {'frames':>6} {'written/frame':>13} {'mean G':>7} "
        f"{'writes min..max':>15} {'never':>5}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r.preset:<14} {r.tokens:>3} {r.frames:>6} {r.written_fraction:>13.3f} "
            f"{r.mean_gate:>7.3f} {f'{r.min_writes}..{r.max_writes}':>15} {r.never_written:>5}"
        )
    return "\n".join(lines)


def main(
    frames: int = 8,
    seed: int = 0,
    config: str = "toy-tiny",
    out_dir: str | Path | None = None,
    presets: Sequence[str] = DEMO_PRESETS,
) -> int:
    """Run the demo and print the table; returns the exit status."""
    from memix.errors import MemixError

    if frames < 1:
        raise MemixError("memix demo: --frames must be at least 1")
    rows, diags = [], {}
    for preset in presets:
        stats, diag = run_preset(preset, frames=frames, seed=seed, config=config, out_dir=out_dir)
        rows.append(stats)
        diags[preset] = diag
    print(f"memix demo: toy model {config!r}, {frames} random frames (seed {seed}), one stream")
    print(format_table(rows))
    if out_dir is not None:
        from memix.diagnostics_io import plot_write_counts

        png = plot_write_counts(
            diags, Path(out_dir) / "write_counts.png", title=f"toy {config}: per-token write counts"
        )
        print(f"diagnostics and {png.name} written to {out_dir}")
    return 0


def run_demo(options: DemoOptions) -> int:
    """The ``toy`` demo for ``memix demo`` (see :mod:`memix.demo`)."""
    from memix.errors import MemixError

    if getattr(options, "weights", None) is not None:
        raise MemixError(
            f"memix demo toy: --weights {options.weights}: the toy demo runs a seeded random "
            "toy model and takes no weights (a backbone plugin's demo does, e.g. cut3r)"
        )
    return main(frames=options.frames or 8, seed=options.seed, out_dir=options.out_dir)
