"""CUT3R checkpoints: safe reading of the official ``.pth``, conversion to safetensors,
strict loading (memory-mapped) with a precise error listing every mismatch.

Official checkpoints are pickles (a dict with ``'model'`` — the state dict — and ``'args'``,
a Hydra/OmegaConf config whose ``model`` field is the constructor expression). They are
read with ``torch.load(weights_only=True)`` and an allowlist of the few OmegaConf classes
needed to rebuild ``args``; nothing else may be unpickled, so a payload that tries to run
code is refused. The configuration is inferred from ``args.model`` (parsed with ``ast``,
never evaluated) and cross-checked with the tensor names and shapes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from .errors import CheckpointError, existing_file, non_finite_tensors, not_safetensors
from .model.config import NAMED_CONFIGS, Cut3rConfig
from .safetensors_io import (
    check_state_dict,
    dtype_kind_problems,
    float32_state,
    load_safetensors,
    mmap_safetensors,
    weight_problems,
)

__all__ = [
    "CheckpointError",
    "check_state_dict",
    "config_from_file",
    "convert",
    "info",
    "load_safetensors",
    "mmap_safetensors",
    "non_finite_tensors",
    "read_metadata",
    "read_official",
]

FORMAT = "memix-cut3r/1"
META_FORMAT = "format"
META_CONFIG = "cut3r_config"
META_CONFIG_NAME = "cut3r_config_name"


# ---------------------------------------------------------------- official .pth
def _omegaconf_allowlist() -> list[Any]:
    """The OmegaConf classes the official ``args`` need (only if omegaconf is installed)."""
    try:
        import omegaconf
        from omegaconf import base, dictconfig, listconfig, nodes
    except ImportError:
        return []
    allow: list[Any] = [
        dictconfig.DictConfig,
        listconfig.ListConfig,
        base.ContainerMetadata,
        base.Metadata,
        nodes.AnyNode,
        nodes.StringNode,
        nodes.IntegerNode,
        nodes.FloatNode,
        nodes.BooleanNode,
        omegaconf.base.Node,
    ]
    import collections
    import typing

    allow += [collections.defaultdict, dict, list, int, typing.Any]
    return allow


def read_official(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], Any]:
    """Read an official checkpoint without executing pickled code.

    Returns ``(state_dict, args)`` (``args`` may be None). A ``'module.'`` prefix on every key
    is stripped as the official loader does.
    """
    existing_file(path)
    path = Path(path)
    _check_pth_magic(path)
    try:
        with torch.serialization.safe_globals(_omegaconf_allowlist()):
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # UnpicklingError, or anything an unsafe payload triggers
        first = (str(e).splitlines() or [""])[0][:300]  # some errors have no message at all
        raise CheckpointError(
            f"{path}: refused to load: {type(e).__name__}: {first} "
            "(only tensors, plain containers and the OmegaConf 'args' config are allowed)"
        ) from None
    if isinstance(ckpt, dict) and "model" in ckpt and isinstance(ckpt["model"], dict):
        sd, args = ckpt["model"], ckpt.get("args")
    elif isinstance(ckpt, dict) and all(isinstance(v, torch.Tensor) for v in ckpt.values()):
        sd, args = ckpt, None
    else:
        found = (
            f"a dict with keys {sorted(map(str, ckpt))[:10]}"
            if isinstance(ckpt, dict)
            else f"a {type(ckpt).__name__}"
        )
        raise CheckpointError(
            f"{path}: expected a dict with 'model' (the state dict) and 'args', or a plain "
            f"state dict of tensors; found {found}"
        )
    if sd and all(k.startswith("module.") for k in sd):
        sd = {k[len("module.") :]: v for k, v in sd.items()}
    bad = [k for k, v in sd.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: non-tensor entries in the state dict: {bad[:5]}")
    return sd, args


def _check_pth_magic(path: Path) -> None:
    """Refuse a file that is not a ``torch.save`` output (a zip archive, or a legacy pickle)
    before ``torch.load`` answers with an unpickling message about ``weights_only``."""
    with open(path, "rb") as f:
        head = f.read(9)
    if not head:
        raise CheckpointError(f"{path}: is empty (0 bytes); give an official CUT3R .pth checkpoint")
    if head.startswith((b"PK\x03\x04", b"\x80")):
        return
    hint = ""
    if head[8:9] == b"{":  # 8-byte header length, then the JSON header
        hint = "; it looks like a safetensors file, which needs no conversion"
        if path.suffix != ".safetensors":
            hint += " (name it *.safetensors)"
    raise CheckpointError(
        f"{path}: not a PyTorch .pth checkpoint (a torch.save zip archive or pickle; the file "
        f"starts with {head[:4]!r}){hint}"
    )


def _args_model_string(args: Any) -> str | None:
    if args is None:
        return None
    if isinstance(args, str):
        return args
    for getter in (lambda a: a.model, lambda a: a["model"]):
        try:
            v = getter(args)
        except Exception:
            continue
        if isinstance(v, str):
            return v
    return None


def infer_config(
    sd: dict[str, torch.Tensor], args: Any = None, name: str | None = None
) -> Cut3rConfig:
    """The configuration of a state dict: from ``args.model`` if present, else from
    ``name``, else from the tensor shapes (head type, widths, depths, state and memory
    sizes; head counts follow the released checkpoints)."""
    s = _args_model_string(args)
    if s is not None:
        try:
            return Cut3rConfig.from_args_string(s)
        except (ValueError, SyntaxError) as e:
            raise CheckpointError(f"cannot read the configuration in args.model: {e}") from e
    if name is not None:
        from .model.config import get_config

        try:
            return get_config(name)
        except ValueError as e:
            raise CheckpointError(str(e)) from None
    return _config_from_shapes(sd)


def _config_from_shapes(sd: dict[str, torch.Tensor]) -> Cut3rConfig:
    def count(prefix: str) -> int:
        idx = {int(k[len(prefix) :].split(".")[0]) for k in sd if k.startswith(prefix)}
        return max(idx) + 1 if idx else 0

    try:
        E = sd["patch_embed.proj.weight"].shape[0]
        D = sd["decoder_embed.weight"].shape[0]
        S = sd["register_tokens.weight"].shape[0]
        M = sd["pose_retriever.mem"].shape[1]
    except KeyError as e:
        raise CheckpointError(f"cannot infer the configuration: tensor {e} is missing") from None
    head = "dpt" if any(k.startswith("downstream_head.dpt_self.") for k in sd) else "linear"
    base = dict(NAMED_CONFIGS["cut3r-512-dpt" if head == "dpt" else "cut3r-224-linear"])
    base.update(
        enc_embed_dim=E,
        dec_embed_dim=D,
        state_size=S,
        local_mem_size=M,
        enc_depth=count("enc_blocks."),
        dec_depth=count("dec_blocks."),
        ray_enc_depth=count("enc_blocks_ray_map."),
        rgb_head=any(".rgb_proj." in k or ".dpt_rgb." in k for k in sd),
    )
    try:
        return Cut3rConfig.from_dict(base)
    except ValueError as e:
        raise CheckpointError(
            f"cannot infer the configuration from the tensor shapes ({e}); pass a named "
            f"configuration (--config): {', '.join(NAMED_CONFIGS)}"
        ) from None


def config_name_of(cfg: Cut3rConfig) -> str | None:
    """The named configuration equal (architecture-wise) to ``cfg``, if any."""
    for name, kw in NAMED_CONFIGS.items():
        ref = Cut3rConfig.from_dict(kw).with_options(
            encoder_rope_dtype=cfg.encoder_rope_dtype,
            pose_query_after_reset=cfg.pose_query_after_reset,
            state_write_rule=cfg.state_write_rule,
            freeze=cfg.freeze,
        )
        if ref == cfg.with_options(img_size=ref.img_size):
            return name
    return None


# ---------------------------------------------------------------- checks
def expected_state(cfg: Cut3rConfig) -> dict[str, torch.Tensor]:
    """The state dict of a model of ``cfg`` on the meta device (names, shapes, dtypes)."""
    from .model import Cut3rModel

    with torch.device("meta"):
        m = Cut3rModel(cfg)
    return m.state_dict()


def expected_manifest(cfg: Cut3rConfig) -> dict[str, tuple[int, ...]]:
    """Names and shapes of the state dict of ``cfg`` (built on the meta device)."""
    return {k: tuple(v.shape) for k, v in expected_state(cfg).items()}


# ---------------------------------------------------------------- conversion
def convert(
    src: str | os.PathLike, dst: str | os.PathLike, config: str | None = None
) -> tuple[Cut3rConfig, int]:
    """Official ``.pth`` → ``.safetensors`` with the configuration in the metadata.

    Every tensor is checked against the inferred configuration first. Aliased tensors
    (the DPT head's ``scratch.layer_rn.*``) are stored as separate copies. The output is
    written atomically. Returns ``(config, number of tensors)``.
    """
    from memix.atomic import atomic_path
    from memix.errors import InputError
    from memix.run_folder import check_replaceable_file, is_safetensors
    from safetensors.torch import save_file

    dst = Path(dst)
    if dst.is_dir():
        raise CheckpointError(f"{dst}: is a folder; give the output .safetensors file name")
    if not dst.parent.is_dir():
        raise CheckpointError(f"{dst}: the folder {dst.parent} does not exist")
    try:  # never replace the source, nor a file that is not a safetensors file
        check_replaceable_file(
            dst, "OUT", is_kind=is_safetensors, kind="a safetensors file", inputs={"IN": src}
        )
    except InputError as exc:
        raise CheckpointError(str(exc)) from None
    sd, args = read_official(src)
    cfg = infer_config(sd, args, config)
    model_sd = expected_state(cfg)
    check_state_dict(sd, {k: tuple(v.shape) for k, v in model_sd.items()}, str(src))
    kinds = dtype_kind_problems(sd, model_sd)  # what loading would refuse: never write it
    if kinds:
        raise CheckpointError(f"{src}: " + kinds[0])
    flat: dict[str, torch.Tensor] = {}
    seen: set[int] = set()
    for k, v in sd.items():
        t = v.detach().to("cpu").contiguous()
        ptr = t.untyped_storage().data_ptr()
        flat[k] = t.clone() if ptr in seen else t
        seen.add(ptr)
    meta = {
        META_FORMAT: FORMAT,
        META_CONFIG: json.dumps(cfg.to_dict()),
        META_CONFIG_NAME: config_name_of(cfg) or "",
        "source": Path(src).name,
    }
    _, problems = float32_state(flat)  # what loading would refuse: NaN / inf, float32 overflow
    if problems:
        raise CheckpointError(f"{src}: " + "; ".join(problems))
    try:  # temp file + os.replace, with the usual file mode (memix.atomic)
        with atomic_path(dst) as tmp:
            save_file(flat, str(tmp), metadata=meta)
    except Exception as e:
        raise CheckpointError(f"{dst}: cannot write: {e}") from e
    return cfg, len(flat)


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The string metadata of a safetensors file."""
    from safetensors import safe_open

    existing_file(path)
    path = Path(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except Exception as e:
        raise not_safetensors(path, e) from None


def config_from_file(path: str | os.PathLike) -> Cut3rConfig | None:
    """The configuration stored by :func:`convert` in a safetensors file, or None."""
    meta = read_metadata(path)
    if META_CONFIG not in meta:
        return None
    try:
        data = json.loads(meta[META_CONFIG])
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
        return Cut3rConfig.from_dict(data)
    except (ValueError, TypeError) as e:
        raise CheckpointError(
            f"{path}: the metadata entry {META_CONFIG!r} is not a valid CUT3R configuration "
            f"({e}); pass config=... (or --config) to use a named configuration"
        ) from None


def info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary of a converted ``.safetensors`` or an official ``.pth`` checkpoint.

    ``problems`` lists what loading would refuse: tensors missing, unexpected or mis-shaped
    for the configuration, NaN / inf values, float64 values beyond float32's range."""
    existing_file(path)
    path = Path(path)
    if path.suffix == ".safetensors":
        meta = read_metadata(path)
        sd = mmap_safetensors(path)  # validates the header as loading does
        cfg = config_from_file(path)
        fmt = meta.get(META_FORMAT, "safetensors (no memix metadata)")
        if cfg is None:
            cfg = _config_from_shapes(
                {k: torch.empty(v.shape, device="meta") for k, v in sd.items()}
            )
    else:
        sd, args = read_official(path)
        cfg = infer_config(sd, args)
        fmt = "official CUT3R checkpoint (pickle, read with weights_only=True)"
    shapes = {k: tuple(v.shape) for k, v in sd.items()}
    dtypes = sorted({str(v.dtype) for v in sd.values()})
    # the checks loading runs (reads every tensor once for its values)
    problems = weight_problems(sd, expected_state(cfg), str(path))
    n_el = 0
    for s in shapes.values():
        k = 1
        for d in s:
            k *= d
        n_el += k
    return {
        "file": str(path),
        "format": fmt,
        "config_name": config_name_of(cfg),
        "config": cfg.to_dict(),
        "num_tensors": len(shapes),
        "num_elements": n_el,
        "dtypes": dtypes,
        "problems": problems,
    }
