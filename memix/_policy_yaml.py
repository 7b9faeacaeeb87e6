"""YAML reading for policies with source positions (private helper of :mod:`memix.policy`).

PyYAML's ``safe_load`` loses positions, so the text is also *composed* into a node tree whose
marks give the line and column of every key and value. A field path from a validation error
(``("selector", "params", "k")``) is looked up in that tree to point the user at a line.

Reading is bounded (:class:`_BoundedLoader`): a recursive alias, nesting deeper than
:data:`MAX_DEPTH` levels and a document whose aliases expand to more than
:data:`MAX_NODES` nodes ("billion laughs") are refused with the position where the limit was
crossed, before anything downstream (or PyYAML's own recursive composer) could hang or
overflow the stack.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import yaml

Path_ = tuple[str | int, ...]

MAX_DEPTH = 32
"""Deepest nesting of mappings and sequences accepted (aliases expanded); policies need ~5."""
MAX_NODES = 100_000
"""Most nodes (keys, values, items) a document may expand to through aliases."""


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
    """The text is not valid YAML, or exceeds a reading limit (:data:`MAX_DEPTH`,
    :data:`MAX_NODES`, a recursive alias); carries a :class:`PolicyIssue` with the position."""

    def __init__(self, issue: PolicyIssue) -> None:
        self.issue = issue
        super().__init__(issue.message)


class YamlLimitError(yaml.MarkedYAMLError):
    """Valid YAML that memix refuses to read: a recursive alias, too deep, or too large."""


class _BoundedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses recursive aliases, deep nesting and alias bombs.

    The composer is recursive (one Python frame chain per nesting level), so the depth is
    checked *before* descending; the expanded size and depth of every composed node are
    computed once (aliases reuse the anchored node's numbers), so checking costs O(text).
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._open: set[str] = set()
        self._extent: dict[int, tuple[int, int]] = {}  # id(node) -> (expanded nodes, depth)

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self._open:
                raise YamlLimitError(
                    problem=f"alias *{event.anchor} refers to a node that contains it (a "
                    "recursive alias); a policy cannot hold recursive data",
                    problem_mark=event.start_mark,
                )
            return super().compose_node(parent, index)
        if isinstance(event, yaml.CollectionStartEvent) and self._depth >= MAX_DEPTH:
            raise YamlLimitError(
                problem=f"nested more than {MAX_DEPTH} levels deep; a policy needs only a few",
                problem_mark=event.start_mark,
            )
        anchor = event.anchor if isinstance(event, yaml.CollectionStartEvent) else None
        self._depth += 1
        if anchor is not None:
            self._open.add(anchor)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
            if anchor is not None:
                self._open.discard(anchor)
        self._measure(node)
        return node

    def _measure(self, node: yaml.Node) -> None:
        if isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        else:
            children = []
        sizes = [self._extent.get(id(c), (1, 1)) for c in children]
        size = 1 + sum(n for n, _ in sizes)
        depth = 1 + max((d for _, d in sizes), default=0)
        if size > MAX_NODES:
            raise YamlLimitError(
                problem=f"this value expands to more than {MAX_NODES:,} nodes through aliases "
                "(*name references to &name anchors); refused (a policy needs a few dozen)",
                problem_mark=node.start_mark,
            )
        if depth > MAX_DEPTH:
            raise YamlLimitError(
                problem=f"this value nests more than {MAX_DEPTH} levels deep through aliases "
                "(*name references to &name anchors); a policy needs only a few",
                problem_mark=node.start_mark,
            )
        self._extent[id(node)] = (size, depth)


def _compose(text: str) -> yaml.Node | None:
    loader = _BoundedLoader(text)
    try:
        return loader.get_single_node()
    finally:
        loader.dispose()


def load_value(text: str) -> Any:
    """``yaml.safe_load(text)`` within the reading limits (for CLI ``KEY=VALUE`` values).

    Raises:
        yaml.YAMLError: not YAML, or :class:`YamlLimitError`.
    """
    loader = _BoundedLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def value_problem(exc: yaml.YAMLError) -> str:
    """What is wrong with a CLI ``KEY=VALUE`` value, in one line (PyYAML's own text spans
    several, with a caret drawing): ``is not valid YAML (column 3: expected ',' or ']', but got
    '<stream end>', while parsing a flow sequence)`` or ``is refused (column 33: nested ...)``.
    """
    if isinstance(exc, yaml.reader.ReaderError):
        what = f"character #x{exc.character:04x}" if isinstance(exc.character, int) else "byte"
        return f"is not valid YAML (position {exc.position + 1}: {what}: {exc.reason})"
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    if mark is not None:  # a value is mostly one line: then the column alone
        line = f"line {mark.line + 1}, " if mark.line else ""
        problem = f"{line}column {mark.column + 1}: {problem}"
    if isinstance(exc, YamlLimitError):
        return f"is refused ({problem})"
    context = getattr(exc, "context", None)
    return f"is not valid YAML ({problem}{f', {context}' if context else ''})"


def shown_item(item: str, limit: int = 60) -> str:
    """A CLI argument as quoted in an error message, cut to ``limit`` characters."""
    return repr(item if len(item) <= limit else item[: limit - 1] + "…")


def _mark_issue(exc: yaml.YAMLError) -> PolicyIssue:
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    context = getattr(exc, "context", None)
    text = problem if isinstance(exc, YamlLimitError) else f"YAML syntax error: {problem}"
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
        YamlSyntaxError: the text is not YAML, holds more than one document, or exceeds a
            reading limit (recursive alias, :data:`MAX_DEPTH`, :data:`MAX_NODES`).
    """
    try:
        root = _compose(text)
        data = load_value(text)  # composed again: construction rewrites merge keys in place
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
