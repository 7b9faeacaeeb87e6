"""Run specs reproducing the official repositories' numerics (:mod:`memix.run_spec`).

Each constant is the path of one shipped YAML file; the plugin registers them by name
(``memix run --spec official_ttsa3r``), and the oracle parity replay
(:func:`memix_cut3r.oracle.fixture_run_spec`) takes a fixture's numerics from them alone.
"""

from pathlib import Path

_HERE = Path(__file__).resolve().parent

OFFICIAL_CUT3R = _HERE / "official_cut3r.yaml"
OFFICIAL_TTT3R = _HERE / "official_ttt3r.yaml"
OFFICIAL_TTT3R_BATCHED = _HERE / "official_ttt3r_batched.yaml"
OFFICIAL_TTSA3R = _HERE / "official_ttsa3r.yaml"
OFFICIAL_TTSA3R_BATCHED = _HERE / "official_ttsa3r_batched.yaml"
OFFICIAL_MEMIX = _HERE / "official_memix.yaml"
OFFICIAL_MEMIX_TTT3R = _HERE / "official_memix_ttt3r.yaml"

SPECS = {p.stem: p for p in sorted(_HERE.glob("*.yaml"))}
"""Spec name → file."""
