"""The ``cut3r`` entry of ``memix demo`` (registered through the ``register_demos`` hook).

Runs :func:`memix_cut3r.demo.run_demo` with the shipped tiny CUT3R weights (or
``memix demo --weights NAME_OR_FILE``): a held-out synthetic stream under ``cut3r``,
``ttt3r``, ``cut3r_memix``, ``ttt3r_memix`` and the never-write control
``ttt3r_memix_no_update``.
"""

from __future__ import annotations

from typing import Any


def run(options: Any) -> int:
    """Run the demo for ``memix demo`` (``options``: :class:`memix.demo.DemoOptions`).

    ``options.seed`` offsets the held-out scene seed, so seed 0 is the documented demo scene.
    """
    from memix_cut3r.demo import DEMO_SEED, run_demo

    kwargs: dict[str, Any] = {
        "seed": DEMO_SEED + int(options.seed),
        "threads": getattr(options, "threads", 1),
        "progress": getattr(options, "progress", True),
    }
    if options.frames is not None:
        kwargs["frames"] = int(options.frames)
    if getattr(options, "weights", None) is not None:
        kwargs["weights"] = _weights_file(options.weights)
    run_demo(options.out_dir, **kwargs)
    return 0


def _weights_file(weights: str) -> str:
    """``memix demo --weights``: a shipped name becomes its file; a path must exist."""
    import os

    from memix.errors import InputError

    from memix_cut3r.named_weights import NAMED_WEIGHTS, resolve_weights

    path = resolve_weights(weights) or weights
    if not os.path.isfile(path):
        raise InputError(
            f"memix demo cut3r: --weights {weights}: no such file, nor a shipped name "
            f"(shipped: {', '.join(NAMED_WEIGHTS)})"
        )
    return path
