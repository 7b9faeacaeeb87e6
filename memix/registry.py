"""Component registries: one generic :class:`Registry` for every kind.

Kinds and the hook that fills each registry:

=============  ===================  ================================================
attribute      hook                 what a target resolves to
=============  ===================  ================================================
backbones      register_backbones   a :class:`memix.adapter.BackboneAdapter` subclass
scores         register_scores      a score class
partitions     register_partitions  a partition class
selectors      register_selectors   a selector class
gates          register_gates       a gate class
writers        register_writers     a writer class
demos          register_demos       a demo function
run_specs      register_run_specs   the path of a run spec YAML file (memix.run_spec)
=============  ===================  ================================================

Components are checked against their kind's protocol (:mod:`memix.protocols`) when
:func:`memix.policy.build_components` builds them; the error names the registering plugin.

Targets are usually lazy ``"package.module:Attr"`` strings, imported on the first
:meth:`Registry.get` and cached. Nothing here imports torch.
"""

from __future__ import annotations

import difflib
import importlib
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from memix.errors import (
    ComponentImportError,
    DuplicateComponentError,
    ReservedComponentError,
    UnknownComponentError,
)
from memix.plugins import MemixPluginManager, is_interrupt
from memix.plugins import get_plugin_manager as _get_plugin_manager

T = TypeVar("T")

KINDS: dict[str, tuple[str, str]] = {
    # attribute: (singular kind, hook name)
    "backbones": ("backbone", "register_backbones"),
    "scores": ("score", "register_scores"),
    "partitions": ("partition", "register_partitions"),
    "selectors": ("selector", "register_selectors"),
    "gates": ("gate", "register_gates"),
    "writers": ("writer", "register_writers"),
    "demos": ("demo", "register_demos"),
    "run_specs": ("run spec", "register_run_specs"),
}
"""Registry attribute name → (singular kind used in messages and policies, hook name)."""

SINGULAR_TO_ATTR = {singular: attr for attr, (singular, _) in KINDS.items()}


def import_target(target: str) -> Any:
    """Import ``"package.module:Attr.sub"`` and return the attribute.

    Raises:
        ComponentImportError: malformed string, module not importable, or attribute missing.
    """
    module_name, sep, attr = target.partition(":")
    if not sep or not module_name or not attr:
        raise ComponentImportError(
            f"bad component target {target!r}: expected 'package.module:Attr'"
        )
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ComponentImportError(
            f"cannot import module {module_name!r} for target {target!r}: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as exc:
            raise ComponentImportError(
                f"module {module_name!r} has no attribute {attr!r} (target {target!r})"
            ) from exc
    return obj


@dataclass
class Entry:
    """One registered component.

    Attributes:
        name: its registry name.
        target: the ``"module:attr"`` string or the object as registered.
        plugin: the plugin that registered it.
    """

    name: str
    target: Any
    plugin: str

    @property
    def lazy(self) -> bool:
        """True if the target is a not-yet-imported string."""
        return isinstance(self.target, str)

    def describe_target(self) -> str:
        """The target as ``module:qualname`` text."""
        if isinstance(self.target, str):
            return self.target
        module = getattr(self.target, "__module__", "?")
        return f"{module}:{getattr(self.target, '__qualname__', repr(self.target))}"


class Registry(Generic[T]):
    """Named components of one kind.

    Args:
        kind: the singular kind used in messages (``"selector"``).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry] = {}
        self._cache: dict[str, T] = {}
        self._conflicts: dict[str, DuplicateComponentError] = {}
        self._lock = threading.Lock()

    def register(self, name: str, target: T | str, *, plugin: str) -> None:
        """Add ``name`` → ``target`` on behalf of ``plugin``.

        Raises:
            DuplicateComponentError: ``name`` is already registered (by this or another
                plugin); the message names both plugins.
            ValueError: ``name`` is empty or not a string, or ``target`` is an empty string.
        """
        if not isinstance(name, str) or not name.strip() or name != name.strip():
            raise ValueError(f"{self.kind} names must be non-empty strings, got {name!r}")
        if isinstance(target, str) and ":" not in target:
            raise ValueError(
                f"{self.kind} {name!r}: target {target!r} must look like 'package.module:Attr'"
            )
        if name in self._conflicts:
            raise self._conflicts[name]
        if name in self._entries:
            raise DuplicateComponentError(self.kind, name, self._entries[name].plugin, plugin)
        self._entries[name] = Entry(name, target, plugin)

    def mark_conflict(self, error: DuplicateComponentError) -> None:
        """Poison ``error.name``: neither plugin wins, :meth:`get` raises ``error``."""
        self._entries.pop(error.name, None)
        self._cache.pop(error.name, None)
        self._conflicts[error.name] = error

    def _unknown(self, name: str) -> UnknownComponentError:
        valid = self.names()
        return UnknownComponentError(
            self.kind, name, valid, difflib.get_close_matches(name, valid, n=3, cutoff=0.6)
        )

    def entry(self, name: str) -> Entry:
        """The :class:`Entry` for ``name`` (nothing is imported)."""
        if name in self._conflicts:
            raise self._conflicts[name]
        try:
            return self._entries[name]
        except KeyError:
            raise self._unknown(name) from None

    def get(self, name: str) -> T:
        """The component registered as ``name``, importing a lazy target on first use.

        Raises:
            UnknownComponentError: no such name (the message lists valid names and close
                matches).
            DuplicateComponentError: two plugins registered ``name``.
            ComponentImportError: the target cannot be imported.
        """
        if not isinstance(name, str):
            raise self._unknown(repr(name))
        cached = self._cache.get(name)
        if cached is not None:
            return cached
        entry = self.entry(name)
        with self._lock:
            if name not in self._cache:
                obj = import_target(entry.target) if entry.lazy else entry.target
                self._cache[name] = obj
            return self._cache[name]

    def params_model(self, name: str) -> Any:
        """The component's ``Params`` pydantic model class, or None if it has none."""
        return getattr(self.get(name), "Params", None)

    def names(self) -> list[str]:
        """Registered names, sorted (conflicted names excluded)."""
        return sorted(self._entries)

    def conflicts_by_name(self) -> dict[str, DuplicateComponentError]:
        """{name: error} of the names two plugins registered."""
        return dict(self._conflicts)

    def conflicts(self) -> list[DuplicateComponentError]:
        """Names two plugins registered, as their errors."""
        return list(self._conflicts.values())

    def origin(self, name: str) -> str:
        """The plugin that registered ``name``."""
        return self.entry(name).plugin

    def by_plugin(self, plugin: str) -> list[str]:
        """Names registered by ``plugin``, sorted."""
        return sorted(n for n, e in self._entries.items() if e.plugin == plugin)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, names={self.names()})"


@dataclass(frozen=True)
class RegistrationError:
    """A problem met while filling the registries (also recorded on the plugin manager).

    Attributes:
        plugin: the plugin whose hook implementation failed or conflicted.
        hook: the hook name.
        error: the exception.
    """

    plugin: str
    hook: str
    error: BaseException


class Registries:
    """All component registries of one plugin manager.

    Attributes:
        backbones, scores, partitions, selectors, gates, writers: one :class:`Registry` each.
        errors: :class:`RegistrationError` list (hook exceptions, duplicate names).
    """

    backbones: Registry[Any]
    scores: Registry[Any]
    partitions: Registry[Any]
    selectors: Registry[Any]
    gates: Registry[Any]
    writers: Registry[Any]
    demos: Registry[Any]
    run_specs: Registry[Any]

    def __init__(self) -> None:
        for attr, (singular, _) in KINDS.items():
            setattr(self, attr, Registry(singular))
        self.errors: list[RegistrationError] = []

    def kind(self, kind: str) -> Registry[Any]:
        """The registry for ``kind``, singular (``"score"``) or plural (``"scores"``)."""
        attr = kind if kind in KINDS else SINGULAR_TO_ATTR.get(kind)
        if attr is None:
            valid = sorted(SINGULAR_TO_ATTR)
            raise UnknownComponentError(
                "component kind", kind, valid, difflib.get_close_matches(kind, valid, n=3)
            )
        return getattr(self, attr)

    def items(self) -> Iterator[tuple[str, Registry[Any]]]:
        """(attribute name, registry) pairs in :data:`KINDS` order."""
        for attr in KINDS:
            yield attr, getattr(self, attr)

    def components_of(self, plugin: str) -> dict[str, list[str]]:
        """{attribute name: names} registered by ``plugin`` (kinds with none omitted)."""
        out = {attr: reg.by_plugin(plugin) for attr, reg in self.items()}
        return {attr: names for attr, names in out.items() if names}

    @classmethod
    def from_plugin_manager(cls, pm: MemixPluginManager) -> Registries:
        """Fill fresh registries by calling every ``register_*`` hook, one plugin at a time.

        Each plugin's implementation is called separately with a ``register`` callback bound
        to that plugin's name, so every entry knows its origin. An exception inside one
        implementation is recorded (``pm.record_failure``; fatal in strict mode) and the
        other plugins still register. The core plugins register first
        (:meth:`~memix.plugins.MemixPluginManager.core_first`). A name clash is recorded as the
        failure of the plugin that came second, and its component stays reachable under the
        namespaced name ``"<plugin>:<name>"``. A core name always wins (a plugin registering
        ``dot`` or ``toy`` cannot break the presets); between two other plugins neither wins:
        :meth:`Registry.get` of the plain name raises :class:`DuplicateComponentError` naming
        both, and both are reachable namespaced.
        """
        regs = cls()
        for attr, (_, hook_name) in KINDS.items():
            registry: Registry[Any] = getattr(regs, attr)
            for impl in pm.core_first(getattr(pm.hook, hook_name).get_hookimpls()):
                plugin = impl.plugin_name

                def register(
                    name: str,
                    target: Any,
                    /,
                    _plugin: str = plugin,
                    _reg: Registry[Any] = registry,
                    _hook: str = hook_name,
                ) -> None:
                    try:
                        _reg.register(name, target, plugin=_plugin)
                    except DuplicateComponentError as exc:
                        if exc.first_plugin == exc.second_plugin:
                            raise  # a plugin's own double registration: its bug, its failure
                        error = _resolve_clash(pm, _reg, exc, name, target, _plugin)
                        regs.errors.append(RegistrationError(_plugin, _hook, error))
                        pm.record_failure(
                            _plugin,
                            f"hook {_hook}",
                            error,
                            consequence=f"its {_reg.kind} {name!r} stays reachable "
                            f"as {namespaced(_plugin, name)!r}; its other registrations stand",
                        )

                kwargs: dict[str, Callable[..., None]] = {"register": register}
                try:
                    impl.function(**{a: kwargs[a] for a in impl.argnames if a in kwargs})
                except BaseException as exc:  # sys.exit() in a hook is that plugin's failure
                    if is_interrupt(exc):
                        raise  # Ctrl-C, or strict mode: already recorded
                    regs.errors.append(RegistrationError(plugin, hook_name, exc))
                    pm.record_failure(plugin, f"hook {hook_name}", exc)
        return regs


def namespaced(plugin: str, name: str) -> str:
    """The name a clashing plugin's component stays reachable under: ``"<plugin>:<name>"``."""
    return f"{plugin}:{name}"


def _resolve_clash(
    pm: MemixPluginManager,
    registry: Registry[Any],
    exc: DuplicateComponentError,
    name: str,
    target: Any,
    plugin: str,
) -> DuplicateComponentError:
    """Settle ``plugin``'s clash on ``name`` (see :meth:`Registries.from_plugin_manager`);
    returns the error to record as ``plugin``'s failure."""
    first = exc.first_plugin
    if pm.is_core(first):
        registry.register(namespaced(plugin, name), target, plugin=plugin)
        return ReservedComponentError(registry.kind, name, first, plugin)
    if name not in registry.conflicts_by_name():  # the first clash: the first owner namespaced
        owner = registry.entry(name)
        registry.register(namespaced(first, name), owner.target, plugin=first)
        registry.mark_conflict(exc)
    registry.register(namespaced(plugin, name), target, plugin=plugin)
    return exc


_lock = threading.Lock()
_registries: Registries | None = None
_registries_pm: MemixPluginManager | None = None


def get_registries() -> Registries:
    """The process-wide registries, built from :func:`memix.plugins.get_plugin_manager`.

    Rebuilt when that manager is replaced (:func:`memix.plugins.reset_plugin_manager`)."""
    global _registries, _registries_pm
    pm = _get_plugin_manager()
    with _lock:
        if _registries is None or _registries_pm is not pm:
            _registries = Registries.from_plugin_manager(pm)
            _registries_pm = pm
        return _registries


def reset_registries() -> None:
    """Forget the process-wide registries (they are rebuilt on the next access)."""
    global _registries, _registries_pm
    with _lock:
        _registries = None
        _registries_pm = None
