"""Import the official CUT3R / TTT3R / TTSA3R model from an upstream source tree.

Used only by ``bench_vs_official.py`` and ``profile_cut3r.py``: nothing of the upstream
code is copied or committed; the user points ``--tree`` at a checkout (benchmarks/README.md
says how to get one). The tree's ``src`` folder is put on ``sys.path`` and
``dust3r.model.ARCroco3DStereo`` is imported from it.

Two run-time adjustments, both needed to run the official code on a CPU at all, neither
changing its arithmetic:

* Without the compiled ``curope`` extension the official code falls back to a PyTorch RoPE
  that looks angles up in a cos/sin table indexed by position, built in the q/k dtype; it
  cannot index the pose token's position (−1, −1). :func:`allow_negative_rope_positions`
  extends the same table to start at the smallest position (angle = pos · inv_freq, as the
  CUDA kernel computes it), which is how the oracle fixtures were produced.
* Its import prints a warning about the missing extension; that line is swallowed.
"""

from __future__ import annotations

import contextlib
import io
import sys
import types
from pathlib import Path
from typing import Any

import torch

TREE_KINDS = {"cut3r": "CUT3R/CUT3R", "ttt3r": "Inception3D/TTT3R", "ttsa3r": "anonus2357/ttsa3r"}

HOW_TO_GET = (
    "point --tree at a checkout of the official code ({repos}), e.g. "
    "`git clone https://github.com/CUT3R/CUT3R /work/upstream/CUT3R` (only its src/ folder "
    "is used; see benchmarks/README.md for its extra pip packages)"
)


class OfficialTreeError(RuntimeError):
    """The upstream tree is missing, incomplete, or its dependencies are not installed."""


def how_to_get() -> str:
    """One line telling the user how to obtain an upstream tree."""
    return HOW_TO_GET.format(repos=", ".join(TREE_KINDS.values()))


def tree_kind(tree: Path) -> str:
    """'ttt3r' if the tree's model has TTT3R's ``model_update_type``, 'ttsa3r' if it has
    TTSA3R's previous-frame tensors, else 'cut3r'."""
    src = (Path(tree) / "src" / "dust3r" / "model.py").read_text(errors="replace")
    if "model_update_type" in src:
        return "ttt3r"
    if "prev_new_state_feat" in src:
        return "ttsa3r"
    return "cut3r"


def open_tree(tree: Path, variant: str | None) -> tuple[types.ModuleType, str, str]:
    """Import the tree's model and check that it runs ``variant`` (default: the tree's own).
    Returns (module, tree kind, variant); raises :class:`OfficialTreeError` saying why not."""
    official = import_official(tree)
    kind = tree_kind(tree)
    variant = variant or kind
    if variant != kind and not (variant == "cut3r" and kind == "ttt3r"):
        raise OfficialTreeError(
            f"--variant {variant} needs a {variant} tree (a ttt3r tree also runs cut3r); "
            f"{tree} is a {kind} tree"
        )
    return official, kind, variant


def import_official(tree: Path) -> types.ModuleType:
    """Import ``dust3r.model`` from ``tree/src`` (once per process) and return it."""
    tree = Path(tree).expanduser().resolve()
    model_py = tree / "src" / "dust3r" / "model.py"
    if not model_py.is_file():
        raise OfficialTreeError(f"{tree}: no src/dust3r/model.py here; {how_to_get()}")
    loaded = sys.modules.get("dust3r.model")
    if loaded is not None:
        if Path(loaded.__file__).resolve() != model_py:
            raise OfficialTreeError(
                f"dust3r.model is already imported from {loaded.__file__}; one tree per process"
            )
        return loaded
    sys.path.insert(0, str(tree / "src"))
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import dust3r.model as official
    except ModuleNotFoundError as e:
        raise OfficialTreeError(
            f"{tree}: the official code needs the Python package {e.name!r}: "
            "pip install transformers accelerate einops roma (benchmarks/README.md)"
        ) from None
    return official


def allow_negative_rope_positions(rope: torch.nn.Module) -> None:
    """Let the official PyTorch RoPE fallback take negative positions (the pose token's).

    Replaces the instance's ``forward`` by the same table lookup with a table starting at
    min(position, 0); the table is built exactly as the fallback builds it (float32 angles
    rounded to the q/k dtype, cos/sin in that dtype) and cached per (width, range, dtype).
    No-op for the compiled CUDA RoPE.
    """
    if not hasattr(rope, "apply_rope1d"):
        return
    cache: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}

    def tables(d: int, lo: int, hi: int, device: torch.device, dtype: torch.dtype):
        key = (d, lo, hi, device, dtype)
        if key not in cache:
            inv_freq = 1.0 / (rope.base ** (torch.arange(0, d, 2).float().to(device) / d))
            t = torch.arange(lo, hi + 1, device=device, dtype=inv_freq.dtype)
            freqs = torch.einsum("i,j->ij", t, inv_freq).to(dtype)
            freqs = torch.cat((freqs, freqs), dim=-1)
            cache[key] = (freqs.cos(), freqs.sin())
        return cache[key]

    def forward(tokens: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        d = tokens.size(3) // 2
        lo = min(int(positions.min()), 0)
        cos, sin = tables(d, lo, int(positions.max()), tokens.device, tokens.dtype)
        idx = positions - lo
        y, x = tokens.chunk(2, dim=-1)
        y = rope.apply_rope1d(y, idx[:, :, 0], cos, sin)
        x = rope.apply_rope1d(x, idx[:, :, 1], cos, sin)
        return torch.cat((y, x), dim=-1)

    rope.forward = forward


def official_config_kwargs(config: Any) -> dict[str, Any]:
    """``ARCroco3DStereoConfig`` keyword arguments of one of our ``Cut3rConfig`` (our
    inference-only options dropped)."""
    d = {k: v for k, v in vars(config).items() if not k.startswith("_")}
    for k in ("encoder_rope_dtype", "pose_query_after_reset", "state_write_rule"):
        d.pop(k, None)
    return d


def build_official(
    official: types.ModuleType, config: Any, state_dict: dict[str, torch.Tensor], kind: str
) -> torch.nn.Module:
    """The official model of ``config`` holding the very tensors of ``state_dict`` (shared,
    not copied: both models read one set of weights), in eval mode."""
    kwargs = official_config_kwargs(config)
    if kind == "ttt3r":
        kwargs["model_update_type"] = "ttt3r"
    cfg = official.ARCroco3DStereoConfig(**kwargs)
    with torch.device("meta"), contextlib.redirect_stdout(io.StringIO()):
        model = official.ARCroco3DStereo(cfg)
    missing = set(model.state_dict()) ^ set(state_dict)
    if missing:
        raise OfficialTreeError(
            f"state-dict names differ between our model and the official one: {sorted(missing)[:5]}"
        )
    model.load_state_dict(state_dict, strict=True, assign=True)
    allow_negative_rope_positions(model.rope)
    for m in model.modules():  # every block keeps its own reference to the shared RoPE
        rope = getattr(m, "rope", None)
        if rope is not None and rope is not model.rope:
            allow_negative_rope_positions(rope)
    return model.eval()


def official_stream(model: torch.nn.Module, kind: str, views: Any) -> tuple[list, Any]:
    """Run the official streaming entry point over ``views`` (any iterable, consumed one view
    at a time): CUT3R and TTSA3R ``forward_recurrent``, TTT3R ``forward_recurrent_lighter``.
    Returns (per-frame outputs, views)."""
    method = model.forward_recurrent_lighter if kind == "ttt3r" else model.forward_recurrent
    return method(views, device="cpu")
