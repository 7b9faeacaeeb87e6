"""The memix plugin contract: pluggy hook specifications (project name ``"memix"``).

A plugin is a module (or object) whose functions are marked with :data:`memix.hookimpl`
and whose distribution declares it in the ``memix`` entry-point group::

    # pyproject.toml of memix-plugin-foo
    [project.entry-points.memix]
    foo = "memix_foo.plugin"

    # memix_foo/plugin.py
    import memix

    @memix.hookimpl
    def register_scores(register):
        register("foo_score", "memix_foo.scores:FooScore")

Rules that hold for every hook below:

* **When.** ``register_*`` hooks are called once per process, the first time the registries
  are needed (:func:`memix.registry.get_registries`), or once per
  :meth:`memix.registry.Registries.from_plugin_manager` call. ``register_commands`` is called
  once when the ``memix`` CLI builds its parser. Nothing goes through pluggy per frame.
* **What to return.** Nothing (``None``). Register through the callback you are given.
* **Ordering.** Never rely on it. Each plugin's implementation is called separately, in the
  order the plugins were registered (built-ins first); a name two plugins register is a
  conflict that neither wins (:class:`memix.errors.DuplicateComponentError` names both).
* **Cheap.** Registration must not import torch or a backbone: pass a lazy
  ``"package.module:Attr"`` string; it is imported on first use. A plugin module itself must
  be cheap to import for the same reason (``memix plugins`` and ``memix policy validate``
  must work on a machine where CUDA or a backbone is broken).
* **Failures.** An exception raised inside a hook is reported as that plugin's failure
  (``memix plugins`` lists it, a warning is emitted) and the plugin's other registrations
  are kept; with ``MEMIX_STRICT_PLUGINS=1`` it is fatal.
* **Arguments.** Implementations may accept a subset of the documented arguments. New
  arguments are only ever added (specs evolve additively), so accept only what you use.

The ``register`` callback has the signature of :class:`RegisterFn`. What a registered class
must provide is written once, in :mod:`memix.protocols` (one protocol per kind); a component
is checked against it when built, and a missing or mistyped member is an error naming the
member and the plugin.
"""

from __future__ import annotations

import argparse
from typing import Any, Protocol

import pluggy

PROJECT_NAME = "memix"
"""The pluggy project name; markers and the plugin manager must all use it."""

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
"""Marker for hook specifications (used only in this module)."""

hookimpl = pluggy.HookimplMarker(PROJECT_NAME)
"""Marker for hook implementations in plugins; re-exported as :data:`memix.hookimpl`."""


class RegisterFn(Protocol):
    """The callback every ``register_*`` hook receives.

    ``register(name, target)``:

    Args:
        name: the registry name, short lower_snake (``"bottom_k"``). A plugin that must
            shadow a built-in namespaces it (``"myplugin/bottom_k"``).
        target: a ``"package.module:Attr"`` string (preferred: imported lazily on first use)
            or the object itself.

    Raises:
        DuplicateComponentError: the same plugin registered ``name`` twice for this kind.
    """

    def __call__(self, name: str, target: Any, /) -> None: ...


@hookspec
def register_backbones(register: RegisterFn) -> None:
    """Register backbone adapters: :class:`memix.adapter.BackboneAdapter` subclasses
    implementing :class:`memix.protocols.Backbone` (their constructor's keyword arguments are
    the hook-file options a run spec's ``backbone.adapter`` sets).

    Call ``register("name", "package.module:AdapterClass")`` once per backbone. The name is
    what ``--backbone`` and policy files use; it should equal the adapter's ``name``.

    .. versionadded:: 0.1
    """


@hookspec
def register_scores(register: RegisterFn) -> None:
    """Register score components: classes implementing :class:`memix.protocols.Score`.

    .. versionadded:: 0.1
    """


@hookspec
def register_partitions(register: RegisterFn) -> None:
    """Register partitions: classes implementing :class:`memix.protocols.Partition`.

    .. versionadded:: 0.1
    """


@hookspec
def register_selectors(register: RegisterFn) -> None:
    """Register selectors: classes implementing :class:`memix.protocols.Selector`.

    .. versionadded:: 0.1
    """


@hookspec
def register_gates(register: RegisterFn) -> None:
    """Register gates: classes implementing :class:`memix.protocols.Gate`.

    .. versionadded:: 0.1
    """


@hookspec
def register_writers(register: RegisterFn) -> None:
    """Register write-back modes: classes implementing :class:`memix.protocols.Writer`.

    A writer decides at which adapter points (state-decoder layers, commit) the state is
    blended and which pair; ``single`` and ``per_layer`` are ordinary implementations.

    .. versionadded:: 0.1
    """


@hookspec
def register_run_specs(register: RegisterFn) -> None:
    """Register run specs (:mod:`memix.run_spec`): ``register("name", "pkg.module:PATH")``
    where the target is the path (``str`` or ``pathlib.Path``) of a spec YAML file.

    ``memix run/eval/bench --spec NAME`` and the Reconstruction environment accept the name.

    .. versionadded:: 0.2
    """


@hookspec
def register_demos(register: RegisterFn) -> None:
    """Register demos for ``memix demo``: ``run(options: memix.demo.DemoOptions) -> int``.

    A demo is the main job of a backbone on the embedded default data: it must run on a fresh
    CPU-only machine in a few minutes, print what it measured and write its files under
    ``options.out_dir`` (created before the demo runs; removed again if the demo raises or
    returns a non-zero status and leaves it empty, so a demo that refuses its options can
    simply raise). ``memix demo`` runs the demo named on its command line, else the
    first one registered by a plugin other than ``builtins`` (whose ``toy`` demo is the
    fallback).

    .. versionadded:: 0.1
    """


@hookspec
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``memix`` CLI subcommands.

    For each command: ``p = subparsers.add_parser("name", help="...")``, add arguments, then
    ``p.set_defaults(func=run)`` where ``run(args: argparse.Namespace) -> int`` returns the
    exit status. Import heavy modules (torch, a backbone) inside ``run``, never at
    registration. Raise a :class:`memix.errors.MemixError` subclass for user errors: the CLI
    prints its message without a traceback and exits with status 2. A command name that is
    already taken is reported as this plugin's failure and the command is skipped.

    .. versionadded:: 0.1
    """
