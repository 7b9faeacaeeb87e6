"""``memix demo`` on the toy model: statistics that follow from each preset's definition."""

from __future__ import annotations

import pytest

from memix.cli import main
from memix.demo_toy import DEMO_PRESETS, run_preset


@pytest.mark.parametrize("preset", DEMO_PRESETS)
def test_write_statistics(preset):
    stats, diag = run_preset(preset, frames=3, seed=1)
    assert (stats.tokens, stats.frames) == (12, 3)  # toy-tiny: S = 12
    if preset.endswith("_memix"):
        # k = round(708 / 768 * 12) = 11 of 12 tokens, mask applied from the first frame on
        assert stats.written_fraction == pytest.approx(11 / 12)
        assert int(diag.write_counts.sum()) == 3 * 11
    else:
        assert stats.written_fraction == 1.0
        assert (stats.min_writes, stats.max_writes) == (3, 3)
    if preset in ("cut3r", "cut3r_memix"):
        assert stats.mean_gate == pytest.approx(stats.written_fraction)  # G = M exactly
    else:
        assert stats.mean_gate < stats.written_fraction  # a soft gate below the mask


def test_demo_command_prints_a_row_per_preset(tmp_path, capsys):
    assert main(["demo", "toy", "--frames", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = [line.split()[0] for line in out.splitlines()[3:] if line.strip()][: len(DEMO_PRESETS)]
    assert rows == list(DEMO_PRESETS)
    assert (tmp_path / "write_counts.png").is_file()
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == sorted(
        f"{p}.npz" for p in DEMO_PRESETS
    )
