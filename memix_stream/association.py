"""Timestamp association between streams (TUM ``associate.py`` semantics, vectorised)."""

from __future__ import annotations

import numpy as np


def candidate_pairs(a: np.ndarray, b: np.ndarray, tol: int) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j) with ``|a[i] - b[j]| <= tol``; ``b`` sorted ascending. int64 arrays."""
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    lo = np.searchsorted(b, a - tol, side="left")
    hi = np.searchsorted(b, a + tol, side="right")
    counts = hi - lo
    ai = np.repeat(np.arange(len(a), dtype=np.int64), counts)
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    bj = lo[ai] + (np.arange(len(ai), dtype=np.int64) - starts)
    return ai, bj


def associate_one_to_one(a: np.ndarray, b: np.ndarray, tol: int) -> np.ndarray:
    """Greedy one-to-one matching by smallest time difference, as TUM's ``associate.py``.

    Args:
        a: [N] int64 ns, the frames to match (e.g. RGB log times).
        b: [M] int64 ns, sorted ascending (e.g. depth log times).
        tol: maximum |a − b| in ns.

    Returns:
        [N] int64: index into ``b`` matched to each ``a[i]``, or −1. Pairs are taken in order of
        increasing |a − b| (ties: lower i, then lower j); each ``b[j]`` is used at most once.
    """
    out = np.full(len(a), -1, dtype=np.int64)
    if len(a) == 0 or len(b) == 0:
        return out
    ai, bj = candidate_pairs(a, b, tol)
    if len(ai) == 0:
        return out
    diff = np.abs(np.asarray(a, np.int64)[ai] - np.asarray(b, np.int64)[bj])
    order = np.lexsort((bj, ai, diff))
    used = np.zeros(len(b), dtype=bool)
    for i, j in zip(ai[order].tolist(), bj[order].tolist()):
        if out[i] < 0 and not used[j]:
            out[i] = j
            used[j] = True
    return out


def nearest_candidates(t: int, b: np.ndarray, tol: int) -> np.ndarray:
    """Indices of ``b`` (sorted) within ``tol`` of ``t``, nearest first (ties: earlier first)."""
    lo = int(np.searchsorted(b, t - tol, side="left"))
    hi = int(np.searchsorted(b, t + tol, side="right"))
    idx = np.arange(lo, hi, dtype=np.int64)
    return idx[np.argsort(np.abs(b[lo:hi] - t), kind="stable")]


def latest_at_or_before(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each ``a[i]``, the last index j with ``b[j] <= a[i]``, else 0 (``b`` non-empty)."""
    j = np.searchsorted(b, a, side="right") - 1
    return np.maximum(j, 0)
