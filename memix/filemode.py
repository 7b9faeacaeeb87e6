"""Permission bits for files memix creates through a temporary file.

``tempfile.mkstemp`` creates its file with mode 0600 whatever the umask, so a result written
atomically (temp file, then ``os.replace``) would be readable by its owner only, unlike a
file opened with ``open(path, "w")``. Writers call :func:`match_umask` on the temp file
before renaming it, so results get the usual ``0666 & ~umask`` (0644 under umask 022).
"""

from __future__ import annotations

import os


def match_umask(path: str | os.PathLike[str]) -> None:
    """Give ``path`` the mode ``open()`` would have created it with (``0o666 & ~umask``)."""
    mask = os.umask(0o022)  # the umask can only be read by setting it
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)
