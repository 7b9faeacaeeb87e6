"""Parity with the official CUT3R / TTT3R / TTSA3R / MeMix code on every oracle fixture.

Fixtures are discovered under ``$MEMIX_ORACLE_DIR`` (default ``../shared/oracle`` beside
the repository) and in ``data/oracle_extra`` here: three more, made the same way from the
upstream code, for what the shared six leave out (TTSA3R, portrait frames, ``reset`` and
``update=False`` frames; see that folder's README). Models are shared between fixtures
with the same architecture and weights (the numerics options are switched per fixture).

Fixtures at the released model size (``*_full224linear`` and the like: about 3 GB each and
minutes on two cores) carry the ``fullsize`` marker and run only with
``MEMIX_FULLSIZE_PARITY=1`` (README: "Full-size parity"); ``memix cut3r parity`` replays
them always.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from memix_cut3r import oracle
from memix_cut3r.oracle_replay import is_full_size

EXTRA_DIR = Path(__file__).resolve().parent / "data" / "oracle_extra"
FIXTURES = oracle.discover_fixtures() + oracle.discover_fixtures(EXTRA_DIR)
_MODELS: dict[str, object] = {}


def _model_for(fx: oracle.Fixture):
    key = json.dumps(
        [
            fx.config["model_config"],
            fx.config["weights"].get("sha256"),
            fx.config["weights"]["seed"],
        ],
        sort_keys=True,
    )
    if key not in _MODELS:
        _MODELS.clear()  # keep at most one model alive (the DPT one is 290 MB)
        _MODELS[key] = oracle.build_fixture_model(fx)
    return _MODELS[key]


def test_fixtures_are_discovered():
    extra = {p.name for p in oracle.discover_fixtures(EXTRA_DIR)}
    assert extra == {
        "cut3r_tiny224linear_portrait_reset",
        "ttsa3r_tiny224linear_flags_stress",
        "ttt3r_memix_tiny224linear_portrait_reset",
    }
    if not oracle.default_oracle_dir().is_dir():
        pytest.skip("no oracle directory")
    shared = oracle.discover_fixtures()
    assert shared, f"no fixture under {oracle.default_oracle_dir()}"
    assert not extra & {p.name for p in shared}, "fixture names must be unique"


RUN_FULL_SIZE = os.environ.get("MEMIX_FULLSIZE_PARITY") == "1"


def _param(path: Path):
    if not is_full_size(path):
        return pytest.param(path, id=path.name)
    skip = pytest.mark.skipif(
        not RUN_FULL_SIZE,
        reason=f"{path.name} has the released model size (~3 GB, minutes): run it with "
        "MEMIX_FULLSIZE_PARITY=1 or `memix cut3r parity`",
    )
    return pytest.param(path, id=path.name, marks=[pytest.mark.fullsize, skip])


@pytest.mark.parametrize(
    "path",
    # group fixtures of one architecture together so each model is built once
    [_param(p) for p in sorted(FIXTURES, key=lambda p: (p.name.split("_")[-1], p.name))],
)
def test_parity(path):
    fx = oracle.load_fixture(path)
    if fx.config.get("policy", "cut3r") != "cut3r":
        pytest.importorskip("memix.session")
    result = oracle.run_fixture(fx, _model_for(fx))
    cmp = oracle.compare(fx, result)
    assert cmp.passed, "\n".join(cmp.failures[:20])
    # everything the fixture holds was compared
    assert set(cmp.worst) >= {f"outputs.{k}" for k in fx.outputs}


def test_parity_cli(capsys):
    cli = pytest.importorskip("memix.cli")
    if not any(p.name == "cut3r_tiny224linear" for p in FIXTURES):
        pytest.skip("no cut3r_tiny224linear fixture")
    assert cli.main(["cut3r", "parity", "--only", "cut3r_tiny224linear"]) == 0
    out = capsys.readouterr().out
    assert "PASS  cut3r_tiny224linear" in out and "1/1 fixtures pass" in out
    assert cli.main(["cut3r", "parity", "--only", "no-such-fixture"]) == 2  # a user error
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(
        "memix: error: cut3r parity: no fixture whose name contains 'no-such-fixture' under "
    )


def test_frame_statistic_values_and_zero_reference_frames():
    import warnings

    import numpy as np

    x = np.array([1.0, 3.0])  # mean |x| = 2
    assert oracle.frame_statistic(np.array([2.0, 3.0]), x, "max") == pytest.approx(1 / 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an all-zero reference frame must not warn
        zeros = np.zeros(4)
        assert oracle.frame_statistic(zeros, zeros, "max") == 0.0
        assert oracle.frame_statistic(zeros, zeros, "p999") == 0.0
        assert oracle.frame_statistic(np.array([0, 0, 1e-9, 0]), zeros, "max") == float("inf")
        many = np.zeros(2000)
        nonzero = many.copy()
        nonzero[:10] = 1e-9  # 0.5 % of the frame: beyond what p99.9 may ignore
        assert oracle.frame_statistic(nonzero, many, "p999") == float("inf")
        nonzero[1:10] = 0.0  # one value in 2000: inside the 0.1 % that p99.9 ignores
        assert oracle.frame_statistic(nonzero, many, "p999") < 1e-12
    assert oracle.frame_statistic(np.array([np.nan, 0.0]), x, "max") == float("inf")
    with pytest.raises(ValueError, match="unknown statistic"):
        oracle.frame_statistic(x, x, "mean")


def test_sparse_read_and_k_nonpositive_fixtures_map_to_policy_options():
    """A MeMix fixture with its pose sparse read on, or with k ≤ 0, is replayed (no refusal):
    the read becomes ``prefix_read: selected``, and the MeMix tree's pose memory follows the
    state (``with_state``: frozen when nothing is written)."""
    fx = oracle.Fixture(
        Path("memix_fixture"),
        {
            "topk": -1,
            "num_patches": 56,
            "state_size": 56,
            "first_frame_masked": True,
            "variant_setup": {"tree_kind": "memix", "mom_pose_sparse_read": True},
        },
        {},
        {},
        {},
    )
    over = oracle.fixture_policy_overrides(fx)
    assert over["prefix_read"] == "selected"
    assert over["slots.pose_memory"] == "with_state"
    assert over["selector.params.k"] == 0 and over["first_frame"] == "masked"
    fx.config.update(topk=708, num_patches=768)  # MeMix's defaults on a 56-token state: capped
    over = oracle.fixture_policy_overrides(fx)
    assert over["selector.params.k"] == 56 and "partition.params.num_patches" not in over


def test_a_fixture_that_cannot_replay_is_a_failed_row_not_a_crash(tmp_path):
    from memix_cut3r.oracle_replay import is_full_size, replay_measured

    bad = tmp_path / "broken_fixture"
    bad.mkdir()
    (bad / "config.json").write_text(json.dumps({"tolerance": {"statistic": "max", "rtol": 1e-4}}))
    m = replay_measured(bad, in_process=True)
    assert not m.passed and m.error is not None
    assert m.failures == [f"broken_fixture: {m.error}"] and m.seconds >= 0 and m.peak_bytes > 0
    assert not is_full_size(bad)  # no weights manifest: not counted as full size
