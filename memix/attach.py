"""``memix.attach``: put an update policy on a live model instance, reversibly.

>>> handle = memix.attach(model, "ttt3r_memix")       # adapter auto-detected
>>> ...run the model as usual...
>>> handle.session.diagnostics.write_counts
>>> handle.detach()                                   # the model is exactly as before

The adapter (the backbone's hook file) installs the seams; the :class:`UpdateSession` decides
the writes. A model can carry one attachment at a time.

This module must stay cheap to import (no torch at import time): ``memix/__init__.py`` imports
:func:`attach` eagerly so that ``memix.attach`` is always the function, never this submodule.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, Any

from memix.adapter import SUPPORTED_ADAPTER_API_VERSIONS, BackboneAdapter
from memix.errors import MemixError

if TYPE_CHECKING:
    from torch import nn

    from memix.session import UpdateSession

__all__ = ["AlreadyAttachedError", "AttachError", "AttachHandle", "attach", "get_handle"]


class AttachError(MemixError, RuntimeError):
    """memix could not attach to a model (no adapter, wrong API version, ...)."""


class AlreadyAttachedError(AttachError):
    """The model already carries a memix attachment."""


_ATTACHED: weakref.WeakKeyDictionary[Any, AttachHandle] = weakref.WeakKeyDictionary()


class AttachHandle:
    """A live attachment. Use as a context manager or call :meth:`detach`.

    Attributes:
        model: the model instance.
        adapter: the :class:`~memix.adapter.BackboneAdapter` that installed the seams.
        session: the :class:`~memix.session.UpdateSession` driving the writes.
        policy: the resolved policy.
    """

    def __init__(
        self,
        model: nn.Module,
        adapter: BackboneAdapter,
        session: UpdateSession,
        policy: Any,
        removables: list[Any],
    ) -> None:
        self.model = model
        self.adapter = adapter
        self.session = session
        self.policy = policy
        self._removables = removables

    @property
    def attached(self) -> bool:
        """True until :meth:`detach`."""
        return _ATTACHED.get(self.model) is self

    @property
    def last_step(self) -> Any:
        """Shortcut for ``session.last_step``."""
        return self.session.last_step

    def snapshot_state(self) -> dict[str, dict[str, Any]]:
        """The attachment's per-stream state by snapshot namespace (:mod:`memix.snapshots`):
        ``session`` (the update session) and ``adapter`` (what the adapter's seams keep, e.g.
        a stream clock: every seam that implements ``snapshot_state()``)."""
        adapter: dict[str, Any] = {}
        for seam in self._stateful_seams():
            for k, v in seam.snapshot_state().items():
                if k in adapter:
                    raise AttachError(f"two seams of {self.adapter.name!r} snapshot {k!r}")
                adapter[k] = v
        return {"session": self.session.state_tensors(), "adapter": adapter}

    def restore_state(self, parts: dict[str, dict[str, Any]], device: Any = None) -> None:
        """Restore :meth:`snapshot_state`: the namespaces present in ``parts`` (the session
        checks its entries before it changes anything; each seam gets the ``adapter`` entries
        it snapshotted)."""
        if "session" in parts:
            self.session.load_state_tensors(parts["session"], device=device)
        adapter = parts.get("adapter", {})
        for seam in self._stateful_seams():
            mine = {k: adapter[k] for k in seam.snapshot_state() if k in adapter}
            if mine:
                seam.restore_state(mine)

    def _stateful_seams(self) -> list[Any]:
        return [r for r in self._removables if callable(getattr(r, "snapshot_state", None))]

    def detach(self) -> None:
        """Remove every seam (reverse install order); idempotent."""
        if not self.attached:
            return
        errors: list[BaseException] = []
        for r in reversed(self._removables):
            try:
                r.remove()
            except Exception as exc:  # keep removing the others
                errors.append(exc)
        self._removables = []
        del _ATTACHED[self.model]
        if errors:
            raise AttachError(f"detach: {len(errors)} seam(s) failed to remove: {errors[0]}")

    def __enter__(self) -> AttachHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.detach()

    def __repr__(self) -> str:
        state = "attached" if self.attached else "detached"
        name = getattr(self.policy, "name", None) or "policy"
        return f"<AttachHandle {self.adapter.name}:{name} {state}>"


def get_handle(model: Any) -> AttachHandle | None:
    """The live :class:`AttachHandle` of ``model``, or None."""
    return _ATTACHED.get(model)


def _resolve_policy(policy: Any, registries: Any) -> Any:
    from memix.policy import UpdatePolicy, load_policy

    if isinstance(policy, UpdatePolicy):
        return policy
    if policy is None:
        raise TypeError("attach: policy must be an UpdatePolicy, a preset name or a path")
    # a mapping or YAML text too, as documented (a dict used to fail deep in the session with
    # an AttributeError); anything else is load_policy's TypeError naming what is accepted
    return load_policy(policy, registries=registries)


def _resolve_adapter(model: Any, adapter: Any, registries: Any) -> BackboneAdapter:
    if isinstance(adapter, BackboneAdapter):
        return adapter
    if isinstance(adapter, type) and issubclass(adapter, BackboneAdapter):
        return adapter()
    if registries is None:
        from memix.registry import get_registries

        registries = get_registries()
    if isinstance(adapter, str):
        return registries.backbones.get(adapter)()
    if adapter is not None:
        raise TypeError(
            f"attach: adapter must be a BackboneAdapter, its class or a backbone name, got "
            f"{type(adapter).__name__}"
        )
    tried: list[str] = []
    for name in registries.backbones.names():
        try:
            candidate = registries.backbones.get(name)()
        except Exception:
            continue
        tried.append(name)
        try:
            if candidate.matches(model):
                return candidate
        except NotImplementedError:
            continue
    raise AttachError(
        f"attach: no registered backbone adapter matches a {type(model).__name__}; tried "
        f"{tried or 'none'}. Pass adapter=... explicitly or install the backbone's plugin."
    )


def attach(
    model: nn.Module,
    policy: Any,
    *,
    adapter: BackboneAdapter | type[BackboneAdapter] | str | None = None,
    record: bool = False,
    registries: Any = None,
    components: Any = None,
) -> AttachHandle:
    """Attach ``policy`` to ``model``.

    Args:
        model: the model instance (its class and source are never edited).
        policy: an :class:`memix.policy.UpdatePolicy`, a preset name, a YAML path or YAML text
            (anything :func:`memix.load_policy` accepts).
        adapter: the hook file to use (instance, class or registered backbone name); None →
            the first registered backbone whose ``matches(model)`` is True.
        record: keep per-frame masks and gates in ``session.diagnostics``.
        registries: registries to resolve components and adapters (default: process-wide).
        components: explicit component instances (skips building them from the policy).

    Returns:
        The :class:`AttachHandle`.

    Raises:
        AlreadyAttachedError: the model already carries an attachment.
        AttachError: no adapter matches, or it implements another adapter API version.
    """
    try:
        existing = _ATTACHED.get(model)
    except TypeError:  # "cannot create weak reference to 'X' object"
        raise TypeError(
            f"attach: model must be a model instance (a torch.nn.Module), got "
            f"{type(model).__name__}"
        ) from None
    if existing is not None:
        raise AlreadyAttachedError(
            f"this {type(model).__name__} already has memix attached ({existing!r}); call "
            "handle.detach() before attaching another policy"
        )
    resolved = _resolve_policy(policy, registries)
    ad = _resolve_adapter(model, adapter, registries)
    version = getattr(ad, "api_version", None)
    if version not in SUPPORTED_ADAPTER_API_VERSIONS:
        raise AttachError(
            f"adapter {ad.name!r} implements adapter API v{version}, this memix supports "
            f"{', '.join(f'v{v}' for v in SUPPORTED_ADAPTER_API_VERSIONS)}"
        )
    from memix.session import UpdateSession
    from memix.slots import check_slots, token_state_slot

    spec = ad.state_spec(model)
    slots = (
        check_slots(ad.state_slots(model), spec, ad.name)
        if version >= 2
        else (token_state_slot(spec),)
    )
    session = UpdateSession(resolved, spec, components, registries, record, slots=slots)
    removables = list(ad.install(model, session))
    handle = AttachHandle(model, ad, session, resolved, removables)
    _ATTACHED[model] = handle
    return handle
