"""memix plugin registering the ``run``, ``eval`` and ``bench`` commands.

Registered by memix's own pyproject (entry point ``evaluation = "memix.evaluation.plugin"``).
Importing this module (and registering) imports neither torch nor numpy-heavy code: each
command's function imports what it needs when it runs.
"""

from __future__ import annotations

import argparse

from memix.hookspecs import hookimpl

__all__ = ["register_commands"]


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``memix run``, ``memix eval`` and ``memix bench``."""
    from memix.evaluation.bench_cmd import add_bench_parser
    from memix.evaluation.eval_cmd import add_eval_parser
    from memix.evaluation.run_cmd import add_run_parser

    add_run_parser(subparsers)
    add_eval_parser(subparsers)
    add_bench_parser(subparsers)
