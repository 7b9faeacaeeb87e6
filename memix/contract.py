"""Checking a built component against its kind's protocol (:mod:`memix.protocols`).

The members checked are read from the protocol classes themselves (annotations and methods),
so the protocol module stays the only place the contract is written. On top of presence and
type, a few facts the protocols state in words are checked: declared attention statistics are
known and present iff ``needs_attention``; a ``supports_k`` selector accepts ``k``; a
partition's ``patch_of_token`` is a LongTensor [S] of valid patch indices.
"""

from __future__ import annotations

import inspect
from typing import Any

from memix.errors import ContractError
from memix.protocols import KINDS

__all__ = ["check_component", "contract_problems"]

_SIMPLE_TYPES = {"bool": (bool,), "int": (int,), "str": (str,)}


def _members(protocol: type) -> tuple[dict[str, str], dict[str, inspect.Signature]]:
    """``(attributes → annotation text, methods → signature)`` declared by ``protocol``."""
    attrs = {k: str(v) for k, v in inspect.get_annotations(protocol).items()}
    methods = {
        name: inspect.signature(fn)
        for name, fn in protocol.__dict__.items()
        if inspect.isfunction(fn) and (not name.startswith("_") or name == "__call__")
    }
    return attrs, methods


def _unwrap(annotation: str) -> str:
    """``"ClassVar[X]"`` → ``"X"``; other annotations unchanged."""
    if annotation.startswith("ClassVar["):
        return annotation.removeprefix("ClassVar[").removesuffix("]")
    return annotation


def _type_problem(name: str, value: Any, annotation: str) -> str | None:
    text = (
        annotation.removeprefix("ClassVar[").removesuffix("]")
        if "ClassVar" in annotation
        else annotation
    )
    if text in _SIMPLE_TYPES:
        wanted = _SIMPLE_TYPES[text]
        if not isinstance(value, wanted) or (text == "int" and isinstance(value, bool)):
            return f"{name} must be {text}, got {type(value).__name__} {value!r}"
        return None
    if text == "frozenset[str]":
        if not isinstance(value, (frozenset, set)) or not all(isinstance(v, str) for v in value):
            return f"{name} must be a frozenset of statistic names, got {value!r}"
        return None
    if text == "Tensor":
        import torch

        if not isinstance(value, torch.Tensor):
            return f"{name} must be a torch.Tensor, got {type(value).__name__}"
        return None
    if text == "type[BaseModel]":
        from pydantic import BaseModel

        if not (isinstance(value, type) and issubclass(value, BaseModel)):
            return f"{name} must be a pydantic BaseModel class, got {value!r}"
        return None
    raise AssertionError(f"memix.contract cannot check annotation {annotation!r} of {name}")


def _signature_problem(name: str, method: Any, declared: inspect.Signature) -> str | None:
    if not callable(method):
        return f"{name} must be a method, got {type(method).__name__}"
    params = [p for p in declared.parameters.values() if p.name != "self"]
    try:
        actual = inspect.signature(method)
    except (TypeError, ValueError):
        return None  # a builtin without a signature: trust it
    try:
        actual.bind(*[None] * len(params))
    except TypeError:
        wanted = ", ".join(p.name for p in params)
        return f"{name} must accept ({wanted}), but its signature is {name}{actual}"
    return None


def _statistics_problem(obj: Any) -> str | None:
    from memix.reductions import KNOWN_STATISTICS

    needs, stats = obj.needs_attention, frozenset(obj.attention_statistics)
    if needs and not stats:
        return (
            "attention_statistics must name what it reads when needs_attention is True "
            f"(valid: {sorted(KNOWN_STATISTICS)})"
        )
    if not needs and stats:
        return (
            f"attention_statistics must be empty when needs_attention is False, got {sorted(stats)}"
        )
    unknown = stats - KNOWN_STATISTICS
    if unknown:
        return (
            f"attention_statistics has unknown names {sorted(unknown)} "
            f"(valid: {sorted(KNOWN_STATISTICS)})"
        )
    return None


def _extra_problems(kind: str, obj: Any, num_tokens: int | None) -> list[str]:
    if kind in ("score", "gate"):
        found = _statistics_problem(obj)
        return [found] if found else []
    if kind == "selector" and obj.supports_k:
        try:
            inspect.signature(obj).bind(None, None, k=1)
        except TypeError:
            return ["__call__ must accept the keyword k because supports_k is True"]
        except ValueError:
            return []
    if kind == "partition":
        pot, p = obj.patch_of_token, obj.num_patches
        import torch

        if pot.dtype != torch.long or pot.dim() != 1:
            return [f"patch_of_token must be a LongTensor [S], got {pot.dtype} {tuple(pot.shape)}"]
        if num_tokens is not None and pot.shape[0] != num_tokens:
            return [f"patch_of_token has {pot.shape[0]} entries, the state has S = {num_tokens}"]
        if p < 1 or (pot.numel() and (int(pot.min()) < 0 or int(pot.max()) >= p)):
            return [f"patch_of_token values must lie in 0..num_patches-1 = 0..{p - 1}"]
    return []


RENAMED = {"snapshot_state": "state_tensors", "restore_state": "load_state_tensors"}
"""Protocol methods that had another name: a component still using the old one is told so
(the snapshot pair of :class:`memix.snapshots.Snapshottable`, snapshot format 2)."""


def contract_problems(kind: str, obj: Any, num_tokens: int | None = None) -> list[str]:
    """Every way ``obj`` falls short of the protocol of ``kind`` (empty when it conforms)."""
    protocol = KINDS[kind]
    attrs, methods = _members(protocol)
    problems: list[str] = []
    for name, annotation in attrs.items():
        if not hasattr(obj, name):
            problems.append(f"missing attribute {name}: {_unwrap(annotation)}")
            continue
        found = _type_problem(name, getattr(obj, name), annotation)
        if found:
            problems.append(found)
    for name, declared in methods.items():
        if name == "__call__":
            method = obj if callable(obj) else None
        else:
            method = getattr(obj, name, None)
        if method is None:
            params = ", ".join(p for p in declared.parameters if p != "self")
            old = RENAMED.get(name)
            hint = f" (formerly {old}: rename it)" if old and hasattr(obj, old) else ""
            problems.append(f"missing method {name}({params}){hint}")
            continue
        found = _signature_problem(name, method, declared)
        if found:
            problems.append(found)
    if not problems:
        problems.extend(_extra_problems(kind, obj, num_tokens))
    return problems


def check_component(
    kind: str,
    obj: Any,
    *,
    name: str | None = None,
    plugin: str | None = None,
    num_tokens: int | None = None,
) -> None:
    """Raise :class:`~memix.errors.ContractError` if ``obj`` does not implement ``kind``'s
    protocol; the message names the component, its plugin and each offending member."""
    problems = contract_problems(kind, obj, num_tokens)
    if not problems:
        return
    who = f"{kind} {name!r}" if name else f"{kind} {type(obj).__qualname__}"
    where = (
        f" (registered by plugin {plugin!r}, class {type(obj).__module__}.{type(obj).__qualname__})"
    )
    raise ContractError(
        f"{who}{where if plugin else ''} does not implement memix.protocols."
        f"{KINDS[kind].__name__}: " + "; ".join(problems)
    )
