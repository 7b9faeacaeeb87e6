"""Optional parts of memix and the pip extra that installs each.

The core (policies, plugins, the update engine, streams, ``memix run / bench / check``'s
streaming) needs only the packages in ``pyproject.toml``'s ``dependencies``. Scoring and plots
(``memix eval``, ``memix run``'s pose output, ``memix demo``) need ``memix[eval]`` (scipy,
matplotlib); ``memix eval --ray`` needs ``memix[ray]``; reading Foxglove protobuf recordings
needs ``memix[foxglove]``; writing streams (``memix stream convert / synth``, whose poses become
quaternions through scipy) needs ``memix[convert]``. :func:`require` turns a missing package
into one line naming the extra to install.
"""

from __future__ import annotations

import importlib

from memix.errors import InputError

__all__ = ["EXTRAS", "require"]

EXTRAS: dict[str, tuple[str, ...]] = {
    "eval": ("scipy", "matplotlib"),
    "convert": ("scipy",),
    "ray": ("ray",),
    "foxglove": ("mcap_protobuf", "foxglove_schemas_protobuf"),
}
"""Extra name → the modules it provides."""


def require(extra: str, command: str) -> None:
    """Raise :class:`InputError` naming ``pip install 'memix[extra]'`` if a module of ``extra``
    cannot be imported (``command`` is what needs it, e.g. ``"memix eval"``)."""
    for module in EXTRAS[extra]:
        try:
            importlib.import_module(module)
        except ImportError:
            raise InputError(
                f"{command} needs the '{extra}' extra ({module} is not installed): "
                f"pip install 'memix[{extra}]'"
            ) from None
