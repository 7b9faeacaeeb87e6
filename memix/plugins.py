"""Plugin discovery and loading for memix (pluggy, entry-point group ``memix``).

memix owns the entry-point loop instead of calling pluggy's ``load_setuptools_entrypoints``:
that function aborts the whole load on the first plugin that fails to import and silently
drops duplicate entry-point names. Here each entry point is loaded on its own; a failure is
recorded (:class:`PluginFailure`: plugin name, distribution, exception), reported as a
:class:`MemixPluginWarning`, and skipped. Anything plugin code raises counts, ``SystemExit``
included (only ``KeyboardInterrupt`` gets through). memix's own plugins (``builtins`` and the
other entry points of its distribution, :meth:`MemixPluginManager.is_core`) register their
components and commands first, so their names win over any third-party plugin's.

Environment variables:

* ``MEMIX_STRICT_PLUGINS=1``: any plugin failure raises :class:`memix.errors.PluginLoadError`.
* ``MEMIX_DISABLE_PLUGINS=a,b``: block plugins by entry-point name (``pm.set_blocked``).
  The built-in plugin (``builtins``) cannot be disabled.
* ``MEMIX_PLUGIN_MODULES=name=module[:attr],...``: register modules as plugins without
  installing a distribution (a development convenience).

Loading plugins imports only the plugin modules, never torch or a backbone: components are
registered as lazy ``"module:attr"`` strings (see :mod:`memix.hookspecs`).
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import os
import threading
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import pluggy

from memix import hookspecs
from memix.errors import PluginLoadError

ENTRY_POINT_GROUP = "memix"
BUILTINS_NAME = "builtins"
BUILTINS_MODULE = "memix.builtins"
STRICT_ENV = "MEMIX_STRICT_PLUGINS"
DISABLE_ENV = "MEMIX_DISABLE_PLUGINS"
MODULES_ENV = "MEMIX_PLUGIN_MODULES"


class MemixPluginWarning(UserWarning):
    """Emitted once per plugin failure when not in strict mode."""


@dataclass(frozen=True)
class PluginFailure:
    """One plugin that failed to load or whose hook raised.

    Attributes:
        name: the plugin (entry-point) name.
        distribution: the distribution that declared it, if known.
        version: that distribution's version, if known.
        stage: where it failed: ``"import"``, ``"register"`` (hook validation), or
            ``"hook <hook name>"`` (an exception inside a hook implementation).
        error: ``"ExceptionType: message"``.
        exception: the exception object (not part of equality).
    """

    name: str
    distribution: str | None
    version: str | None
    stage: str
    error: str
    exception: BaseException | None = field(default=None, compare=False, repr=False)

    def describe(self) -> str:
        """One line: ``plugin 'x' (dist 1.0) failed at import: ModuleNotFoundError: ...``."""
        dist = f" (distribution {self.distribution} {self.version or ''})".replace(" )", ")")
        if self.distribution is None:
            dist = ""
        return f"plugin {self.name!r}{dist} failed at {self.stage}: {self.error}"


@dataclass(frozen=True)
class PluginRecord:
    """A successfully registered plugin.

    Attributes:
        name: the plugin name it is registered under in the plugin manager.
        module: the import path it came from (``"memix.builtins"``).
        distribution: its distribution name, or None (built-in fallback, dev module).
        version: its distribution's version, or None.
    """

    name: str
    module: str
    distribution: str | None
    version: str | None


def strict_mode() -> bool:
    """True when ``MEMIX_STRICT_PLUGINS`` is set to a true value (``1``, ``true``, ``yes``)."""
    return os.environ.get(STRICT_ENV, "").strip().lower() in {"1", "true", "yes", "on"}


def _split_names(value: str | None) -> list[str]:
    return [part.strip() for part in (value or "").split(",") if part.strip()]


def disabled_plugins() -> list[str]:
    """Plugin names listed in ``MEMIX_DISABLE_PLUGINS`` (comma-separated)."""
    return _split_names(os.environ.get(DISABLE_ENV))


def _format_exc(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def is_interrupt(exc: BaseException) -> bool:
    """True for what must never be swallowed as a plugin failure: Ctrl-C (``KeyboardInterrupt``)
    and strict mode's own :class:`PluginLoadError`. Everything else a plugin raises while it is
    imported or its hooks run — ``SystemExit`` from a ``sys.exit()`` included — is recorded as
    that plugin's failure."""
    return isinstance(exc, (KeyboardInterrupt, PluginLoadError))


class MemixPluginManager(pluggy.PluginManager):
    """A :class:`pluggy.PluginManager` for project ``"memix"`` that records what happened.

    Attributes:
        failures: every :class:`PluginFailure`, in the order they happened.
        records: registered plugins by name (:class:`PluginRecord`).
        disabled: plugin names blocked by ``MEMIX_DISABLE_PLUGINS`` or ``disabled=``.
        strict: whether a failure raises :class:`PluginLoadError` instead of warning.
    """

    def __init__(self, *, strict: bool | None = None) -> None:
        super().__init__(hookspecs.PROJECT_NAME)
        self.add_hookspecs(hookspecs)
        self.strict = strict_mode() if strict is None else strict
        self.failures: list[PluginFailure] = []
        self.records: dict[str, PluginRecord] = {}
        self.disabled: list[str] = []

    # ---- failures -------------------------------------------------------------------

    def record_failure(
        self,
        name: str,
        stage: str,
        exc: BaseException,
        *,
        distribution: str | None = None,
        version: str | None = None,
        consequence: str = "the plugin was skipped",
    ) -> PluginFailure:
        """Record a failure; warn (saying ``consequence``: what became of the plugin), or raise
        :class:`PluginLoadError` in strict mode."""
        record = self.records.get(name)
        if record is not None and distribution is None:
            distribution, version = record.distribution, record.version
        failure = PluginFailure(name, distribution, version, stage, _format_exc(exc), exc)
        self.failures.append(failure)
        if self.strict:
            raise PluginLoadError(
                f"{failure.describe()} (MEMIX_STRICT_PLUGINS is set; unset it to skip the "
                "plugin with a warning instead)"
            ) from exc
        warnings.warn(
            f"memix: {failure.describe()}; {consequence}. Run `memix plugins` for "
            f"details; set {STRICT_ENV}=1 to make this fatal.",
            MemixPluginWarning,
            stacklevel=3,
        )
        return failure

    # ---- core plugins -----------------------------------------------------------------

    def is_core(self, name: str) -> bool:
        """True for memix's own plugins: ``builtins`` and the entry points of the distribution
        that provides it (``stream``, ``evaluation``, ``conformance``, ``scaffold``). Their
        component names and commands win over any other plugin's."""
        if name == BUILTINS_NAME:
            return True
        core = self.records.get(BUILTINS_NAME)
        record = self.records.get(name)
        return (
            core is not None
            and record is not None
            and core.distribution is not None
            and record.distribution == core.distribution
        )

    def core_first(self, impls: Iterable[Any]) -> list[Any]:
        """Hook implementations with the core plugins' first (otherwise in pluggy's order), so
        a third-party plugin meets the core's names already taken, never the reverse."""
        impls = list(impls)
        return sorted(impls, key=lambda impl: not self.is_core(impl.plugin_name))

    # ---- registration ---------------------------------------------------------------

    def block(self, names: Iterable[str]) -> None:
        """Block plugins by name (the built-in plugin excepted, with a warning)."""
        for name in names:
            if name == BUILTINS_NAME:
                warnings.warn(
                    "memix: the built-in plugin 'builtins' cannot be disabled; ignoring it in "
                    f"{DISABLE_ENV}",
                    MemixPluginWarning,
                    stacklevel=2,
                )
                continue
            if name not in self.disabled:
                self.disabled.append(name)
            self.set_blocked(name)

    def add_plugin(
        self,
        plugin: Any,
        name: str,
        *,
        module: str | None = None,
        distribution: str | None = None,
        version: str | None = None,
    ) -> bool:
        """Register one plugin object, validate its hooks, and record it.

        An implementation of a hook that has no spec (a misspelt hook name) fails this
        plugin: it is unregistered again and recorded as a failure at stage ``"register"``.

        Returns:
            True if the plugin is now registered; False if it was blocked or failed.
        """
        if self.is_blocked(name):
            return False
        try:
            self.register(plugin, name=name)
        except BaseException as exc:
            if is_interrupt(exc):
                raise
            self.record_failure(name, "register", exc, distribution=distribution, version=version)
            return False
        try:
            self.check_pending()
        except BaseException as exc:
            if is_interrupt(exc):
                raise
            self.unregister(name=name)
            self.record_failure(name, "register", exc, distribution=distribution, version=version)
            return False
        module_name = module or getattr(plugin, "__name__", type(plugin).__name__)
        self.records[name] = PluginRecord(name, module_name, distribution, version)
        return True

    def add_builtins(self) -> None:
        """Register :mod:`memix.builtins` under the name ``"builtins"`` (dogfooding)."""
        if self.has_plugin(BUILTINS_NAME):
            return
        module = importlib.import_module(BUILTINS_MODULE)
        try:
            dist = md.distribution("memix")
            distribution, version = dist.metadata["Name"], dist.version
        except md.PackageNotFoundError:  # running from a source tree
            distribution, version = None, None
        self.add_plugin(
            module,
            BUILTINS_NAME,
            module=BUILTINS_MODULE,
            distribution=distribution,
            version=version,
        )

    def load_entry_points(
        self, group: str = ENTRY_POINT_GROUP, entry_points: Iterable[md.EntryPoint] | None = None
    ) -> int:
        """Load every entry point of ``group``, one at a time.

        An entry point that fails to import is recorded and skipped; so is a second
        distribution declaring an entry-point name that is already taken (pluggy would drop
        it silently). Entry points named like an already registered plugin of the same
        distribution (``builtins``) are skipped quietly.

        Args:
            group: the entry-point group.
            entry_points: the entry points to load (tests); default: the installed ones.

        Returns:
            The number of plugins registered.
        """
        eps = list(md.entry_points(group=group) if entry_points is None else entry_points)
        count = 0
        for ep in eps:
            dist = getattr(ep, "dist", None)
            distribution = dist.metadata["Name"] if dist is not None else None
            version = dist.version if dist is not None else None
            if self.is_blocked(ep.name):
                continue
            if self.has_plugin(ep.name):
                existing = self.records.get(ep.name)
                if existing is not None and existing.distribution == distribution:
                    continue  # e.g. `builtins`, registered first by add_builtins()
                owner = existing.distribution if existing is not None else "another source"
                self.record_failure(
                    ep.name,
                    "import",
                    RuntimeError(
                        f"entry-point name {ep.name!r} is already taken by {owner}; "
                        f"{ep.value!r} was not loaded"
                    ),
                    distribution=distribution,
                    version=version,
                )
                continue
            try:
                plugin = ep.load()
            except BaseException as exc:  # sys.exit() in a plugin must not end memix
                if is_interrupt(exc):
                    raise
                self.record_failure(
                    ep.name, "import", exc, distribution=distribution, version=version
                )
                continue
            if self.add_plugin(
                plugin, ep.name, module=ep.value, distribution=distribution, version=version
            ):
                count += 1
        return count

    def load_dev_modules(self, spec: str | None = None) -> int:
        """Register ``name=module[:attr]`` pairs (default: from ``MEMIX_PLUGIN_MODULES``)."""
        spec = os.environ.get(MODULES_ENV) if spec is None else spec
        count = 0
        for item in _split_names(spec):
            name, _, target = item.partition("=")
            name, target = name.strip(), target.strip()
            if not name or not target:
                self.record_failure(
                    item or "?",
                    "import",
                    ValueError(f"{MODULES_ENV} entries look like name=module[:attr], got {item!r}"),
                )
                continue
            if self.is_blocked(name):
                continue
            module_name, _, attr = target.partition(":")
            try:
                plugin: Any = importlib.import_module(module_name)
                for part in filter(None, attr.split(".")):
                    plugin = getattr(plugin, part)
            except BaseException as exc:
                if is_interrupt(exc):
                    raise
                self.record_failure(name, "import", exc)
                continue
            if self.add_plugin(plugin, name, module=target):
                count += 1
        return count


def create_plugin_manager(
    *,
    builtins: bool = True,
    entry_points: bool | Iterable[md.EntryPoint] = True,
    dev_modules: bool = True,
    strict: bool | None = None,
    disabled: Iterable[str] | None = None,
) -> MemixPluginManager:
    """Build a fresh plugin manager (no global state; tests use this).

    Args:
        builtins: register :mod:`memix.builtins` first.
        entry_points: True: load the installed ``memix`` entry points; False: none; an
            iterable: exactly these entry points.
        dev_modules: honour ``MEMIX_PLUGIN_MODULES``.
        strict: fatal failures; default from ``MEMIX_STRICT_PLUGINS``.
        disabled: plugin names to block; default from ``MEMIX_DISABLE_PLUGINS``.
    """
    pm = MemixPluginManager(strict=strict)
    pm.block(disabled_plugins() if disabled is None else disabled)
    if builtins:
        pm.add_builtins()
    if entry_points is True:
        pm.load_entry_points()
    elif entry_points is not False:
        pm.load_entry_points(entry_points=entry_points)
    if dev_modules:
        pm.load_dev_modules()
    return pm


_lock = threading.Lock()
_plugin_manager: MemixPluginManager | None = None


def get_plugin_manager() -> MemixPluginManager:
    """The process-wide plugin manager, created (and plugins loaded) on first call."""
    global _plugin_manager
    with _lock:
        if _plugin_manager is None:
            _plugin_manager = create_plugin_manager()
        return _plugin_manager


def reset_plugin_manager() -> None:
    """Forget the process-wide plugin manager (tests, after env changes).

    The process-wide registries follow: :func:`memix.registry.get_registries` rebuilds them
    for the new manager on its next call (this module does not import the registry, which
    sits above it)."""
    global _plugin_manager
    with _lock:
        _plugin_manager = None
