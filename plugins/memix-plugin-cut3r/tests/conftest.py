"""Shared, session-scoped models for the CUT3R plugin tests (built once per session)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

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


@pytest.fixture(scope="module")
def state(tiny_linear) -> dict[str, torch.Tensor]:
    """A contiguous copy of ``tiny_linear``'s state dict (per test module: tests may edit it)."""
    return {k: v.clone().contiguous() for k, v in tiny_linear.state_dict().items()}


@pytest.fixture(scope="session")
def tiny_dpt() -> Cut3rModel:
    """cut3r-tiny-512dpt (62M parameters: build it once)."""
    return build_model("cut3r-tiny-512dpt", seed=1)


TRAINING_DIR = Path(__file__).resolve().parents[1] / "training"


def _import_training_modules(*names: str) -> dict[str, ModuleType]:
    sys.path.insert(0, str(TRAINING_DIR))
    try:
        return {n: importlib.import_module(n) for n in names}
    finally:
        sys.path.remove(str(TRAINING_DIR))


@pytest.fixture(scope="session")
def training_modules() -> Callable[..., dict[str, ModuleType]]:
    """``training_modules("train", "data")``: those ``training/`` scripts as modules, by name.

    ``training/`` is on ``sys.path`` only while they are imported.
    """
    return _import_training_modules
