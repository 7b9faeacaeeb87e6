"""``check_adapter``: the conformance kit every backbone adapter should pass in its CI.

>>> from memix.testing import check_adapter, ToyAdapter
>>> results = check_adapter(ToyAdapter(), lambda: ToyAdapter().build("toy-tiny"), frames)
>>> assert all(r.passed for r in results), results

``make_model()`` must return a model in eval mode; it is called once (the same instance is run
unattached, attached and detached again). ``frames`` are [H, W, 3] uint8 RGB images (≥ 2), fed
through ``adapter.streamer(model)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from memix.adapter import BackboneAdapter, FramePrediction

__all__ = ["CheckResult", "check_adapter", "fingerprint_difference", "model_fingerprint"]

_FIELDS = ("depth", "pts3d_self", "pts3d_world", "conf", "camera_pose")


@dataclass
class CheckResult:
    """One conformance check: ``name``, ``passed`` and a human-readable ``detail``."""

    name: str
    passed: bool
    detail: str = ""

    def __str__(self) -> str:
        return f"[{'PASS' if self.passed else 'FAIL'}] {self.name}: {self.detail}"


def _run(
    adapter: BackboneAdapter,
    model: nn.Module,
    frames: Sequence[Any],
    after_frame: Callable[[int], None] | None = None,
) -> list[FramePrediction]:
    streamer = adapter.streamer(model)
    streamer.reset()
    out = []
    for t, f in enumerate(frames):
        out.append(streamer.step(f))
        if after_frame is not None:
            after_frame(t)
    return out


class _SeamProblem(Exception):
    pass


def _diff(a: list[FramePrediction], b: list[FramePrediction]) -> str | None:
    """None if bit-identical, else where they first differ."""
    for t, (pa, pb) in enumerate(zip(a, b)):
        for field in _FIELDS:
            x, y = np.asarray(getattr(pa, field)), np.asarray(getattr(pb, field))
            if x.shape != y.shape or x.dtype != y.dtype or x.tobytes() != y.tobytes():
                err = float(np.nanmax(np.abs(x - y))) if x.shape == y.shape else float("nan")
                return f"frame {t} {field} differs (max |Δ| = {err:.3g})"
    return None


def model_fingerprint(model: nn.Module) -> dict[str, Any]:
    """Everything :meth:`AttachHandle.detach` must restore: per module, the instance
    ``__dict__`` entries (by identity, tensors by value) and every hook dict."""
    hook_dicts = (
        "_forward_hooks",
        "_forward_pre_hooks",
        "_backward_hooks",
        "_backward_pre_hooks",
        "_forward_hooks_with_kwargs",
        "_forward_pre_hooks_with_kwargs",
        "_forward_hooks_always_called",
        "_state_dict_hooks",
        "_load_state_dict_pre_hooks",
    )
    out: dict[str, Any] = {}
    for name, mod in model.named_modules():
        attrs = {}
        for key, value in vars(mod).items():
            if key in hook_dicts or key in ("_parameters", "_buffers", "_modules"):
                continue
            attrs[key] = id(value)
        out[name] = {
            "class": type(mod),
            "attrs": attrs,
            "hooks": {h: dict(getattr(mod, h, {}) or {}) for h in hook_dicts},
            "params": {k: id(v) for k, v in mod._parameters.items()},
            "buffers": {k: id(v) for k, v in mod._buffers.items()},
            "modules": {k: id(v) for k, v in mod._modules.items()},
        }
    out["__state__"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return out


def fingerprint_difference(a: dict[str, Any], b: dict[str, Any]) -> str | None:
    """None if two :func:`model_fingerprint` results agree, else the first difference."""
    sa, sb = a["__state__"], b["__state__"]
    if sa.keys() != sb.keys():
        return "state_dict keys changed"
    for k in sa:
        if not torch.equal(sa[k], sb[k]):
            return f"parameter/buffer {k} changed"
    for name in a.keys() | b.keys():
        if name == "__state__":
            continue
        if name not in a or name not in b:
            return f"module {name!r} appeared or disappeared"
        for part in ("class", "attrs", "params", "buffers", "modules"):
            if a[name][part] != b[name][part]:
                return f"module {name or '<root>'}: {part} differ"
        for h, d in a[name]["hooks"].items():
            if d.keys() != b[name]["hooks"][h].keys():
                return f"module {name or '<root>'}: {h} differ"
    return None


def _policy(name: str, changes: dict[str, Any] | None = None) -> Any:
    from memix.policy import load_policy

    policy = load_policy(name)
    return policy.override(changes) if changes else policy


def check_adapter(
    adapter: BackboneAdapter,
    make_model: Callable[[], nn.Module],
    frames: Sequence[Any],
    on_check: Callable[[str], None] | None = None,
) -> list[CheckResult]:
    """Run every conformance check; never raises for a failing check (see ``passed``).

    ``on_check(name)`` (optional) is called after each check, e.g. to advance a progress bar.
    """
    from memix.attach import AlreadyAttachedError, attach

    if len(frames) < 2:
        raise ValueError("check_adapter needs at least 2 frames")
    results: list[CheckResult] = []
    model = make_model()
    spec = adapter.state_spec(model)
    layers = spec.num_layers

    def record(name: str, fn: Callable[[], str | None]) -> None:
        try:
            problem = fn()
        except Exception as exc:  # a crashing check is a failing check
            problem = f"raised {type(exc).__name__}: {exc}"
        results.append(CheckResult(name, problem is None, problem or "ok"))
        if on_check is not None:
            on_check(name)

    with torch.no_grad():
        baseline = _run(adapter, model, frames)
    before = model_fingerprint(model)

    def identity(grad: bool) -> Callable[[], str | None]:
        def check() -> str | None:
            with (
                torch.set_grad_enabled(grad),
                attach(model, _policy("cut3r"), adapter=adapter) as h,
            ):
                got = _run(adapter, model, frames)
                if h.session.diagnostics.frames != len(frames):
                    return f"commit ran {h.session.diagnostics.frames}× for {len(frames)} frames"
            diff = _diff(baseline, got)
            return None if diff is None else f"cut3r policy is not bit-exact: {diff}"

        return check

    record("identity_no_grad", identity(False))
    record("identity_grad", identity(True))

    def detach_restores() -> str | None:
        h = attach(model, _policy("ttt3r_memix_per_layer"), adapter=adapter)
        h.detach()
        h = attach(model, _policy("ttt3r_memix"), adapter=adapter)
        h.detach()
        problem = fingerprint_difference(before, model_fingerprint(model))
        if problem:
            return f"after detach: {problem}"
        with torch.no_grad():
            diff = _diff(baseline, _run(adapter, model, frames))
        return None if diff is None else f"outputs after detach: {diff}"

    record("detach_restores_model", detach_restores)

    def double_attach() -> str | None:
        with attach(model, _policy("cut3r"), adapter=adapter):
            try:
                attach(model, _policy("cut3r"), adapter=adapter).detach()
            except AlreadyAttachedError:
                return None
            return "attaching a second time was not refused"

    record("attach_twice_refused", double_attach)

    def no_capture_without_need() -> str | None:
        with torch.no_grad(), attach(model, _policy("cut3r"), adapter=adapter) as h:
            _run(adapter, model, frames)
            step = h.session.last_step
            if step.attention_calls or step.layer_calls:
                return (
                    f"cut3r policy needs no attention/layer seams but the adapter reported "
                    f"{step.attention_calls} attention and {step.layer_calls} layer calls"
                )
        return None

    record("no_capture_when_not_needed", no_capture_without_need)

    def per_layer() -> str | None:
        frozen = _policy(
            "ttt3r_memix_per_layer",
            {"selector": {"name": "none"}, "gate": "none", "first_frame": "masked"},
        )
        with torch.no_grad(), attach(model, frozen, adapter=adapter, record=True) as h:

            def after(t: int) -> None:
                step = h.session.last_step
                if step is None or step.frame != t or step.layer_calls != layers:
                    calls = None if step is None else step.layer_calls
                    raise _SeamProblem(
                        f"frame {t}: layer seam fired {calls}× (expected {layers}) or commit "
                        "did not run"
                    )

            try:
                got = _run(adapter, model, frames, after)
            except _SeamProblem as exc:
                return str(exc)
        if _diff(baseline, got) is None:
            return "per_layer write-back had no effect on the current frame's outputs"
        return None

    record("per_layer_write_back", per_layer)

    def attention() -> str | None:
        with torch.no_grad(), attach(model, _policy("ttsa3r"), adapter=adapter) as h:

            def after(t: int) -> None:
                step = h.session.last_step
                if step.attention_calls != layers:
                    raise _SeamProblem(
                        f"frame {t}: attention reported {step.attention_calls}×, expected "
                        f"{layers} (once per state-decoder layer)"
                    )
                for q, k in step.attention_shapes:
                    ok = len(q) == 4 and len(k) == 4 and q[2] == spec.num_tokens
                    ok = ok and q[:2] == k[:2] and q[3] == k[3] and k[2] > spec.num_prefix_keys
                    if not ok:
                        raise _SeamProblem(
                            f"frame {t}: bad shapes q {q}, k {k} (expected q [B, H, "
                            f"S={spec.num_tokens}, d_h], k [B, H, K > "
                            f"{spec.num_prefix_keys}, d_h])"
                        )
                if not bool(torch.isfinite(step.gate).all()):
                    raise _SeamProblem(f"frame {t}: ttsa3r gate is not finite")

            try:
                _run(adapter, model, frames, after)
            except _SeamProblem as exc:
                return str(exc)
        return None

    record("attention_capture", attention)
    return results
