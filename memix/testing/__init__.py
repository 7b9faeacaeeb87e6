"""memix's conformance kit: a CUT3R-shaped toy model, its hook file, and ``check_adapter``.

* :class:`ToyRecurrentModel` — tiny CPU dual-stream recurrent model (no memix knowledge).
* :class:`ToyAdapter` — its hook file (registered backbone ``toy``).
* :func:`check_adapter` — identity bit-exactness, exact detach, double-attach refusal,
  per-layer and attention seams; returns :class:`CheckResult` s.
"""

from memix.testing.checks import (
    CheckResult,
    check_adapter,
    fingerprint_difference,
    model_fingerprint,
)
from memix.testing.toy import CONFIGS, ToyConfig, ToyRecurrentModel, ToyStreamState
from memix.testing.toy_adapter import ToyAdapter, ToyStreamer

__all__ = [
    "CONFIGS",
    "CheckResult",
    "ToyAdapter",
    "ToyConfig",
    "ToyRecurrentModel",
    "ToyStreamState",
    "ToyStreamer",
    "check_adapter",
    "fingerprint_difference",
    "model_fingerprint",
    "random_frames",
]


def random_frames(n: int, size: tuple[int, int] = (16, 16), seed: int = 0) -> list:
    """``n`` smooth random uint8 [H, W, 3] frames (a drifting pattern), deterministic."""
    import numpy as np

    rng = np.random.default_rng(seed)
    h, w = size
    base = rng.integers(0, 256, size=(h + n, w + n, 3), dtype=np.uint8)
    return [np.ascontiguousarray(base[t : t + h, t : t + w]) for t in range(n)]
