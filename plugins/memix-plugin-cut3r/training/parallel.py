"""Data-parallel training on one machine: N worker processes, one share of every batch each.

Why: on a 2-core CPU one process with two threads trains about 1.5x the frames per second
of one thread (docs/experiments.md §2.9), because the ops of this small network are too
small to split well across threads. Two single-thread processes that each take half of
the batch's windows, and sum their gradients, use both cores fully.

The contract, which makes an N-process run the same run as a 1-process one:

* Every worker draws the *whole* batch ``step`` (batches are a function of seed and step)
  and keeps the contiguous share of its windows that :func:`shard` gives it.
* :func:`cut3r_loss` is a mean over windows of equal size (a batch's windows all have T
  frames), so worker r scales its loss by n_r / B and the sum over workers of the scaled
  gradients is the gradient of the whole batch. Only float rounding differs.
* Parameters start equal (same seed, or the same checkpoint) and every worker applies the
  same summed gradient, so they stay equal; rank 0 alone logs, validates and checkpoints.

Workers are forked, so a training cache loaded before :func:`launch` is shared by them
(copy-on-write pages that are only read) instead of being loaded once per worker.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
import torch.multiprocessing as mp


def shard(n: int, rank: int, world: int) -> slice:
    """The contiguous share of ``n`` windows of worker ``rank`` of ``world`` (sizes differ
    by at most one; a worker may get none when ``n < world``)."""
    if not 0 <= rank < world:
        raise ValueError(f"rank must be in 0..{world - 1}, got {rank}")
    lo = rank * n // world
    hi = (rank + 1) * n // world
    return slice(lo, hi)


class Replicas:
    """The collective operations of one worker (a no-op for a single-process run)."""

    def __init__(self, rank: int = 0, world: int = 1) -> None:
        self.rank = rank
        self.world = world

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def share(self, n: int) -> tuple[slice, float]:
        """This worker's :func:`shard` of ``n`` windows and its fraction of them."""
        own = shard(n, self.rank, self.world)
        return own, (own.stop - own.start) / n

    def sum_(self, t: torch.Tensor) -> torch.Tensor:
        """Sum ``t`` over workers, in place; returns ``t``."""
        if self.world > 1:
            dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t

    def sum_grads_(self, params: list[torch.nn.Parameter]) -> None:
        """Replace every parameter's gradient by its sum over workers.

        A worker without a gradient for a parameter (no windows in this batch) counts as
        zero. A parameter that no worker has a gradient for (one off the loss's path, such
        as CUT3R's unused ray encoder) keeps ``grad = None``, so the optimiser skips it
        (no weight decay) exactly as in a one-process run.
        """
        if self.world == 1:
            return
        has = torch.tensor([p.grad is not None for p in params], dtype=torch.float32)
        dist.all_reduce(has, op=dist.ReduceOp.SUM)
        flags = [h > 0 for h in has.tolist()]
        for p, used in zip(params, flags, strict=True):
            if not used:
                p.grad = None
            elif p.grad is None:
                p.grad = torch.zeros_like(p)
        live = [p for p, used in zip(params, flags, strict=True) if used]
        if not live:
            return
        flat = torch.cat([p.grad.reshape(-1) for p in live])
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        i = 0
        for p in live:
            n = p.numel()
            p.grad.copy_(flat[i : i + n].view_as(p))
            i += n

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()


def _worker(rank: int, world: int, init_file: str, fn: Callable[..., Any], args: tuple) -> None:
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        code = fn(Replicas(rank, world), *args)
        if code:
            raise SystemExit(code)
    finally:
        dist.destroy_process_group()


def launch(procs: int, fn: Callable[..., Any], *args: Any, fork_one: bool = False) -> int:
    """Run ``fn(replicas, *args)`` in ``procs`` forked workers; 0 when all succeed.

    ``procs == 1`` calls ``fn`` in this process unless ``fork_one`` (a caller that runs
    many cases forks each, so that no worker is forked from a process whose OpenMP
    threads have already run). A worker's exception is raised here
    (``torch.multiprocessing.ProcessRaisedException``, with the worker's traceback) after
    the other workers are stopped.
    """
    if procs < 1:
        raise ValueError(f"procs must be >= 1, got {procs}")
    if procs == 1 and not fork_one:
        return int(fn(Replicas(), *args) or 0)
    with tempfile.TemporaryDirectory(prefix="memix-train-") as tmp:
        init_file = str(Path(tmp) / "rendezvous")
        mp.start_processes(
            _worker, args=(procs, init_file, fn, args), nprocs=procs, start_method="fork"
        )
    return 0


def cpu_count() -> int:
    """CPUs this process may run on (the affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1
