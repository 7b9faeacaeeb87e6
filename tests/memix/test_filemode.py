"""Atomically written results get the permissions of a plain ``open()`` (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from memix.atomic import write_text
from memix.diagnostics_io import atomic_write_bytes
from memix.metrics.trajectory_io import write_tum


@pytest.fixture(params=[0o022, 0o077, 0o002])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_writers_follow_the_umask(tmp_path, umask):
    write_text(tmp_path / "a.json", "{}")
    write_tum(tmp_path / "b.txt", np.eye(4)[None])
    atomic_write_bytes(tmp_path / "c.npz", b"x")
    (tmp_path / "plain.txt").write_text("x")
    expected = _mode(tmp_path / "plain.txt")
    assert expected == 0o666 & ~umask
    for name in ("a.json", "b.txt", "c.npz"):
        assert _mode(tmp_path / name) == expected, name
    assert os.umask(umask) == umask  # the writers left the umask as they found it
