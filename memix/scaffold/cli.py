"""The ``memix new-plugin`` command (plugin ``scaffold``, entry point ``memix.scaffold.cli``)."""

from __future__ import annotations

import argparse

from memix.hookspecs import hookimpl


def run(args: argparse.Namespace) -> int:
    """Write the skeleton and print what to do next."""
    from memix.scaffold import generate_plugin

    target = generate_plugin(args.name, args.dir)
    print(f"wrote {target}")
    print("next steps:")
    print(f'  pip install -e "{target}[dev]"   # the plugin, and pytest for its tests')
    print(f"  memix plugins                      # lists backbone {args.name!r}")
    print(f"  python -m pytest {target}/tests    # check_adapter on the stand-in model")
    print(f"  then edit {target}/src/memix_{args.name}/adapter.py for your model")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``new-plugin NAME [--dir D]``."""
    p = subparsers.add_parser(
        "new-plugin",
        help="write a pip-installable backbone plugin skeleton",
        description="Write DIR/memix-plugin-NAME: pyproject with the memix entry point, a "
        "documented hook file (adapter), a stand-in model and a passing test.",
    )
    p.add_argument("name", help="backbone name, lower_snake_case (e.g. 'mymodel')")
    p.add_argument("--dir", default=".", help="parent directory to write into (default: .)")
    p.set_defaults(func=run)


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    """``memix new-plugin``."""
    register(subparsers)
