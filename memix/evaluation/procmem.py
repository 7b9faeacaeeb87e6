"""Process memory probes on Linux: ``/proc/self/status`` fields and the resettable peak RSS.

``peak_rss_bytes`` reads ``VmHWM`` (the peak resident set); ``reset_peak_rss`` writes 5 to
``/proc/self/clear_refs``, which resets that peak to the current RSS, so the next reading is
the peak since the reset. Used by ``memix bench``, ``benchmarks/`` and memory tests.
"""

from __future__ import annotations

__all__ = ["peak_rss_bytes", "reset_peak_rss", "status_kb"]


def status_kb(field: str) -> int:
    """The value of ``field`` (e.g. ``VmRSS``, ``VmHWM``) in /proc/self/status, in kB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def peak_rss_bytes() -> int:
    """Peak resident set size of this process (``VmHWM``), in bytes."""
    return status_kb("VmHWM") * 1024


def reset_peak_rss() -> bool:
    """Reset the peak RSS to the current RSS; False where the kernel does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False
