"""Parity with the official CUT3R / TTT3R / TTSA3R / MeMix code on every oracle fixture.

Fixtures are discovered under ``$MEMIX_ORACLE_DIR`` (default ``../shared/oracle`` beside
the repository). Models are shared between fixtures with the same architecture and
weights (the numerics options are switched per fixture).
"""

from __future__ import annotations

import json

import pytest

from memix_cut3r import oracle

FIXTURES = oracle.discover_fixtures()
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
    if not oracle.default_oracle_dir().is_dir():
        pytest.skip("no oracle directory")
    assert FIXTURES, f"no fixture under {oracle.default_oracle_dir()}"


@pytest.mark.parametrize(
    "path",
    # group fixtures of one architecture together so each model is built once
    sorted(FIXTURES, key=lambda p: (p.name.split("_")[-1], p.name)),
    ids=lambda p: p.name,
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
    assert cli.main(["cut3r", "parity", "--only", "no-such-fixture"]) == 1
