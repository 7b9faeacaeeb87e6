"""JSON Schema for policy files, enriched with the registered components (private)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from memix._policy_check import COMPONENT_FIELDS
from memix.registry import Registries

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def build_schema(policy_model: type[BaseModel], registries: Registries) -> dict[str, Any]:
    """The policy schema where each component field is ``anyOf`` its registered variants.

    Each variant is ``{name: <const>, params: <that component's Params schema>}``; the string
    shorthand is an ``enum`` of the names. A component that cannot be imported gets a generic
    ``params: object`` so the schema is still produced.
    """
    params_models: dict[tuple[str, str], type[BaseModel]] = {}
    for field, attr in COMPONENT_FIELDS.items():
        registry = getattr(registries, attr)
        for name in registry.names():
            try:
                model = registry.params_model(name)
            except Exception:  # an unimportable component must not break the schema
                model = None
            if isinstance(model, type) and issubclass(model, BaseModel):
                params_models[(field, name)] = model
    unique = list(dict.fromkeys([policy_model, *params_models.values()]))
    refs, top = models_json_schema([(m, "validation") for m in unique])
    defs = top.get("$defs", {})
    policy_ref = refs[(policy_model, "validation")]["$ref"].split("/")[-1]
    schema = dict(defs.pop(policy_ref))
    props = dict(schema["properties"])
    for field, attr in COMPONENT_FIELDS.items():
        names = getattr(registries, attr).names()
        variants: list[dict[str, Any]] = [{"type": "string", "enum": names}]
        for name in names:
            model = params_models.get((field, name))
            params = refs[(model, "validation")] if model is not None else {"type": "object"}
            variants.append(
                {
                    "type": "object",
                    "properties": {"name": {"const": name}, "params": params},
                    "required": ["name"],
                    "additionalProperties": False,
                }
            )
        prop = {k: v for k, v in props[field].items() if k in {"description", "title"}}
        prop["anyOf"] = variants
        props[field] = prop
    schema["properties"] = props
    out: dict[str, Any] = {"$schema": SCHEMA_DIALECT, **schema}
    defs.pop("ComponentRef", None)
    if defs:
        out["$defs"] = defs
    return out
