"""Registration only: cheap to import (no torch)."""

import memix


@memix.hookimpl
def register_writers(register: memix.hookspecs.RegisterFn) -> None:
    register("last_layers", "memix_last_layers.writer:LastLayersWriter")
