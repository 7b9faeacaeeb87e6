"""The ``memix`` command line.

Subcommands come from the ``register_commands`` hook: memix's own (``plugins``, ``policy``,
``demo``) from :mod:`memix.builtins.commands`, others from installed plugins. memix's own
plugins add their commands first, so a plugin that takes a core command's name (``run``) is
reported and skipped, never the core command; so is a plugin whose ``register_commands``
raises (``SystemExit`` included).

Errors a user can cause (:class:`memix.errors.MemixError`: bad policy, unknown component,
strict-mode plugin failure, ...) are printed as one message without a traceback; the exit
status is then 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings
from collections.abc import Sequence
from typing import Any

import memix
from memix.errors import MemixError

EXIT_USAGE = 2
"""Exit status for user errors (also argparse's usage-error status)."""

_command_origins: dict[str, str] = {}


def command_origins() -> dict[str, str]:
    """{subcommand: plugin that added it} for the parser built last."""
    return dict(_command_origins)


class CommandConflictError(MemixError):
    """A plugin tried to add a subcommand whose name is taken."""


class _GuardedSubparsers:
    """The subparsers action as handed to one plugin: refuses taken names, records origins."""

    def __init__(self, action: argparse._SubParsersAction, plugin: str) -> None:
        self._action = action
        self._plugin = plugin

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        for candidate in (name, *kwargs.get("aliases", ())):
            if candidate in self._action.choices:
                raise CommandConflictError(
                    f"subcommand {candidate!r} is already provided by plugin "
                    f"{_command_origins.get(candidate, '?')!r}"
                )
        parser = self._action.add_parser(name, **kwargs)
        _command_origins[name] = self._plugin
        return parser

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._action, attr)


def build_parser(pm: Any | None = None) -> argparse.ArgumentParser:
    """The top-level parser with every plugin's subcommands."""
    from memix.plugins import get_plugin_manager, is_interrupt

    pm = pm or get_plugin_manager()
    parser = argparse.ArgumentParser(
        prog="memix",
        description="Inference-time state-update policies for recurrent streaming 3D "
        "reconstruction (CUT3R, TTT3R, TTSA3R, MeMix).",
    )
    parser.add_argument("--version", action="version", version=f"memix {memix.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _command_origins.clear()
    # memix's own commands first: a plugin adding `run` meets it taken and fails, not the core
    for impl in pm.core_first(pm.hook.register_commands.get_hookimpls()):
        guarded = _GuardedSubparsers(subparsers, impl.plugin_name)
        try:
            impl.function(**({"subparsers": guarded} if "subparsers" in impl.argnames else {}))
        except BaseException as exc:  # sys.exit() in a plugin's hook must not end memix
            if is_interrupt(exc):
                raise
            pm.record_failure(impl.plugin_name, "hook register_commands", exc)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    from memix.plugins import MemixPluginWarning

    if issubclass(category, MemixPluginWarning) or category.__name__ == "StreamWarning":
        text = str(message).removeprefix("memix: ")
        print(f"memix: warning: {text}", file=sys.stderr)
    else:
        _original_showwarning(message, category, filename, lineno, file, line)


_original_showwarning = warnings.showwarning


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 1 command failure, 2 user error)."""
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
            func = getattr(args, "func", None)
            if func is None:
                parser.print_help()
                return 0
            status = int(func(args) or 0)
            sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
            return status
        except MemixError as exc:
            print(f"memix: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("memix: interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:
            return _broken_pipe()


EXIT_BROKEN_PIPE = 141
"""128 + SIGPIPE: what a Unix tool killed by a closed pipe (``memix … | head``) exits with."""


def _broken_pipe() -> int:
    """The reader of stdout went away: stop quietly, as Unix tools do. stdout is pointed at
    /dev/null so the interpreter's final flush does not fail a second time."""
    import os

    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    return EXIT_BROKEN_PIPE


if __name__ == "__main__":  # pragma: no cover
    # run the imported module's main so plugins see one `memix.cli` (not `__main__`)
    from memix.cli import main as _main

    sys.exit(_main())
