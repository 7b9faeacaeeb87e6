"""Shared fixtures for the core tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(scope="module")
def one_torch_thread() -> Iterator[None]:
    """Tiny tensors: one thread avoids OpenMP spin contention on small shared CPUs.

    Modules opt in with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``; the
    previous thread count is restored after the module.
    """
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
