"""``memix check BACKBONE``: the conformance kit against an installed backbone plugin.

Runs :func:`memix.testing.check_adapter` on a model from the adapter's ``build()`` plus a
seam probe, and prints a pass/fail table (exit status 1 if any check fails, 2 for an unknown
backbone). Rows:

* ``seams_found`` — with a recording engine that asks for everything, one frame drives
  ``begin_frame`` once, ``attention`` and ``layer`` once per state layer, ``commit`` once;
  ``first_frame`` is True exactly at the stream start; the lazy token sources have the
  documented shapes.
* ``identity_no_grad`` / ``identity_grad`` — the ``cut3r`` (identity) policy is bit-exact.
  Under grad the reference is the unattached model *under grad* too: some models are not
  bit-identical between grad modes on their own (``nn.MultiheadAttention``'s inference fast
  path), which is no fault of the adapter.
* ``detach_restores_model``, ``attach_twice_refused``, ``no_capture_when_not_needed``,
  ``per_layer_write_back``, ``attention_capture`` — from ``check_adapter``.

This module is the plugin ``conformance`` (entry point ``memix.conformance_cli``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from memix.errors import MemixError
from memix.hookspecs import hookimpl

__all__ = [
    "CheckUsageError",
    "conformance_results",
    "format_table",
    "probe_seams",
    "register",
    "run",
]


class CheckUsageError(MemixError):
    """Bad ``memix check`` arguments (frame count, frame size)."""


class _ProbeEngine:
    """An UpdateEngine that asks for every seam, records calls and changes nothing."""

    needs_attention = True
    needs_layers = True
    prefix_read = "all"

    def __init__(self, spec: Any) -> None:
        self.spec = spec
        self.frames: list[dict[str, Any]] = []
        self.problems: list[str] = []

    def _shape(self, what: str, t: Any, expect: tuple[Any, ...]) -> None:
        shape = tuple(t.shape)
        if len(shape) != len(expect) or any(
            e is not None and s != e for s, e in zip(shape, expect)
        ):
            want = ", ".join("·" if e is None else str(e) for e in expect)
            self.problems.append(f"{what} has shape {list(shape)}, expected [{want}]")

    def reset(self) -> None:
        """Nothing per stream to forget."""

    def begin_frame(self, tokens: Any) -> None:
        d = self.spec.dim
        self.frames.append({"first": tokens.first_frame, "attention": 0, "layer": 0, "commit": 0})
        self._shape("prev_state", tokens.prev_state, (None, self.spec.num_tokens, d))
        self._shape("image_tokens()", tokens.image_tokens(), (None, None, d))
        self._shape("encoder_tokens()", tokens.encoder_tokens(), (None, None, None))
        self._tokens = tokens

    def attention(self, layer: int, q: Any, k: Any, scale: float) -> None:
        self.frames[-1]["attention"] += 1
        self._shape(f"attention({layer}) q", q, (None, None, self.spec.num_tokens, None))
        self._shape(f"attention({layer}) k", k, (q.shape[0], q.shape[1], None, q.shape[3]))

    def layer(self, layer: int, layer_input: Any, layer_output: Any) -> Any:
        self.frames[-1]["layer"] += 1
        return layer_output

    def commit_slot(self, name: str, prev: Any, candidate: Any) -> Any:
        return candidate  # adapter API v2: every slot written densely

    def prefix_read_mask(self) -> Any:
        return None

    def commit(self, prev_state: Any, candidate: Any) -> Any:
        self.frames[-1]["commit"] += 1
        self._shape("commit candidate", candidate, tuple(prev_state.shape))
        self._shape("decoded_tokens()", self._tokens.decoded_tokens(), (None, None, self.spec.dim))
        return candidate


def probe_seams(adapter: Any, model: Any, frames: Sequence[Any]) -> tuple[bool, str]:
    """Drive two frames through a recording engine that asks for every seam.

    Returns:
        ``(passed, detail)``: detail lists the problems, or summarises the seams found.
    """
    import torch

    spec = adapter.state_spec(model)
    engine = _ProbeEngine(spec)
    handles = list(adapter.install(model, engine))
    try:
        with torch.no_grad():
            _stream(adapter, model, frames[:2])
    finally:
        for h in reversed(handles):
            h.remove()
    problems = list(engine.problems)
    if len(engine.frames) != 2:
        problems.append(f"begin_frame ran {len(engine.frames)}× for 2 frames")
    for t, fr in enumerate(engine.frames):
        layers = spec.num_layers
        for seam, want in (("commit", 1), ("attention", layers), ("layer", layers)):
            if fr[seam] != want:
                problems.append(f"frame {t}: {seam} ran {fr[seam]}×, expected {want}")
        if fr["first"] != (t == 0):
            problems.append(f"frame {t}: first_frame={fr['first']}, expected {t == 0}")
    if problems:
        more = f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""
        return False, "; ".join(problems[:3]) + more
    return True, (
        f"{len(handles)} seams; per frame begin_frame 1×, attention {spec.num_layers}×, "
        f"layer {spec.num_layers}×, commit 1×"
    )


def _stream(adapter: Any, model: Any, frames: Sequence[Any]) -> list[Any]:
    streamer = adapter.streamer(model)
    streamer.reset()
    return [streamer.step(image) for image in frames]


def _first_difference(a: Sequence[Any], b: Sequence[Any]) -> str | None:
    import numpy as np

    for t, (pa, pb) in enumerate(zip(a, b)):
        for field in ("depth", "pts3d_self", "pts3d_world", "conf", "camera_pose"):
            x, y = np.asarray(getattr(pa, field)), np.asarray(getattr(pb, field))
            if x.shape != y.shape or x.dtype != y.dtype or x.tobytes() != y.tobytes():
                return f"frame {t} {field} differs"
    return None


def _identity_under_grad(adapter: Any, model: Any, frames: Sequence[Any]) -> str | None:
    import torch

    from memix.attach import attach

    with torch.enable_grad():
        reference = _stream(adapter, model, frames)
        with attach(model, "cut3r", adapter=adapter):
            got = _stream(adapter, model, frames)
    diff = _first_difference(reference, got)
    return None if diff is None else f"cut3r policy is not bit-exact under grad: {diff}"


def conformance_results(
    adapter: Any,
    make_model: Callable[[], Any],
    frames: Sequence[Any],
    on_check: Callable[[str], None] | None = None,
) -> list[Any]:
    """``seams_found`` followed by :func:`memix.testing.check_adapter`'s results
    (``on_check(name)`` after each check, for a progress bar)."""
    from memix.testing import CheckResult, check_adapter

    try:
        passed, detail = probe_seams(adapter, make_model(), frames)
    except Exception as exc:
        passed, detail = False, f"raised {type(exc).__name__}: {exc}"
    results = [CheckResult("seams_found", passed, detail)]
    if on_check is not None:
        on_check("seams_found")
    checks = check_adapter(adapter, make_model, frames, on_check=on_check)
    for i, r in enumerate(checks):
        if r.name == "identity_grad" and not r.passed:
            try:
                problem = _identity_under_grad(adapter, make_model(), frames)
            except Exception as exc:
                problem = f"raised {type(exc).__name__}: {exc}"
            detail = "ok (reference: the unattached model under grad)"
            checks[i] = CheckResult(r.name, problem is None, problem or detail)
    return results + checks


def format_table(results: Sequence[Any]) -> str:
    """A fixed-width ``check | result | detail`` table with a summary line."""
    width = max(len("check"), *(len(r.name) for r in results))
    lines = [f"{'check':<{width}}  result  detail", f"{'-' * width}  ------  ------"]
    lines += [
        f"{r.name:<{width}}  {'PASS' if r.passed else 'FAIL':<6}  {r.detail}" for r in results
    ]
    passed = sum(r.passed for r in results)
    lines.append(f"{passed}/{len(results)} checks passed")
    return "\n".join(lines)


CHECK_COUNT_HINT = 12
"""About how many checks ``memix check`` runs (the progress bar's total; it grows if more)."""


def run(args: argparse.Namespace) -> int:
    """Build the backbone, run the checks, print the table; 1 if any check failed."""
    from memix.evaluation.runner import resolve_backbone_weights
    from memix.progress import progress_bar
    from memix.registry import get_registries
    from memix.sizes import parse_wxh
    from memix.testing import random_frames

    try:
        width, height = parse_wxh(args.size, "memix check: --size")
    except MemixError as exc:
        raise CheckUsageError(str(exc)) from None
    if args.frames < 2:
        raise CheckUsageError(f"memix check: --frames must be >= 2, got {args.frames}")
    if args.threads < 1:
        raise CheckUsageError(f"memix check: --threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    adapter = get_registries().backbones.get(args.backbone)()
    weights, note = resolve_backbone_weights(args.backbone, args.config, args.weights)
    if note:
        print(note, file=sys.stderr)
    frames = random_frames(args.frames, size=(height, width), seed=args.seed)

    def make_model() -> Any:
        return adapter.build(args.config, weights)

    bar = progress_bar(
        CHECK_COUNT_HINT, desc=f"check {args.backbone}", unit="check", enabled=not args.no_progress
    )

    def advance(name: str) -> None:
        if bar.n + 1 > (bar.total or 0):
            bar.total = bar.n + 1
        bar.set_postfix_str(name)
        bar.update(1)

    try:
        results = conformance_results(adapter, make_model, frames, on_check=advance)
    finally:
        bar.close()
    if args.config:
        model = f"config {args.config}"
    elif weights:
        model = f"weights {args.weights or Path(weights).stem}"
    else:
        model = "default config, seeded random weights"
    print(f"memix check {args.backbone} ({model}, {args.frames} frames {width}x{height})")
    print(format_table(results))
    return 0 if all(r.passed for r in results) else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``check BACKBONE [--config C] [--weights W] [--frames N] [--size WxH] [--seed S]``."""
    from memix.evaluation.runner import DEFAULT_THREADS, THREADS_HELP

    p = subparsers.add_parser(
        "check",
        help="run the adapter conformance kit on an installed backbone",
        description="Run memix.testing.check_adapter (and a seam probe) on a model built by "
        "the backbone plugin; exit 1 if any check fails. Without --weights and --config the "
        "backbone's shipped weights are used (cut3r: cut3r-synth-tiny, under two minutes on a "
        "laptop CPU); --config alone builds that configuration with seeded random weights.",
    )
    p.add_argument("backbone", help="registered backbone name (see `memix plugins`)")
    p.add_argument(
        "--config",
        default=None,
        help="named configuration; without --weights: seeded random weights",
    )
    p.add_argument(
        "--weights",
        default=None,
        help="weights file or shipped name (default: the backbone's shipped weights if any)",
    )
    p.add_argument("--frames", type=int, default=3, help="frames per check stream (>= 2)")
    p.add_argument(
        "--size",
        default="96x64",
        help="frame size WIDTHxHEIGHT before the backbone resizes (default 96x64)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random frames")
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS, help=THREADS_HELP)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    """``memix check``."""
    register(subparsers)
