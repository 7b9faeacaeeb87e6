"""YAML reading for policies with source positions (private helper of :mod:`memix.policy`).

PyYAML's ``safe_load`` loses positions, so the text is also *composed* into a node tree whose
marks give the line and column of every key and value. A field path from a validation error
(``("selector", "params", "k")``) is looked up in that tree to point the user at a line.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import yaml

Path_ = tuple[str | int, ...]


@dataclass(frozen=True)
class PolicyIssue:
    """One problem in a policy.

    Attributes:
        path: the field path (``("selector", "params", "k")``); empty for the document.
        message: what is wrong and what is valid.
        line: 1-based line in the source, if known.
        column: 1-based column, if known.
    """

    path: Path_
    message: str
    line: int | None = None
    column: int | None = None

    @property
    def dotted(self) -> str:
        """The path as ``selector.params.k`` (list indices as ``[0]``)."""
        out = ""
        for part in self.path:
            out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
        return out

    def format(self, source: str) -> str:
        """``source:line:column: path: message`` (missing parts left out)."""
        where = source
        if self.line is not None:
            where += f":{self.line}"
            if self.column is not None:
                where += f":{self.column}"
        field = f"{self.dotted}: " if self.path else ""
        return f"{where}: {field}{self.message}"


class YamlSyntaxError(Exception):
    """The text is not valid YAML; carries a :class:`PolicyIssue` with the parser's position."""

    def __init__(self, issue: PolicyIssue) -> None:
        self.issue = issue
        super().__init__(issue.message)


def _mark_issue(exc: yaml.YAMLError) -> PolicyIssue:
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    context = getattr(exc, "context", None)
    text = f"YAML syntax error: {problem}"
    if context:
        text += f" ({context})"
    if mark is None:
        return PolicyIssue((), text)
    return PolicyIssue((), text, mark.line + 1, mark.column + 1)


def parse(text: str) -> tuple[Any, yaml.Node | None, list[PolicyIssue]]:
    """Parse YAML text.

    Returns:
        ``(data, root_node, issues)``: the plain data (``yaml.safe_load``), the composed node
        tree for positions (None for an empty document), and structural issues PyYAML
        ignores (duplicate keys).

    Raises:
        YamlSyntaxError: the text is not YAML, or holds more than one document.
    """
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise YamlSyntaxError(_mark_issue(exc)) from exc
    return data, root, _duplicate_keys(root, ())


def _key_text(node: yaml.Node) -> str | None:
    return node.value if isinstance(node, yaml.ScalarNode) else None


def _duplicate_keys(node: yaml.Node | None, path: Path_) -> list[PolicyIssue]:
    issues: list[PolicyIssue] = []
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, yaml.Node] = {}
        for key, value in node.value:
            name = _key_text(key)
            if name is not None and name in seen:
                first = seen[name].start_mark.line + 1
                issues.append(
                    PolicyIssue(
                        (*path, name),
                        f"duplicate key {name!r} (first given at line {first}); keep only one",
                        key.start_mark.line + 1,
                        key.start_mark.column + 1,
                    )
                )
            elif name is not None:
                seen[name] = key
            issues += _duplicate_keys(value, (*path, name if name is not None else "?"))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            issues += _duplicate_keys(item, (*path, i))
    return issues


def locate(
    root: yaml.Node | None, path: Sequence[str | int], *, key: bool = False
) -> tuple[int | None, int | None]:
    """The 1-based (line, column) of ``path`` in the node tree.

    Walks mappings by key and sequences by index as far as the path exists, and returns the
    deepest node reached (so a missing key points at its parent mapping, a shorthand
    ``selector: bottom_k`` at that scalar). With ``key=True`` the position of the last path
    element's *key* is returned (for unknown keys), else that of its value.
    """
    if root is None:
        return None, None
    node: yaml.Node = root
    mark_node: yaml.Node = root
    for part in path:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if _key_text(k) == str(part):
                    mark_node, node = (k if key else v), v
                    break
            else:
                break
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if 0 <= part < len(node.value):
                node = mark_node = node.value[part]
            else:
                break
        else:
            break
    mark = mark_node.start_mark
    return mark.line + 1, mark.column + 1


def issue_at(
    root: yaml.Node | None, path: Sequence[str | int], message: str, *, key: bool = False
) -> PolicyIssue:
    """A :class:`PolicyIssue` positioned by :func:`locate`."""
    line, column = locate(root, path, key=key)
    return PolicyIssue(tuple(path), message, line, column)


# ---- dumping ---------------------------------------------------------------------------


class _Flow(dict):
    """A mapping dumped in YAML flow style (``{name: dot, params: {...}}``)."""


class _Dumper(yaml.SafeDumper):
    pass


def _represent_flow(dumper: yaml.SafeDumper, data: _Flow) -> yaml.Node:
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=True)


_Dumper.add_representer(_Flow, _represent_flow)


def dump(data: dict[str, Any], flow_keys: Sequence[str]) -> str:
    """Dump ``data`` as block YAML, with the values of ``flow_keys`` in flow style."""
    out = {k: (_Flow(v) if k in flow_keys and isinstance(v, dict) else v) for k, v in data.items()}
    return yaml.dump(
        out,
        Dumper=_Dumper,
        sort_keys=False,
        allow_unicode=True,
        default_flow_style=False,
        width=100,
    )
