"""Validation of ``memix/Reconstruction-v0`` actions against their Gymnasium spaces.

Each check returns the decoded value or raises a ``ValueError`` that names the action entry
and what would be valid; nothing is rounded or clipped (a mask entry 2 is not "write", a
``k`` of 1.5 is not 1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from memix_stream.envs.replay import integer_value


def discrete_value(v: Any, n: int, what: str, meaning: str = "") -> int:
    """``v`` as an int in ``0..n-1`` (a ``Discrete(n)`` element); ``meaning`` explains the
    values in the error."""
    value = integer_value(v, what)
    if not 0 <= value < n:
        hint = f" ({meaning})" if meaning else ""
        raise ValueError(f"{what} must be in 0..{n - 1}{hint}, got {value}")
    return value


def binary_mask(m: Any, size: int, what: str = "write mask") -> np.ndarray:
    """``m`` as a bool [size] array (a ``MultiBinary(size)`` element).

    Accepted: any array-like of bools, integers or floats whose entries are exactly 0 or 1, of
    ``size`` entries (a [1, size] row is flattened). Anything else — a value 2, −1, 0.5, NaN,
    another length, strings — is refused naming the first bad entry.
    """
    try:
        arr = np.asarray(m)
    except Exception as exc:  # ragged nested lists and the like
        raise ValueError(f"{what} must be an array of {size} zeros and ones ({exc})") from None
    if arr.dtype == object or not (arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.number)):
        raise ValueError(f"{what} must hold numbers 0/1 or booleans, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise ValueError(f"{what} must hold real 0/1 values, got complex numbers")
    flat = arr.reshape(-1)
    if arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] != 1) or flat.shape != (size,):
        raise ValueError(f"{what} must have {size} entries (one per state token), got shape "
                         f"{arr.shape}")  # fmt: skip
    if flat.dtype == np.bool_:
        return flat.copy()
    bad = ~((flat == 0) | (flat == 1))  # NaN compares unequal to both
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{what} entries must be 0 (keep) or 1 (write); entry {i} is {flat[i].item()!r} "
            f"({int(bad.sum())} of {size} entries are not 0/1)"
        )
    return flat == 1
