"""Turning validation failures into :class:`PolicyIssue` lists (private to :mod:`memix.policy`).

Phase 1 (shape) comes from pydantic's errors on :class:`memix.policy.UpdatePolicy`; phase 2
(components) looks every component name up in the registries and validates its ``params``
against the component's own ``Params`` model.
"""

from __future__ import annotations

import difflib
import inspect
import json
import typing
from collections.abc import Iterable, Sequence
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from memix._policy_yaml import PolicyIssue, issue_at
from memix.errors import ComponentImportError, MemixError
from memix.registry import Registries

COMPONENT_FIELDS: dict[str, str] = {
    "score": "scores",
    "partition": "partitions",
    "selector": "selectors",
    "gate": "gates",
    "writer": "writers",
}
"""Policy field → registry attribute."""


def _did_you_mean(word: str, valid: Iterable[str]) -> str:
    close = difflib.get_close_matches(str(word), list(valid), n=1, cutoff=0.6)
    return f" Did you mean {close[0]!r}?" if close else ""


def _valid_list(label: str, valid: Iterable[str]) -> str:
    names = sorted(valid)
    return f" Valid {label}: {', '.join(names) if names else '(none)'}."


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _literal_values(model: type[BaseModel], field: str) -> list[str] | None:
    info = model.model_fields.get(field)
    if info is None:
        return None
    ann = info.annotation
    if typing.get_origin(ann) is typing.Literal:
        return [str(v) for v in typing.get_args(ann)]
    return None


def _strip_prefix(msg: str) -> str:
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            return msg[len(prefix) :]
    return msg


def _message(err: dict[str, Any], model: type[BaseModel] | None, what: str) -> str:
    """One pydantic error as teaching text; ``what`` names the container ('key', 'parameter')."""
    kind = err["type"]
    loc = err["loc"]
    field = str(loc[-1]) if loc else ""
    if kind == "extra_forbidden":
        valid = list(model.model_fields) if model is not None else []
        return (
            f"unknown {what} {field!r}.{_did_you_mean(field, valid)}"
            f"{_valid_list(what + 's', valid)}"
        )
    if kind == "missing" and loc and isinstance(loc[-1], int):  # a short list for a tuple
        return f"item [{field}] is missing (got {_short(err.get('input'))})"
    if kind == "missing":
        return f"required {what} {field!r} is missing"
    if kind == "literal_error" and model is not None and len(loc) == 1:
        valid = _literal_values(model, field) or []
        got = err.get("input")
        if str(got) in valid:  # right text, wrong YAML type: '1' for 1, or 1 for '1'
            return (
                f"{_short(got)} ({type(got).__name__}) is not allowed: write {got!s} "
                f"{'without' if isinstance(got, str) else 'with'} quotes. "
                f"Valid values: {', '.join(valid)}."
            )
        hint = " (YAML reads yes/no/on/off as booleans)" if isinstance(got, bool) else ""
        return (
            f"{_short(got)} is not allowed{hint}.{_did_you_mean(got, valid)} "
            f"Valid values: {', '.join(valid)}."
        )
    msg = _strip_prefix(err["msg"])
    if kind.endswith("_type") or kind.startswith(("literal", "greater", "less")):
        msg += f" (got {_short(err.get('input'))})"
    return msg


def shape_issues(
    exc: ValidationError,
    root: yaml.Node | None,
    policy_model: type[BaseModel],
    ref_model: type[BaseModel],
) -> list[PolicyIssue]:
    """Phase-1 issues from pydantic's errors on the policy model."""
    issues = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        if not loc and err["type"] in {"model_type", "model_attributes_type", "dict_type"}:
            issues.append(
                issue_at(
                    root,
                    (),
                    "a policy must be a YAML mapping with keys "
                    f"{', '.join(policy_model.model_fields)}; got {type(err['input']).__name__}",
                )
            )
            continue
        if len(loc) == 1:
            model: type[BaseModel] | None = policy_model
        elif len(loc) == 2 and loc[0] in COMPONENT_FIELDS:
            model = ref_model
        else:
            model = None
        issues.append(
            issue_at(root, loc, _message(err, model, "key"), key=err["type"] == "extra_forbidden")
        )
    return issues


def validate_params(params_model: type[BaseModel], params: dict[str, Any]) -> BaseModel:
    """Validate JSON-like ``params`` (JSON mode: YAML lists may fill tuple fields strictly)."""
    return params_model.model_validate_json(json.dumps(params))


def _is_union(errs: list[dict[str, Any]]) -> bool:
    """Errors of one union's members: same location plus one member tag each (``k.int``)."""
    if len(errs) < 2 or len(errs[0]["loc"]) < 2:
        return False
    prefixes = {tuple(e["loc"][:-1]) for e in errs}
    return len(prefixes) == 1 and all(isinstance(e["loc"][-1], str) for e in errs)


def _params_issues(
    exc: ValidationError, field: str, label: str, model: type[BaseModel], root: yaml.Node | None
) -> list[PolicyIssue]:
    by_field: dict[Any, list[dict[str, Any]]] = {}
    for err in exc.errors():
        head = err["loc"][0] if err["loc"] else None
        by_field.setdefault(head, []).append(err)
    issues = []
    base: tuple[str | int, ...] = (field, "params")
    for head, errs in by_field.items():
        if head is None:
            issues += [issue_at(root, base, f"{label}: {_strip_prefix(e['msg'])}") for e in errs]
            continue
        if _is_union(errs):  # one line listing what each member said
            path: tuple[str | int, ...] = (*base, *errs[0]["loc"][:-1])
            got = _short(errs[0].get("input"))
            why = "; ".join(dict.fromkeys(_strip_prefix(e["msg"]) for e in errs))
            issues.append(issue_at(root, path, f"invalid value {got} for {label}: {why}"))
            continue
        for err in errs:  # e.g. each bad item of a tuple at its own index
            path = (*base, *err["loc"])
            key = err["type"] == "extra_forbidden"
            if key:
                valid = list(model.model_fields)
                text = (
                    f"unknown parameter {head!r} for {label}.{_did_you_mean(head, valid)}"
                    f"{_valid_list('parameters', valid)}"
                )
            else:
                text = f"{label}: " + _message(
                    err, model if len(err["loc"]) == 1 else None, "parameter"
                )
            issues.append(issue_at(root, path, text, key=key))
    return issues


def component_issues(
    data: Any,
    registries: Registries,
    root: yaml.Node | None,
    fields: Sequence[str] = tuple(COMPONENT_FIELDS),
) -> tuple[list[PolicyIssue], dict[str, tuple[Any, BaseModel | None]]]:
    """Phase 2: resolve every component and validate its params.

    Args:
        data: the policy's ``to_dict()``.

    Returns:
        ``(issues, resolved)`` with ``resolved[field] = (component class, Params instance or
        None)`` for the fields that validated.
    """
    issues: list[PolicyIssue] = []
    resolved: dict[str, tuple[Any, BaseModel | None]] = {}
    for field in fields:
        ref = data.get(field)
        if ref is None:
            continue
        registry = getattr(registries, COMPONENT_FIELDS[field])
        name, params = ref["name"], ref["params"]
        try:
            cls = registry.get(name)
        except ComponentImportError as exc:
            issues.append(issue_at(root, (field, "name"), f"{field} {name!r}: {exc}"))
            continue
        except MemixError as exc:
            issues.append(issue_at(root, (field, "name"), str(exc)))
            continue
        label = f"{field} {name!r}"
        params_model = getattr(cls, "Params", None)
        if params_model is None:
            if params:
                issues.append(
                    issue_at(
                        root,
                        (field, "params"),
                        f"{label} takes no parameters; got {', '.join(map(str, params))}",
                    )
                )
                continue
            resolved[field] = (cls, None)
            continue
        try:
            resolved[field] = (cls, validate_params(params_model, params))
        except ValidationError as exc:
            issues += _params_issues(exc, field, label, params_model, root)
    issues += combination_issues(data, resolved, root)
    return issues, resolved


def _class_flag(cls: Any, name: str) -> bool | None:
    """A component class's boolean class attribute ``name``, or None if it has none."""
    value = inspect.getattr_static(cls, name, None)
    return value if isinstance(value, bool) else None


def combination_issues(
    data: Any, resolved: dict[str, tuple[Any, BaseModel | None]], root: yaml.Node | None
) -> list[PolicyIssue]:
    """Components that validate alone but cannot run together (checked in phase 2).

    One rule today: a score whose params read the decoded image tokens (``tokens: decoded``,
    Y_t) cannot drive a writer that blends inside the decoder (class attribute
    ``layer_seams`` True, e.g. ``per_layer``), before Y_t exists; a selector that ignores scores
    (``needs_scores`` False: ``random_k``, ``all``, ``none``) makes the pair harmless. Only
    classes are at hand here, so a flag that is not a class-level bool is left to the
    protocol check at build time (:mod:`memix.contract`). :class:`memix.session.UpdateSession`
    refuses the same pair for explicit components.
    """
    writer, score, selector = (resolved.get(f) for f in ("writer", "score", "selector"))
    if writer is None or score is None or _class_flag(writer[0], "layer_seams") is not True:
        return []
    if selector is not None and _class_flag(selector[0], "needs_scores") is False:
        return []
    if getattr(score[1], "tokens", None) != "decoded":
        return []
    name = data["score"]["name"]
    wname = data["writer"]["name"]
    return [
        issue_at(
            root,
            ("score", "params", "tokens"),
            f"score {name!r}: tokens 'decoded' (Y_t) cannot be used with writer "
            f"{wname!r}: Y_t exists only after the whole decoder ran, and {wname} decides "
            f"inside it. Valid values with writer {wname}: image; or use "
            "writer single, or a selector that ignores scores (random_k, all, none).",
        )
    ]
