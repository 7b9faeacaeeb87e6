"""memix hookimpls of the LatentMem plugin; imports neither torch nor latentmem."""

from __future__ import annotations

import memix


@memix.hookimpl
def register_backbones(register: memix.hookspecs.RegisterFn) -> None:
    """Register the ``latentmem`` backbone (lazy target)."""
    register("latentmem", "memix_latentmem.adapter:LatentMemAdapter")
