"""Shared, session-scoped models for the CUT3R plugin tests (built once per session)."""

from __future__ import annotations

import pytest
import torch

from memix_cut3r.loading import build_model
from memix_cut3r.model import Cut3rModel

# Tiny models gain nothing from intra-op threads, and on a shared 2-core machine OpenMP
# spin-waiting makes them 10x slower: run this test set single-threaded.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_linear() -> Cut3rModel:
    """cut3r-tiny-224linear with seeded random weights (eval mode)."""
    return build_model("cut3r-tiny-224linear", seed=0)


@pytest.fixture(scope="session")
def tiny_dpt() -> Cut3rModel:
    """cut3r-tiny-512dpt (62M parameters: build it once)."""
    return build_model("cut3r-tiny-512dpt", seed=1)
