"""One declarative place to choose a variant: the run spec.

A run spec fully describes what ``memix run``, ``memix eval``, ``memix bench`` and the
Reconstruction environment run: the backbone (registered name, configuration, weights, build
options, hook-file options), the update policy and the stream. It is YAML, validated strictly
like a policy (unknown keys, wrong types and unknown names fail at load time with the file,
line, field path and what is valid)::

    # official TTSA3R numerics (memix_cut3r's spec official_ttsa3r)
    version: 1
    name: official_ttsa3r
    backbone:
      name: cut3r
      config: cut3r-512-dpt
      weights: null                    # a .safetensors file; null = seeded random weights
      options:                         # keyword arguments of the adapter's build()
        encoder_rope_dtype: float16
        pose_query_after_reset: retriever
        state_write_rule: ttsa3r
      adapter:                         # keyword arguments of the hook file's constructor
        reset_starts_stream: true
    policy: ttsa3r                     # a preset name, a policy file, or an inline mapping
    stream: null                       # a stream .mcap (may be given on the command line)

Relative ``weights``, ``stream`` and policy-file paths are relative to the spec file. A spec
is named by a file path or by a name a plugin registered (``register_run_specs``; ``memix
plugins`` lists them). Command-line flags override single fields, ``--backbone-option
KEY=VALUE`` one build option (``adapter.KEY=VALUE`` one hook-file option).
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from memix import _policy_check as check
from memix import _policy_yaml as pyaml
from memix._policy_yaml import PolicyIssue, issue_at
from memix.errors import MemixError, PolicyError

__all__ = ["BackboneSpec", "RunSpec", "RunSpecError", "load_run_spec", "parse_backbone_options"]

Scalar = bool | int | float | str | None


class RunSpecError(PolicyError):
    """A run spec that cannot be loaded or validated (``str(err)`` names file, line, field)."""


class BackboneSpec(BaseModel):
    """The backbone part of a run spec.

    Attributes:
        name: a registered backbone (``toy``, ``cut3r``, ``latentmem``, …).
        config: one of the adapter's ``configs()``; None = the adapter's default.
        weights: a weights file for ``build``; None = seeded random weights.
        options: keyword arguments of ``adapter.build`` (CUT3R: ``encoder_rope_dtype``,
            ``pose_query_after_reset``, ``state_write_rule``, ``seed``).
        adapter: keyword arguments of the hook-file class (CUT3R: ``reset_starts_stream``).
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    name: str
    config: str | None = None
    weights: str | None = None
    options: dict[str, Scalar] = {}
    adapter: dict[str, Scalar] = {}


class RunSpec(BaseModel):
    """A whole run: backbone, policy, stream (see the module doc)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    version: Literal[1] = 1
    name: str | None = None
    description: str | None = None
    backbone: BackboneSpec
    policy: str | dict[str, Any] = "cut3r"
    stream: str | None = None

    def policy_source(self) -> str:
        """The policy as :func:`memix.load_policy` takes it (inline mappings as YAML text)."""
        if isinstance(self.policy, str):
            return self.policy
        from memix.policy import load_policy

        return load_policy(self.policy).to_yaml()

    def with_backbone_options(self, options: Mapping[str, Any]) -> RunSpec:
        """A copy with ``options`` merged in: ``adapter.KEY`` keys into ``backbone.adapter``,
        the others into ``backbone.options`` (validated again)."""
        build = dict(self.backbone.options)
        hook = dict(self.backbone.adapter)
        for key, value in options.items():
            if key.startswith("adapter."):
                hook[key.removeprefix("adapter.")] = value
            else:
                build[key] = value
        data = self.model_dump()
        data["backbone"]["options"], data["backbone"]["adapter"] = build, hook
        return _checked(data, "--backbone-option", None, Path.cwd())

    def make_adapter(self) -> Any:
        """The hook-file instance: the registered class built with ``backbone.adapter``."""
        from memix.registry import get_registries

        target = get_registries().backbones.get(self.backbone.name)
        if not isinstance(target, type):
            if self.backbone.adapter:
                raise RunSpecError(
                    f"backbone.adapter: backbone {self.backbone.name!r} is registered as an "
                    "instance and takes no hook-file options",
                    source="<spec>",
                )
            return target
        return target(**self.backbone.adapter)


def parse_backbone_options(items: list[str] | None) -> dict[str, Any]:
    """``--backbone-option KEY=VALUE`` items → a mapping (values parsed as YAML scalars)."""
    from memix.options import parse_options

    return parse_options(items, flag="--backbone-option")


def _adapter_issues(spec: RunSpec, root: Any) -> list[PolicyIssue]:
    """Names the registry and the hook file can check without building a model."""
    from memix.registry import get_registries

    issues: list[PolicyIssue] = []
    backbones = get_registries().backbones
    try:
        target = backbones.get(spec.backbone.name)
    except MemixError as exc:
        return [issue_at(root, ("backbone", "name"), str(exc))]
    if isinstance(target, type) and spec.backbone.adapter:
        params = inspect.signature(target).parameters
        valid = [n for n, p in params.items() if p.kind is p.POSITIONAL_OR_KEYWORD]
        takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
        for key in spec.backbone.adapter:
            if key not in valid and not takes_any:
                issues.append(
                    issue_at(
                        root,
                        ("backbone", "adapter", key),
                        f"backbone {spec.backbone.name!r} has no hook-file option {key!r}; "
                        f"valid: {valid or '(none)'}",
                        key=True,
                    )
                )
    if spec.backbone.config is not None:
        configs = list(target().configs() if isinstance(target, type) else target.configs())
        if configs and spec.backbone.config not in configs:
            issues.append(
                issue_at(
                    root,
                    ("backbone", "config"),
                    f"backbone {spec.backbone.name!r} has no configuration "
                    f"{spec.backbone.config!r}; valid: {configs}",
                )
            )
    return issues


def _relative(value: str | None, base: Path) -> str | None:
    if value is None or os.path.isabs(value):
        return value
    return str(base / value)


def _checked(data: Any, source: str, root: Any, base: Path) -> RunSpec:
    if data is None:
        data = {}
    try:
        spec = RunSpec.model_validate(data)
    except ValidationError as exc:
        issues = check.shape_issues(exc, root, RunSpec, BackboneSpec)
        _raise(issues, source)
    issues = _adapter_issues(spec, root)
    policy = spec.policy
    if isinstance(policy, str) and (base / policy).is_file() and not os.path.isabs(policy):
        policy = str(base / policy)
    try:
        from memix.policy import load_policy

        load_policy(policy)
    except PolicyError as exc:
        issues.append(issue_at(root, ("policy",), str(exc).replace("\n", "; ")))
    if issues:
        _raise(issues, source)
    fixed = spec.model_dump()
    fixed["policy"] = policy
    fixed["backbone"]["weights"] = _relative(spec.backbone.weights, base)
    fixed["stream"] = _relative(spec.stream, base)
    return RunSpec.model_validate(fixed)


def _raise(issues: list[PolicyIssue], source: str) -> None:
    issues = sorted(issues, key=lambda i: (i.line is None, i.line or 0, i.column or 0))
    raise RunSpecError("\n".join(i.format(source) for i in issues), source=source, issues=issues)


def _registered_spec(name: str) -> Path | None:
    from memix.registry import get_registries

    specs = get_registries().run_specs
    if name not in specs:
        return None
    return Path(specs.get(name))


def load_run_spec(source: str | os.PathLike[str] | Mapping[str, Any] | RunSpec) -> RunSpec:
    """Load a run spec from a YAML file, a registered spec name, YAML text or a mapping.

    Raises:
        RunSpecError: not found, not YAML, or invalid (every problem, with line and field).
    """
    if isinstance(source, RunSpec):
        return source
    if isinstance(source, Mapping):
        return _checked(dict(source), "<spec>", None, Path.cwd())
    text_source = os.fspath(source)
    path = Path(text_source)
    if not path.is_file():
        registered = _registered_spec(text_source) if "\n" not in text_source else None
        if registered is not None:
            path = registered
        elif "\n" in text_source or ": " in text_source:
            return _parse(text_source, "<string>", Path.cwd())
        else:
            from memix.registry import get_registries

            names = get_registries().run_specs.names()
            raise RunSpecError(
                f"--spec {text_source}: no such file and no registered run spec of that name; "
                f"registered: {', '.join(names) if names else '(none)'}",
                source=text_source,
            )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunSpecError(f"{path}: cannot read the run spec: {exc}", source=str(path)) from exc
    return _parse(text, str(path), path.resolve().parent)


def _parse(text: str, source: str, base: Path) -> RunSpec:
    try:
        data, root, issues = pyaml.parse(text)
    except pyaml.YamlSyntaxError as exc:
        _raise([exc.issue], source)
    if issues:
        _raise(issues, source)
    return _checked(data, source, root, base)
