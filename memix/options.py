"""``KEY=VALUE`` command-line options (``--streamer-opt``, ``--backbone-option``) parsed as
bounded YAML values: one helper below the run specs and the evaluation commands."""

from __future__ import annotations

from typing import Any

from memix.errors import InputError

__all__ = ["parse_options"]


def parse_options(items: list[str] | None, flag: str = "--streamer-opt") -> dict[str, Any]:
    """``["crop=false", "size=512"]`` → ``{"crop": False, "size": 512}`` (values parsed as YAML,
    within the policy reader's limits on depth and alias expansion).

    Raises:
        InputError: not ``KEY=VALUE``, or the value is not (bounded) YAML.
    """
    import yaml

    from memix._policy_yaml import load_value, shown_item, value_problem

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"{flag} {shown_item(item)}: expected KEY=VALUE, e.g. crop=false")
        try:
            out[key.strip()] = load_value(value)
        except yaml.YAMLError as exc:
            raise InputError(f"{flag} {shown_item(item)}: the value {value_problem(exc)}") from exc
    return out
