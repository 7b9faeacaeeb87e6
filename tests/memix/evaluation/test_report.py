"""Report tables: relative change to the base rule, aggregation, file formats."""

from __future__ import annotations

import csv
import io
import json

import pytest

from memix.evaluation.report import (
    base_policy,
    build_table,
    render_markdown,
    table_csv,
    write_report,
)


def _result(stream: str, policy: str, n: int, ate: float, abs_rel: float, px: int) -> dict:
    return {
        "stream": stream,
        "policy": policy,
        "frames": n,
        "metrics": {
            "pose": {"ate": ate, "rpe_trans": 2 * ate, "rpe_rot_deg": 10 * ate},
            "depth": {"abs_rel": abs_rel, "delta_1": 1 - abs_rel, "valid_pixels": px},
        },
        "write_counts": [n, n - 1],
    }


SETTINGS = {"backbone": "toy", "config": None, "stride": 1, "scoring": {"depth_align": "scale"}}


def test_base_policy() -> None:
    pols = ["cut3r", "cut3r_memix", "ttt3r_memix", "x"]
    assert base_policy("cut3r_memix", pols) == "cut3r"
    assert base_policy("ttt3r_memix", pols) is None  # its base is not evaluated
    assert base_policy("cut3r", pols) is None


def test_relative_change_and_stream_means() -> None:
    results = [
        _result("a", "cut3r", 10, 0.2, 0.1, 100),
        _result("b", "cut3r", 10, 0.4, 0.3, 300),
        _result("a", "cut3r_memix", 10, 0.1, 0.1, 100),
        _result("b", "cut3r_memix", 10, 0.2, 0.2, 300),
    ]
    pols = ["cut3r", "cut3r_memix"]
    t = build_table(results, pols)
    mean = t["pose"]["mean"][10]
    assert mean["cut3r"]["ate"]["value"] == pytest.approx(0.3)  # equal weight per stream
    assert mean["cut3r_memix"]["ate"]["value"] == pytest.approx(0.15)
    assert mean["cut3r_memix"]["ate"]["rel_change"] == pytest.approx(-50.0)
    assert mean["cut3r"]["ate"]["rel_change"] is None
    d = t["depth"]["mean"][10]
    assert d["cut3r"]["abs_rel"]["value"] == pytest.approx((0.1 * 100 + 0.3 * 300) / 400)
    assert d["cut3r_memix"]["abs_rel"]["value"] == pytest.approx((0.1 * 100 + 0.2 * 300) / 400)
    assert d["cut3r_memix"]["abs_rel"]["rel_change"] == pytest.approx((0.175 - 0.25) / 0.25 * 100)
    assert t["pose"]["b"][10]["cut3r_memix"]["rpe_trans"]["rel_change"] == pytest.approx(-50.0)

    md = render_markdown(t, pols, SETTINGS, "T")
    assert "| cut3r_memix | **0.1500** (-50.0%)" in md
    assert "N=10 ATE↓" in md and "N=10 δ<1.25↑" in md
    rows = list(csv.DictReader(io.StringIO(table_csv(t))))
    row = next(
        r
        for r in rows
        if (r["task"], r["stream"], r["policy"], r["metric"])
        == ("pose", "mean", "cut3r_memix", "ate")
    )
    assert float(row["value"]) == pytest.approx(0.15) and row["base"] == "cut3r"
    assert float(row["rel_change_pct"]) == pytest.approx(-50.0)


def test_skipped_tasks_are_reported(tmp_path) -> None:
    r = _result("a", "cut3r", 5, 0.1, 0.1, 10)
    r["metrics"]["recon"] = {"skipped": "stream lacks GT depth, poses or intrinsics"}
    t = write_report(tmp_path, [r], ["cut3r"], SETTINGS)
    assert t["skipped"]["recon"] == ["a: stream lacks GT depth, poses or intrinsics"]
    assert "skipped" in (tmp_path / "report.md").read_text()
    data = json.loads((tmp_path / "table.json").read_text())
    assert data["policies"] == ["cut3r"] and "pose" in data["table"]


def test_extra_depth_alignment_tables() -> None:
    r = _result("a", "cut3r", 5, 0.1, 0.2, 10)
    r["metrics"]["depth@metric"] = {"abs_rel": 0.5, "delta_1": 0.4, "valid_pixels": 10}
    t = build_table([r], ["cut3r"])
    assert list(t) == ["pose", "depth", "depth@metric"]
    md = render_markdown(t, ["cut3r"], SETTINGS, "T")
    assert "## Video depth (metric alignment)" in md
    assert md.index("## Video depth\n") < md.index("## Video depth (metric alignment)")
    assert "depth@metric,mean,5,cut3r,abs_rel,0.5" in table_csv(t)
