"""``memix demo``: pick a registered demo and run it.

Demos are registered through the ``register_demos`` hook (see :mod:`memix.hookspecs`). The
built-in ``toy`` demo runs every base preset on the CPU toy model; a backbone plugin such as
``memix-plugin-cut3r`` registers a demo that reconstructs a synthetic stream with real
weights. Without a name, ``memix demo`` prefers a plugin's demo over the toy one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from memix.errors import InputError, MemixError
from memix.output_paths import check_out_dir, missing_folders, remove_empty


@dataclass(frozen=True)
class DemoOptions:
    """What ``memix demo`` passes to a demo.

    Attributes:
        out_dir: folder for the demo's files (tables, plots, reconstructions); created if
            missing (and removed again, with the parents made for it, if the demo fails or
            refuses its options before writing anything there).
        frames: stream length; ``None`` lets the demo choose its default.
        seed: seed of everything random in the demo (the synthetic stream included).
        threads: torch threads (``memix demo --threads``, default 1 as for run / eval / bench).
        progress: progress bars on stderr (off under ``--no-progress``; only on a terminal).
        weights: the backbone's weights, a shipped name or a file (``memix demo --weights``);
            ``None`` lets the demo choose. A demo that has no weights refuses any.
    """

    out_dir: Path
    frames: int | None = None
    seed: int = 0
    threads: int = 1
    progress: bool = True
    weights: str | None = None


def demo_names() -> list[str]:
    """Registered demos, the preferred default first (plugins' demos before ``builtins``)."""
    from memix.registry import get_registries

    demos = get_registries().demos
    names = demos.names()
    return sorted(names, key=lambda n: (demos.origin(n) == "builtins", n))


def run_demo(name: str | None, options: DemoOptions) -> int:
    """Run the demo ``name`` (default: the preferred one) and return its exit status."""
    from memix.registry import get_registries

    if options.frames is not None and options.frames < 1:
        raise MemixError(f"memix demo: --frames must be at least 1, got {options.frames}")
    names = demo_names()
    if not names:
        raise MemixError("memix demo: no demo is registered (is memix installed correctly?)")
    chosen = name or names[0]
    run = get_registries().demos.get(chosen)
    new_folders = missing_folders(options.out_dir)
    try:
        try:
            check_out_dir(options.out_dir)
        except InputError as exc:
            raise MemixError(f"memix demo: {exc}") from None
        status = int(run(options))
    except BaseException:  # a demo refusing its options (or failing) leaves no new empty folder
        remove_empty(new_folders)
        raise
    if status != 0:
        remove_empty(new_folders)
    return status
