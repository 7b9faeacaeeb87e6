"""memix plugin ``stream``: registers the stream library's ``memix stream …`` commands.

The commands themselves live in :mod:`memix.stream_cli`, above the stream library; this
module is the one place they meet the plugin system, so the dependency points downwards
(memix → memix_stream). Registration imports only argparse.
"""

from __future__ import annotations

import argparse

from memix.hookspecs import hookimpl


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    from memix.stream_cli import add_commands

    add_commands(subparsers)
