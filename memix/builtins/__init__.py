"""memix's built-in components, registered through the same hooks as any plugin.

This module is the plugin registered as ``builtins`` (entry point
``builtins = "memix.builtins"``). Every target is a lazy ``"module:attr"`` string, so
registering imports neither torch nor any component module. The semantics of each component
are defined in ``docs/method.md``; the classes live in the sibling modules.
"""

from __future__ import annotations

from memix.hookspecs import RegisterFn, hookimpl

SCORES = {
    "dot": "memix.builtins.scores:DotScore",
    "cos": "memix.builtins.scores:CosScore",
    "attn": "memix.builtins.scores:AttnScore",
}
PARTITIONS = {
    "contiguous": "memix.builtins.partitions:ContiguousPartition",
    "grid": "memix.builtins.partitions:GridPartition",
}
SELECTORS = {
    "bottom_k": "memix.builtins.selectors:BottomKSelector",
    "top_k": "memix.builtins.selectors:TopKSelector",
    "random_k": "memix.builtins.selectors:RandomKSelector",
    "all": "memix.builtins.selectors:AllSelector",
    "none": "memix.builtins.selectors:NoneSelector",
}
GATES = {
    "none": "memix.builtins.gates:NoGate",
    "ttt3r": "memix.builtins.gates:Ttt3rGate",
    "ttsa3r": "memix.builtins.gates:Ttsa3rGate",
}
WRITERS = {
    "single": "memix.builtins.writers:SingleWriter",
    "per_layer": "memix.builtins.writers:PerLayerWriter",
}
BACKBONES = {
    "toy": "memix.testing.toy_adapter:ToyAdapter",
}
DEMOS = {
    "toy": "memix.demo_toy:run_demo",
}


def _register_all(register: RegisterFn, table: dict[str, str]) -> None:
    for name, target in table.items():
        register(name, target)


@hookimpl
def register_backbones(register: RegisterFn) -> None:
    """The CPU toy backbone from :mod:`memix.testing` (``toy``)."""
    _register_all(register, BACKBONES)


@hookimpl
def register_scores(register: RegisterFn) -> None:
    """``dot``, ``cos``, ``attn`` (docs/method.md §3.1)."""
    _register_all(register, SCORES)


@hookimpl
def register_partitions(register: RegisterFn) -> None:
    """``contiguous`` (torch.chunk semantics) and ``grid`` (2D blocks)."""
    _register_all(register, PARTITIONS)


@hookimpl
def register_selectors(register: RegisterFn) -> None:
    """``bottom_k``, ``top_k``, ``random_k``, ``all``, ``none``."""
    _register_all(register, SELECTORS)


@hookimpl
def register_gates(register: RegisterFn) -> None:
    """``none``, ``ttt3r``, ``ttsa3r`` (docs/method.md §4)."""
    _register_all(register, GATES)


@hookimpl
def register_writers(register: RegisterFn) -> None:
    """``single`` (commit point) and ``per_layer`` (inside every state-decoder layer)."""
    _register_all(register, WRITERS)


@hookimpl
def register_commands(subparsers) -> None:
    """``memix plugins``, ``memix policy ...``, ``memix demo``."""
    from memix.builtins import commands

    commands.register(subparsers)


@hookimpl
def register_demos(register: RegisterFn) -> None:
    """``toy``: every base preset on the toy model (the fallback of ``memix demo``)."""
    _register_all(register, DEMOS)
