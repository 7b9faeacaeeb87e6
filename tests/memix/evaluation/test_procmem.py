"""memix.evaluation.procmem: the peak-RSS probe sees a fresh allocation."""

from __future__ import annotations

import numpy as np

from memix.evaluation.procmem import peak_rss_bytes, reset_peak_rss


def test_peak_rss_probe_sees_an_allocation() -> None:
    assert reset_peak_rss()
    before = peak_rss_bytes()
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, touched
    after = peak_rss_bytes()
    assert after - before >= 48 * 2**20
    del block
