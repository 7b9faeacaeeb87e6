"""memix plugin ``stream``: registers the stream library's ``memix stream …`` commands.

The commands themselves live in :mod:`memix_stream.cli`, which knows nothing of memix; this
module is the one place they meet the plugin system, so the dependency points downwards
(memix → memix_stream). Registration imports only argparse.
"""

from __future__ import annotations

import argparse

from memix.hookspecs import hookimpl


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    from memix_stream.cli import add_commands

    add_commands(subparsers)
