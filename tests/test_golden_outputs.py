"""Every preset's outputs on the shipped CUT3R, the toy and the LatentMem model stay as recorded.

The recording (``tests/data/golden/outputs.npz``, made by ``tests/golden/record.py`` from the
code before the contract refactors) is the behaviour that refactors must keep. On a machine
with the recording's float kernels (same torch version and CPU capability) every output array
must be **bit-identical** (sha256 per frame) and the write counts equal; elsewhere float32
kernels may round differently, so the arrays are compared within 1e-4 and the total number of
writes exactly.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_RECORD = Path(__file__).resolve().parent / "golden" / "record.py"
_spec = importlib.util.spec_from_file_location("memix_golden_record", _RECORD)
assert _spec is not None and _spec.loader is not None
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(record.GOLDEN_PATH) as data:
        return {k: data[k] for k in data.files}


def test_every_shipped_preset_is_recorded(golden: dict[str, np.ndarray]) -> None:
    recorded = {k.split("/")[1] for k in golden if k.count("/") == 2}
    assert recorded == set(record.presets()), (
        "presets added or removed: rerun `python tests/golden/record.py` and say why in the commit"
    )


@pytest.mark.parametrize(("backbone", "preset"), list(record.runs()))
def test_outputs_match_the_recording(
    golden: dict[str, np.ndarray], backbone: str, preset: str
) -> None:
    got = record.compute(backbone, preset)
    want = {f: golden[f"{backbone}/{preset}/{f}"] for f in got}
    same_kernels = str(golden["machine"]) == record.machine_fingerprint()
    if same_kernels:
        assert list(got["digest"]) == list(want["digest"]), "outputs are not bit-identical"
        np.testing.assert_array_equal(got["write_counts"], want["write_counts"])
        np.testing.assert_array_equal(got["depth"], want["depth"])
        np.testing.assert_array_equal(got["pose"], want["pose"])
    else:
        np.testing.assert_allclose(got["depth"], want["depth"], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(got["pose"], want["pose"], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(got["points_sum"], want["points_sum"], rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(got["conf_sum"], want["conf_sum"], rtol=1e-4, atol=1e-3)
        assert got["write_counts"].sum() == want["write_counts"].sum()
