"""Replay one oracle fixture with its cost measured: wall time and peak memory.

:func:`replay_measured` runs :func:`memix_cut3r.oracle.run_fixture` and
:func:`~memix_cut3r.oracle.compare` in a fresh child process, so that

* memory stays bounded: one model exists at a time, and everything it allocated is given back
  to the system when the child exits (a full-size fixture builds about 3 GB of float32);
* the peak is the fixture's own: the child's peak resident set size (``ru_maxrss``), which
  covers torch's allocations too (``tracemalloc`` would not see them).

:func:`fixture_elements` tells full-size fixtures (the released widths and depths, hundreds of
millions of weights) from the tiny ones without building anything.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import resource
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

FULL_SIZE_ELEMENTS = 200_000_000
"""A fixture with at least this many state-dict elements counts as full size (the tiny DPT
configuration has 72.6 M, the released ``cut3r_224_linear`` 748 M)."""


@dataclass
class Measured:
    """One fixture's replay: the comparison (None if the replay raised), its cost, any error."""

    name: str
    passed: bool
    statistic: str
    rtol: float
    worst: float
    failures: list[str]
    seconds: float
    peak_bytes: int
    error: str | None = None


def fixture_elements(path: Path) -> int:
    """State-dict elements of a fixture: ``config.json → weights.num_state_dict_elements``,
    else the sum over ``keys.json`` shapes (0 if neither can be read)."""
    path = Path(path)
    try:
        n = json.loads((path / "config.json").read_text()).get("weights", {})
        if isinstance(n.get("num_state_dict_elements"), int):
            return int(n["num_state_dict_elements"])
        keys = json.loads((path / "keys.json").read_text())
        return sum(math.prod(shape) for _name, shape, _alias in keys)
    except (OSError, ValueError, TypeError):
        return 0


def is_full_size(path: Path) -> bool:
    """True for a fixture at the released model size (see :data:`FULL_SIZE_ELEMENTS`)."""
    return fixture_elements(path) >= FULL_SIZE_ELEMENTS


def _peak_rss_bytes() -> int:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024  # Linux: KiB


def _replay(path: str) -> Measured:
    from . import oracle

    start = time.perf_counter()
    fx = oracle.load_fixture(Path(path))
    tol = fx.config.get("tolerance", {})
    try:
        cmp = oracle.compare(fx, oracle.run_fixture(fx))
    except Exception as exc:  # reported as a failed fixture, with its one-line reason
        return Measured(
            fx.name,
            False,
            str(tol.get("statistic", "?")),
            float(tol.get("rtol", math.nan)),
            math.inf,
            [f"{fx.name}: {type(exc).__name__}: {exc}"],
            time.perf_counter() - start,
            _peak_rss_bytes(),
            error=f"{type(exc).__name__}: {exc}",
        )
    return Measured(
        fx.name,
        cmp.passed,
        cmp.statistic,
        cmp.rtol,
        max(cmp.worst.values(), default=0.0),
        list(cmp.failures),
        time.perf_counter() - start,
        _peak_rss_bytes(),
    )


def _child(path: str, out: Connection) -> None:
    out.send(_replay(path))
    out.close()


def replay_measured(path: Path, *, in_process: bool = False) -> Measured:
    """Replay and compare one fixture; time and peak memory measured (see the module doc).

    ``in_process``: run here instead of in a child (the peak is then the process's peak so
    far, not the fixture's own).
    """
    if in_process:
        return _replay(str(path))
    ctx = multiprocessing.get_context("spawn")
    receiver, sender = ctx.Pipe(duplex=False)  # a pipe: no semaphores to leak, unlike a Queue
    proc = ctx.Process(target=_child, args=(str(path), sender), daemon=True)
    start = time.perf_counter()
    proc.start()
    sender.close()  # the child holds the sending end now
    result: Measured | None = None
    try:
        while result is None:
            if receiver.poll(1.0):
                try:
                    result = receiver.recv()
                except EOFError:  # the child closed the pipe without an answer
                    break
            elif not proc.is_alive():  # died without an answer (killed for memory, …)
                break
    finally:
        receiver.close()
        if result is None and proc.is_alive():
            proc.terminate()
        proc.join()
    if result is None:
        name = Path(path).name
        why = f"the replay process died (exit status {proc.exitcode})"
        return Measured(
            name, False, "?", math.nan, math.inf, [f"{name}: {why}"],
            time.perf_counter() - start, 0, error=why,
        )  # fmt: skip
    return result
