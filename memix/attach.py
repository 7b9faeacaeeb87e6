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

    def snapshot_pieces(self) -> dict[str, Any]:
        """The attachment's stateful pieces by snapshot namespace (:mod:`memix.snapshots`):
        ``adapter`` (every seam of the hook file that is a
        :class:`~memix.snapshots.Snapshottable`, e.g. CUT3R's stream clock, as one piece) and
        ``session`` (the update session). A driver adds its streamer as ``model`` and hands
        them to :func:`memix.snapshots.take` / :func:`memix.snapshots.restore`."""
        return {
            "adapter": _SeamStates(self.adapter.name, self._removables),
            "session": self.session,
        }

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


class _SeamStates:
    """The ``adapter`` namespace of a snapshot: the union of the entries of every seam that is
    a :class:`~memix.snapshots.Snapshottable` (each seam gets back the keys it gave)."""

    def __init__(self, adapter: str, removables: list[Any]) -> None:
        from memix.snapshots import Snapshottable

        self.adapter = adapter
        self.seams = [r for r in removables if isinstance(r, Snapshottable)]

    def snapshot_state(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for seam in self.seams:
            for k, v in seam.snapshot_state().items():
                if k in out:
                    raise AttachError(f"two seams of {self.adapter!r} snapshot {k!r}")
                out[k] = v
        return out

    def restore_state(self, tensors: dict[str, Any]) -> None:
        """Each seam gets its own entries; an entry no seam snapshots, or a seam's entry that
        is missing, is a ``KeyError`` (before any seam changes)."""
        own = [set(seam.snapshot_state()) for seam in self.seams]
        known = set().union(*own)
        missing = sorted(known - set(tensors))
        extra = sorted(set(tensors) - known)
        if missing or extra:
            raise KeyError(
                f"hook file {self.adapter!r} keeps {sorted(known) or 'no state'}; the snapshot "
                + (f"lacks {missing}" if missing else f"has unknown entries {extra}")
            )
        for seam, keys in zip(self.seams, own):
            if keys:
                seam.restore_state({k: tensors[k] for k in keys})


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


def _device_of(model: Any) -> Any:
    """The device of the model's first parameter or buffer (None for a model without)."""
    import torch

    if not isinstance(model, torch.nn.Module):
        return None
    for tensors in (model.parameters(), model.buffers()):
        for t in tensors:
            return t.device
    return None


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
    version = ad.api_version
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
    session.device = _device_of(model)
    removables = list(ad.install(model, session))
    handle = AttachHandle(model, ad, session, resolved, removables)
    _ATTACHED[model] = handle
    return handle
