"""Reversible seams on a model *instance* (never its class, never library globals).

Tools for adapters (the hook-file guide: docs/hook-file.md):

* :func:`patch_method` — wrap one bound method on the instance: the wrapper receives the
  original bound method, keeps its name/signature/docstring (``functools.update_wrapper``),
  double installation is refused, and ``remove()`` restores the instance exactly (the instance
  attribute it shadowed, or none).
* :func:`add_forward_hook` / :func:`add_forward_pre_hook` — thin, typed wrappers over
  ``nn.Module`` hooks returning handles with ``remove()``.
* :func:`capture_sdpa` — a :class:`~torch.overrides.TorchFunctionMode` that is active only while
  the given modules run (entered in a forward pre-hook, exited in an ``always_call=True``
  forward hook) and reports ``(q, k, scale)`` of every
  ``torch.nn.functional.scaled_dot_product_attention`` call inside them.
* :func:`install_layer_seams` — the per-layer write-back seams of a state decoder, with the
  last layer blended after the final state norm (shared by the toy and CUT3R hook files).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.overrides import TorchFunctionMode

from memix.errors import MemixError

__all__ = [
    "HookGroup",
    "MethodPatch",
    "PatchError",
    "add_forward_hook",
    "add_forward_pre_hook",
    "capture_sdpa",
    "install_layer_seams",
    "patch_method",
]

_MARK = "__memix_seam__"
_MISSING = object()


class PatchError(MemixError, RuntimeError):
    """A seam could not be installed (already patched, missing method) or removed."""


class MethodPatch:
    """Handle of one instance-level method seam; :meth:`remove` restores the instance."""

    def __init__(self, obj: Any, name: str, wrapper: Callable[..., Any], shadowed: Any) -> None:
        self.obj = obj
        self.name = name
        self.wrapper = wrapper
        self._shadowed = shadowed
        self._removed = False

    def remove(self) -> None:
        """Restore exactly what the instance had before (idempotent)."""
        if self._removed:
            return
        current = self.obj.__dict__.get(self.name, _MISSING)
        if current is not self.wrapper:
            raise PatchError(
                f"cannot remove the memix seam on {type(self.obj).__name__}.{self.name}: the "
                "attribute was replaced after memix installed it; remove seams in reverse order"
            )
        if self._shadowed is _MISSING:
            del self.obj.__dict__[self.name]
        else:
            self.obj.__dict__[self.name] = self._shadowed
        self._removed = True


def patch_method(
    obj: Any,
    name: str,
    wrapper: Callable[..., Any],
) -> MethodPatch:
    """Install ``wrapper`` as ``obj.<name>`` on the instance.

    Args:
        obj: the instance (e.g. an ``nn.Module``).
        name: method name; ``getattr(obj, name)`` must be callable.
        wrapper: ``wrapper(original, *args, **kwargs)`` where ``original`` is the bound method
            that was in effect; its return value is the call's result.

    Returns:
        A :class:`MethodPatch`; ``remove()`` restores the instance.

    Raises:
        PatchError: if the method does not exist or memix already patched it on this instance.
    """
    original = getattr(obj, name, None)
    if original is None or not callable(original):
        raise PatchError(f"{type(obj).__name__} has no method {name!r} to patch")
    if getattr(original, _MARK, False):
        raise PatchError(
            f"{type(obj).__name__}.{name} on this instance is already patched by memix; detach "
            "the existing seam first"
        )
    shadowed = obj.__dict__.get(name, _MISSING)

    def seam(*args: Any, **kwargs: Any) -> Any:
        return wrapper(original, *args, **kwargs)

    functools.update_wrapper(seam, original)
    setattr(seam, _MARK, True)
    obj.__dict__[name] = seam
    return MethodPatch(obj, name, seam, shadowed)


def add_forward_hook(
    module: nn.Module,
    hook: Callable[..., Any],
    *,
    with_kwargs: bool = False,
    always_call: bool = False,
    prepend: bool = False,
) -> torch.utils.hooks.RemovableHandle:
    """``module.register_forward_hook`` (returning a value from the hook replaces the output)."""
    return module.register_forward_hook(
        hook, with_kwargs=with_kwargs, always_call=always_call, prepend=prepend
    )


def add_forward_pre_hook(
    module: nn.Module,
    hook: Callable[..., Any],
    *,
    with_kwargs: bool = False,
    prepend: bool = False,
) -> torch.utils.hooks.RemovableHandle:
    """``module.register_forward_pre_hook`` (returning a value replaces the inputs)."""
    return module.register_forward_pre_hook(hook, with_kwargs=with_kwargs, prepend=prepend)


SDPACallback = Callable[[int, Tensor, Tensor, float], None]
"""``callback(index, q, k, scale)``: ``index`` is the module's position in the captured list."""


class _SDPAMode(TorchFunctionMode):
    def __init__(self, index: int, callback: SDPACallback) -> None:
        super().__init__()
        self.index = index
        self.callback = callback

    def __torch_function__(self, func, types, args=(), kwargs=None):  # type: ignore[override]
        kwargs = kwargs or {}
        if func is F.scaled_dot_product_attention:
            q = args[0] if len(args) > 0 else kwargs["query"]
            k = args[1] if len(args) > 1 else kwargs["key"]
            scale = kwargs.get("scale", args[6] if len(args) > 6 else None)
            if scale is None:
                scale = q.shape[-1] ** -0.5
            self.callback(self.index, q, k, float(scale))
        return func(*args, **kwargs)


class HookGroup:
    """Handle for the hooks one seam installed (:func:`capture_sdpa`,
    :func:`install_layer_seams`); ``remove()`` removes them all, newest first."""

    def __init__(self, handles: list[torch.utils.hooks.RemovableHandle]) -> None:
        self._handles = handles

    def remove(self) -> None:
        for h in reversed(self._handles):
            h.remove()
        self._handles = []


def capture_sdpa(modules: Sequence[nn.Module], callback: SDPACallback) -> HookGroup:
    """Report ``(q, k, scale)`` of every SDPA call made while one of ``modules`` runs.

    The mode is entered in a forward pre-hook of each module and exited in its forward hook
    (``always_call=True``, so it is exited even if the forward raises). ``scale`` is the value
    passed to SDPA, or ``d_h ** -0.5`` when none was passed. Nothing is kept; the callback must
    reduce the tensors immediately.
    """
    handles: list[torch.utils.hooks.RemovableHandle] = []
    stacks: dict[int, list[_SDPAMode]] = {}

    def make(index: int) -> tuple[Callable[..., Any], Callable[..., Any]]:
        def pre(module: nn.Module, args: Any) -> None:
            mode = _SDPAMode(index, callback)
            mode.__enter__()
            stacks.setdefault(index, []).append(mode)

        def post(module: nn.Module, args: Any, output: Any) -> None:
            stack = stacks.get(index)
            if stack:
                stack.pop().__exit__(None, None, None)

        return pre, post

    try:
        for i, m in enumerate(modules):
            pre, post = make(i)
            handles.append(m.register_forward_pre_hook(pre))
            handles.append(m.register_forward_hook(post, always_call=True))
    except Exception:
        for h in handles:
            h.remove()
        raise
    return HookGroup(handles)


def _first(output: Any) -> Tensor:
    return output[0]


def _replace_first(output: Any, state: Tensor) -> Any:
    return (state, *output[1:])


def install_layer_seams(
    engine: Any,
    blocks: Sequence[nn.Module],
    final_norm: nn.Module,
    *,
    state_of: Callable[[Any], Tensor] = _first,
    with_state: Callable[[Any, Tensor], Any] = _replace_first,
) -> HookGroup:
    """Drive ``engine.layer`` from the state-decoder ``blocks`` with the last-layer norm rule.

    For every block but the last, a forward hook calls ``engine.layer(i, input, output)`` (the
    block's first positional input is the state entering it, ``state_of(output)`` the state
    leaving it) and puts the result back with ``with_state(output, blended)``. The last layer
    is blended **after** ``final_norm`` (the backbone's final state norm, CUT3R's
    ``dec_norm_state``): a pre-hook on the last block keeps its input, and a forward hook on
    ``final_norm`` returns ``engine.layer(L − 1, last_input, final_norm(output))``, so the
    candidate of the last blend is the normed state. A ``final_norm`` call without a preceding
    last block (none in a frame) passes through. Defaults suit blocks returning
    ``(state, other, ...)`` tuples.
    """
    last = len(blocks) - 1
    pending: list[Tensor] = []
    handles: list[torch.utils.hooks.RemovableHandle] = []

    def make(index: int) -> Callable[..., Any]:
        def post(module: nn.Module, args: Any, output: Any) -> Any:
            return with_state(output, engine.layer(index, args[0], state_of(output)))

        return post

    def last_pre(module: nn.Module, args: Any) -> None:
        pending[:] = [args[0]]

    def norm_post(module: nn.Module, args: Any, output: Tensor) -> Tensor:
        if not pending:
            return output
        return engine.layer(last, pending.pop(), output)

    try:
        for i, blk in enumerate(blocks[:-1]):
            handles.append(blk.register_forward_hook(make(i)))
        handles.append(blocks[last].register_forward_pre_hook(last_pre))
        handles.append(final_norm.register_forward_hook(norm_post))
    except Exception:
        for h in reversed(handles):
            h.remove()
        raise
    return HookGroup(handles)
