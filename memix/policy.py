"""Update policies: strict pydantic models, YAML in and out, presets, component building.

A policy names one component of each kind and the first-frame rule; see ``docs/policies.md``
for the YAML schema, the presets and every error message. Validation has two phases:

1. **shape** — :class:`UpdatePolicy` (pydantic v2, strict, ``extra="forbid"``): unknown keys,
   wrong types, bad literals;
2. **components** — every component name is looked up in the registries and its ``params``
   validated against the component's own ``Params`` model.

Both phases report :class:`memix.errors.PolicyError` whose text gives the source, the line
(when the policy came from YAML), the field path and what is valid, with a did-you-mean.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from memix import _policy_check as check
from memix import _policy_yaml as pyaml
from memix._policy_build import Components, check_selector_range
from memix._policy_sources import (
    list_presets,
    looks_like_yaml,
    path_kind,
    preset_path,
    refuse_path,
)
from memix._policy_yaml import PolicyIssue
from memix.contract import check_component
from memix.errors import MemixError, PolicyError
from memix.registry import Registries, get_registries

if TYPE_CHECKING:
    from memix.adapter import StateSpec

__all__ = [
    "ComponentRef",
    "Components",
    "PolicyError",
    "PolicyIssue",
    "UpdatePolicy",
    "build_components",
    "list_presets",
    "load_policy",
    "parse_overrides",
    "policy_json_schema",
    "preset_path",
]

_MODEL_CONFIG = ConfigDict(extra="forbid", frozen=True, strict=True, use_attribute_docstrings=True)


def unicode_text(value: str, where: str = "") -> str:
    """``value`` if it is valid Unicode text; a ``ValueError`` naming the first lone surrogate
    (U+D800..U+DFFF, e.g. from a YAML ``"\\udc80"`` escape or undecodable bytes), which no
    file, terminal or report can encode."""
    for i, char in enumerate(value):
        if "\ud800" <= char <= "\udfff":
            prefix = f"{where}: " if where else ""
            raise ValueError(
                f"{prefix}character {i} is a lone surrogate U+{ord(char):04X}, not a Unicode "
                "character (write the character itself, or a pair that encodes one)"
            )
    return value


def _jsonish(value: Any, where: str) -> Any:
    """Normalise a parameter value to YAML/JSON data (tuples become lists); text must be
    valid Unicode."""
    if isinstance(value, str):
        return unicode_text(value, where)
    if value is None or isinstance(value, bool | int | float):
        return value
    if isinstance(value, list | tuple):
        return [_jsonish(v, where) for v in value]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{where}: mapping keys must be strings, got {k!r}")
            out[unicode_text(k, where)] = _jsonish(v, where)
        return out
    raise ValueError(
        f"{where}: values must be numbers, strings, booleans, null, lists or mappings; "
        f"got {type(value).__name__}"
    )


class ComponentRef(BaseModel):
    """A component by registry name plus its parameters (YAML: ``{name: dot, params: {}}``).

    The shorthand ``selector: bottom_k`` means ``{name: bottom_k}``.
    """

    model_config = _MODEL_CONFIG

    name: str
    """Registered component name (``memix plugins`` lists them)."""
    params: dict[str, Any] = Field(default_factory=dict)
    """Parameters, validated against the component's ``Params`` model; omitted ones default."""

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, data: Any) -> Any:
        return {"name": data} if isinstance(data, str) else data

    @field_validator("params")
    @classmethod
    def _normalise(cls, value: dict[str, Any]) -> dict[str, Any]:
        return _jsonish(value, "params")

    @field_validator("name")
    @classmethod
    def _text_name(cls, value: str) -> str:
        return unicode_text(value, "")


def _ref(name: str) -> Any:
    return Field(default_factory=lambda: ComponentRef(name=name))


class UpdatePolicy(BaseModel):
    """A state-update policy: S_t = G ⊙ Ŝ_t + (1 − G) ⊙ S_{t−1} with G = M ⊙ β (docs/method.md §1).

    Every field has a default, so ``UpdatePolicy()`` (YAML ``{}``) is the CUT3R rule.
    """

    model_config = _MODEL_CONFIG

    version: Literal[1] = 1
    """Policy format version."""
    name: str | None = None
    """Optional label (presets carry their preset name)."""
    description: str = ""
    """Free text shown by ``memix policy list``."""
    score: ComponentRef = _ref("dot")
    """Per-token alignment score r ∈ R^{B×S} (higher = better aligned)."""
    partition: ComponentRef = _ref("contiguous")
    """Groups state tokens into patches; patch score = mean of its tokens' scores."""
    selector: ComponentRef = _ref("all")
    """Chooses the patches written this frame (the MeMix mask M_t)."""
    gate: ComponentRef = _ref("none")
    """Soft gate β_t ∈ [0,1]^{B×S} multiplied onto the mask."""
    writer: ComponentRef = _ref("single")
    """Where the blend happens: ``single`` (commit point) or ``per_layer``."""
    first_frame: Literal["masked", "full"] = "full"
    """``masked``: the mask applies on a stream's first frame too; ``full``: write it fully."""
    seed: int = Field(default=0, ge=0, le=2**64 - 1)
    """Seed of the generator given to selectors (``random_k``); reseeded on reset. 0 ≤ seed <
    2^64 (what ``torch.Generator.manual_seed`` accepts)."""
    slots: dict[str, Literal["dense", "frozen", "with_state"]] = Field(default_factory=dict)
    """Adapter API v2: the write rule of each state slot beyond the token state (CUT3R:
    ``pose_memory``); unnamed slots are ``dense`` (:mod:`memix.slots`, docs/method.md §6.1)."""
    prefix_read: Literal["all", "selected"] = "all"
    """``selected``: the image stream's prefix queries (CUT3R: the pose token) attend only to
    the state tokens this policy selects from S_{t−1} (MeMix's pose sparse read,
    docs/method.md §6.2)."""

    @field_validator("name", "description")
    @classmethod
    def _text(cls, value: str | None) -> str | None:
        return value if value is None else unicode_text(value, "")

    @field_validator("version", mode="before")
    @classmethod
    def _exact_version(cls, value: Any) -> Any:
        """Refuse ``yes``/``true`` and ``1.0`` (pydantic's ``Literal[1]`` takes them as 1)."""
        if isinstance(value, bool):
            raise ValueError(
                f"{value} (bool) is not allowed (YAML reads yes/no/on/off/true/false as "
                "booleans): write 1. Valid values: 1."
            )
        if isinstance(value, float):
            raise ValueError(f"{value} (float) is not allowed: write 1. Valid values: 1.")
        return value

    # ---- YAML ------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what :meth:`to_yaml` writes); ``slots`` and ``prefix_read`` only when
        they differ from their defaults, so policies without them dump as before."""
        data = self.model_dump(mode="python")
        if not data["slots"]:
            del data["slots"]
        if data["prefix_read"] == "all":
            del data["prefix_read"]
        return data

    def to_yaml(self) -> str:
        """YAML text that :func:`load_policy` reads back into an equal policy."""
        return pyaml.dump(self.to_dict(), check.COMPONENT_FIELDS)

    # ---- derived policies ----------------------------------------------------------------

    def override(
        self, changes: Mapping[str, Any], *, registries: Registries | None = None
    ) -> UpdatePolicy:
        """A copy with dotted-path changes, validated again (both phases).

        ``policy.override({"selector.params.k": 52, "first_frame": "full"})``. A value for a
        whole component (``{"gate": "ttt3r"}``) replaces it, params included.

        Raises:
            PolicyError: a path through a non-mapping, or the result is invalid.
            TypeError: ``changes`` is not a mapping.
        """
        if not isinstance(changes, Mapping):
            raise TypeError(
                f"override: expected a mapping of dotted paths to values, e.g. "
                f"{{'selector.params.k': 52}}; got {type(changes).__name__}"
            )
        data = self.to_dict()
        for dotted, value in changes.items():
            parts = str(dotted).split(".")
            node: Any = data
            for i, part in enumerate(parts[:-1]):
                if part not in node:
                    node[part] = {}
                node = node[part]
                if not isinstance(node, dict):
                    raise PolicyError(
                        f"<override>: {dotted}: cannot set it because "
                        f"{'.'.join(parts[: i + 1])} is not a mapping (it is {node!r})",
                        source="<override>",
                    )
            node[parts[-1]] = value
        return _validate(data, "<override>", None, registries)

    def validate_components(self, registries: Registries | None = None) -> UpdatePolicy:
        """Run phase 2 (names and params against the registries); returns ``self``."""
        _check_components(self, "<policy>", None, registries)
        return self

    def resolved(self, registries: Registries | None = None) -> UpdatePolicy:
        """A copy in which every component's ``params`` lists every parameter (defaults too)."""
        resolved = _check_components(self, "<policy>", None, registries)
        update = {}
        for field, (_, params) in resolved.items():
            ref: ComponentRef = getattr(self, field)
            full = params.model_dump(mode="json") if params is not None else {}
            update[field] = ComponentRef(name=ref.name, params=full)
        return self.model_copy(update=update)


# ---- validation --------------------------------------------------------------------------


def _raise(issues: list[PolicyIssue], source: str) -> None:
    issues = sorted(issues, key=lambda i: (i.line is None, i.line or 0, i.column or 0))
    raise PolicyError("\n".join(i.format(source) for i in issues), source=source, issues=issues)


def _check_components(
    policy: UpdatePolicy, source: str, root: yaml.Node | None, registries: Registries | None
) -> dict[str, tuple[Any, BaseModel | None]]:
    issues, resolved = check.component_issues(
        policy.to_dict(), registries or get_registries(), root
    )
    if issues:
        _raise(issues, source)
    return resolved


def _validate(
    data: Any,
    source: str,
    root: yaml.Node | None,
    registries: Registries | None,
    components: bool = True,
) -> UpdatePolicy:
    if data is None:
        data = {}
    try:
        policy = UpdatePolicy.model_validate(data)
    except ValidationError as exc:
        issues = check.shape_issues(exc, root, UpdatePolicy, ComponentRef)
        if components and isinstance(data, Mapping):
            issues += _partial_component_issues(data, issues, root, registries)
        _raise(issues, source)
    if components:
        _check_components(policy, source, root, registries)
    return policy


def _partial_component_issues(
    data: Mapping[str, Any],
    shape: list[PolicyIssue],
    root: yaml.Node | None,
    registries: Registries | None,
) -> list[PolicyIssue]:
    """Phase-2 issues of the component fields that passed phase 1 (for a complete report)."""
    bad = {issue.path[0] for issue in shape if issue.path}
    refs: dict[str, Any] = {}
    for field in check.COMPONENT_FIELDS:
        if field in data and field not in bad:
            try:
                refs[field] = ComponentRef.model_validate(data[field]).model_dump()
            except ValidationError:
                continue
    if not refs:
        return []
    issues, _ = check.component_issues(refs, registries or get_registries(), root, tuple(refs))
    return issues


def parse_policy(
    text: str,
    *,
    source: str = "<string>",
    registries: Registries | None = None,
    components: bool = True,
) -> UpdatePolicy:
    """Parse and validate policy YAML text; ``source`` names it in error messages."""
    try:
        data, root, issues = pyaml.parse(text)
    except pyaml.YamlSyntaxError as exc:
        _raise([exc.issue], source)
    if issues:
        _raise(issues, source)
    return _validate(data, source, root, registries, components)


def load_policy(
    source: str | os.PathLike[str] | Mapping[str, Any] | UpdatePolicy,
    *,
    registries: Registries | None = None,
) -> UpdatePolicy:
    """Load a policy from a YAML file, a preset name, YAML text, a mapping, or a policy.

    A string is tried in this order: an existing regular file; a preset name
    (``"ttt3r_memix"``); YAML text (it contains a newline, ``": "`` or starts with ``{``).
    A path-like is always a file. Both validation phases run.

    Raises:
        PolicyError: an empty string; a folder, device or other non-regular file; a missing
            file; unreadable, not UTF-8, not YAML, or invalid (file, line, field path, valid names).
        TypeError: ``source`` is none of the kinds above (None, a number, bytes, a list).
    """
    if isinstance(source, UpdatePolicy):
        return source.validate_components(registries)
    if isinstance(source, Mapping):
        return _validate(dict(source), "<dict>", None, registries)
    if not isinstance(source, (str, os.PathLike)):  # else a TypeError from deep in pathlib
        raise TypeError(
            f"load_policy: expected a preset name, a policy file path, YAML text, a mapping or "
            f"an UpdatePolicy; got {type(source).__name__} {source!r:.60}"
        )
    text = str(source)
    if not isinstance(source, os.PathLike) and not text.strip():
        raise PolicyError(
            f"empty policy path {text!r}: give a policy .yaml file, a preset name "
            f"({', '.join(list_presets())}) or YAML text ('{{}}' is the default policy)",
            source="<empty>",
        )
    path = Path(source)
    kind = path_kind(path) if isinstance(source, os.PathLike) or "\n" not in text else None
    if kind == "file":
        return parse_policy(_read_text(path), source=str(path), registries=registries)
    if not isinstance(source, os.PathLike) and text in list_presets():
        preset = preset_path(text)  # a preset name wins over a folder of that name
        return parse_policy(
            preset.read_text(encoding="utf-8"), source=str(preset), registries=registries
        )
    if kind is not None or isinstance(source, os.PathLike):
        refuse_path(path, kind)
    if looks_like_yaml(text):
        return parse_policy(text, registries=registries)
    if text.endswith((".yaml", ".yml")) or os.sep in text:
        refuse_path(path, None)
    preset_path(text)  # raises the did-you-mean error
    raise AssertionError("unreachable")


def _read_text(path: Path) -> str:
    """A policy file's text; a :class:`PolicyError` if it cannot be read or is not UTF-8."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise PolicyError(f"{path}: cannot read policy file: {exc}", source=str(path)) from exc
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        issue = PolicyIssue(
            (),
            f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); save the "
            "file as UTF-8",
            line,
        )
        raise PolicyError(issue.format(str(path)), source=str(path), issues=[issue]) from None


def parse_overrides(items: list[str], *, flag: str = "--set") -> dict[str, Any]:
    """Parse CLI ``KEY=VALUE`` overrides (values are YAML: ``selector.params.k=52``).

    Raises:
        PolicyError: an item without ``=`` or with a value that is not (bounded) YAML; the
            one-line message names ``flag`` and the item.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise PolicyError(
                f"{flag} {pyaml.shown_item(item)} must look like KEY=VALUE, e.g. "
                "selector.params.k=52",
                source="<override>",
            )
        try:
            out[key.strip()] = pyaml.load_value(value)
        except yaml.YAMLError as exc:
            raise PolicyError(
                f"{flag} {pyaml.shown_item(item)}: the value {pyaml.value_problem(exc)}",
                source="<override>",
            ) from exc
    return out


# ---- building ------------------------------------------------------------------------


def build_components(
    policy: UpdatePolicy, spec: StateSpec, registries: Registries | None = None
) -> Components:
    """Instantiate every component as ``cls(params, spec)``.

    Raises:
        PolicyError: an unknown name or bad params (phase 2), or a component refusing the
            spec (e.g. ``grid`` on a state without a grid), naming the field.
    """
    resolved = _check_components(policy, "<policy>", None, registries)
    regs = registries or get_registries()
    built: dict[str, Any] = {}
    for field, (cls, params) in resolved.items():
        name = getattr(policy, field).name
        try:
            built[field] = obj = cls(params, spec)
        except (ValueError, MemixError) as exc:
            if isinstance(exc, PolicyError):
                raise
            raise PolicyError(
                f"<policy>: {field}: {field} {name!r} cannot be used with this backbone's "
                f"state ({spec}): {exc}",
                source="<policy>",
            ) from exc
        plugin = getattr(regs, check.COMPONENT_FIELDS[field]).origin(name)
        check_component(field, obj, name=name, plugin=plugin, num_tokens=spec.num_tokens)
    selector_params = resolved["selector"][1]
    check_selector_range(policy.partition.name, selector_params, built["partition"])
    return Components(**built)


def policy_json_schema(registries: Registries | None = None) -> dict[str, Any]:
    """JSON Schema of a policy file (for editors), with every registered component's params."""
    from memix._policy_schema import build_schema

    return build_schema(UpdatePolicy, registries or get_registries())
