"""Registration only: cheap to import (no torch)."""

import memix


@memix.hookimpl
def register_scores(register: memix.hookspecs.RegisterFn) -> None:
    register("state_delta", "memix_state_delta.score:StateDeltaScore")
