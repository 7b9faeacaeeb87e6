"""Module docstrings as ``--help`` text: reStructuredText markup removed.

Command modules keep their docstring as the single description of what the command does
(Sphinx-style roles and literals included); :func:`plain_doc` turns it into the plain text
argparse prints, so ``memix run --help`` shows ``memix run``, not ````memix run````.
"""

from __future__ import annotations

import re

__all__ = ["plain_doc"]

_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`~?([^`<]+?)(?:\s*<[^>]+>)?`")
_LITERAL = re.compile(r"``(.+?)``", re.DOTALL)
_EMPHASIS = re.compile(r"(?<![\w*])\*\*?([^*\s][^*\n]*?)\*\*?(?![\w*])")


def plain_doc(doc: str | None) -> str:
    """``doc`` without roles (``:mod:`a.b``` → ``a.b``; a leading ``~`` keeps the last part),
    double-backtick literals (kept as their text) and ``*emphasis*`` / ``**strong**`` marks."""
    if not doc:
        return ""

    def role(m: re.Match[str]) -> str:
        text = m.group(1).strip()
        return text.rsplit(".", 1)[-1] if m.group(0).split("`", 1)[1].startswith("~") else text

    text = _ROLE.sub(role, doc)
    text = _LITERAL.sub(lambda m: m.group(1), text)
    text = _EMPHASIS.sub(lambda m: m.group(1), text)
    return text.replace("::\n", ":\n")
