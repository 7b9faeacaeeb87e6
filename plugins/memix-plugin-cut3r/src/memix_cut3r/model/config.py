"""Configuration of the CUT3R model (``ARCroco3DStereo``) and its named presets.

:class:`Cut3rConfig` holds every constructor argument of the official
``ARCroco3DStereoConfig`` that changes the network (the CroCo defaults filled in),
plus two inference-numerics options that are not part of the official config:

* ``encoder_rope_dtype``: ``"float16"`` rounds the image encoder's q/k to float16 around
  RoPE, as the official CUT3R / TTT3R / TTSA3R code does; ``"float32"`` is the MeMix code.
* ``pose_query_after_reset``: the pose query of the frame after a ``reset``:
  ``"retriever"`` (CUT3R, MeMix, TTSA3R: query the reset pose memory) or ``"pose_token"``
  (TTT3R's streaming path: the learned pose token, like on frame 0).
* ``state_write_rule``: ``"masked"`` (CUT3R, TTT3R, MeMix: the state is written only where
  ``img_mask & update``) or ``"ttsa3r"`` (the TTSA3R repository: after the first frame of a
  stream or of a reset, the state is written whatever ``img_mask``/``update`` say — its gate
  is not multiplied by them; the pose memory stays masked).
"""

from __future__ import annotations

import ast
import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

INF = math.inf

_SUPPORTED_HEADS = ("linear", "dpt")


@dataclass(frozen=True)
class Cut3rConfig:
    """Every architecture argument of ARCroco3DStereo (official names), CroCo defaults filled.

    Sizes: E = ``enc_embed_dim``, D = ``dec_embed_dim``, S = ``state_size``,
    M = ``local_mem_size``, L = ``dec_depth``. Images must have H and W multiples of
    ``patch_size`` (16).
    """

    output_mode: str = "pts3d+pose"
    head_type: str = "linear"
    depth_mode: tuple[str, float, float] = ("exp", -INF, INF)
    conf_mode: tuple[str, float, float] = ("exp", 1.0, INF)
    pose_mode: tuple[str, float, float] = ("exp", -INF, INF)
    freeze: str = "none"
    landscape_only: bool = False
    patch_embed_cls: str = "PatchEmbedDust3R"
    ray_enc_depth: int = 2
    state_size: int = 324
    local_mem_size: int = 256
    state_pe: str = "2d"
    state_dec_num_heads: int = 16
    depth_head: bool = False
    rgb_head: bool = False
    pose_conf_head: bool = False
    pose_head: bool = False
    img_size: tuple[int, int] = (224, 224)
    patch_size: int = 16
    enc_embed_dim: int = 768
    enc_depth: int = 12
    enc_num_heads: int = 12
    dec_embed_dim: int = 512
    dec_depth: int = 8
    dec_num_heads: int = 16
    mlp_ratio: float = 4.0
    norm_im2_in_dec: bool = True
    pos_embed: str = "cosine"
    # ---- inference options (not in the official config) ----
    encoder_rope_dtype: Literal["float16", "float32"] = "float16"
    pose_query_after_reset: Literal["retriever", "pose_token"] = "retriever"
    state_write_rule: Literal["masked", "ttsa3r"] = "masked"

    def __post_init__(self) -> None:
        problems = []
        if self.head_type not in _SUPPORTED_HEADS:
            problems.append(f"head_type={self.head_type!r} (valid: {_SUPPORTED_HEADS})")
        if self.output_mode != "pts3d+pose" or not self.pose_head:
            problems.append(
                f"output_mode={self.output_mode!r}, pose_head={self.pose_head} "
                "(only 'pts3d+pose' with pose_head=True, as in both released checkpoints)"
            )
        if self.depth_head or self.pose_conf_head:
            problems.append("depth_head / pose_conf_head must be False")
        if not self.pos_embed.startswith("RoPE"):
            problems.append(f"pos_embed={self.pos_embed!r} (only 'RoPE<freq>' is supported)")
        if self.state_pe not in ("2d", "1d"):
            problems.append(f"state_pe={self.state_pe!r} (valid: '2d', '1d')")
        for name, heads, dim in (
            ("enc", self.enc_num_heads, self.enc_embed_dim),
            ("dec", self.dec_num_heads, self.dec_embed_dim),
            ("state_dec", self.state_dec_num_heads, self.dec_embed_dim),
        ):
            if dim % heads or (dim // heads) % 4:
                problems.append(
                    f"{name}: width {dim} / {heads} heads must give a head width divisible by 4"
                )
        if self.enc_embed_dim % 16 or (self.enc_embed_dim // 16) % 4:
            problems.append("enc_embed_dim must split into 16 ray-encoder heads of width % 4 == 0")
        if self.encoder_rope_dtype not in ("float16", "float32"):
            problems.append(f"encoder_rope_dtype={self.encoder_rope_dtype!r}")
        if self.pose_query_after_reset not in ("retriever", "pose_token"):
            problems.append(f"pose_query_after_reset={self.pose_query_after_reset!r}")
        if self.state_write_rule not in ("masked", "ttsa3r"):
            problems.append(f"state_write_rule={self.state_write_rule!r}")
        if self.conf_mode is None or self.conf_mode[0] not in ("exp", "sigmoid"):
            problems.append(f"conf_mode={self.conf_mode!r}")
        if problems:
            raise ValueError("unsupported CUT3R configuration: " + "; ".join(problems))

    # ---- derived ----
    @property
    def rope_freq(self) -> float:
        """RoPE base frequency parsed from ``pos_embed`` ('RoPE100' -> 100.0)."""
        return float(self.pos_embed[len("RoPE") :])

    @property
    def state_grid(self) -> tuple[int, int] | None:
        """(rows, cols) of the 2D state positions (``state_pe='2d'``), else None."""
        if self.state_pe != "2d":
            return None
        width = self.state_width
        return (math.ceil(self.state_size / width), width)

    @property
    def state_width(self) -> int:
        """Official row width of the 2D state grid: int(sqrt(S)), +1 if odd."""
        w = int(self.state_size**0.5)
        return w + 1 if w % 2 == 1 else w

    def with_options(self, **kw: Any) -> Cut3rConfig:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (infinities as the strings 'inf' / '-inf')."""
        d = asdict(self)
        return _jsonify(d)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Cut3rConfig:
        """Build from :meth:`to_dict` output or from official ``ARCroco3DStereoConfig`` kwargs.

        Infinities may be given as the strings 'inf' / '-inf' (as in oracle fixtures).
        Unknown keys raise ``ValueError`` naming them.
        """
        names = {f.name for f in fields(cls)}
        d = _unjsonify(dict(d))
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown CUT3R config keys {unknown}; valid: {sorted(names)}")
        for key in ("depth_mode", "conf_mode", "pose_mode", "img_size"):
            if key in d and d[key] is not None:
                d[key] = tuple(d[key])
        return cls(**d)

    @classmethod
    def from_args_string(cls, args: str) -> Cut3rConfig:
        """Parse the official checkpoint's ``args.model`` string without executing it.

        Example: ``"ARCroco3DStereo(ARCroco3DStereoConfig(state_size=768, ...))"``. Only
        literals, tuples/lists, ``inf`` and unary minus are accepted.
        """
        try:
            tree = ast.parse(args.strip(), mode="eval")
        except SyntaxError as e:
            raise ValueError(f"checkpoint args string is not a Python expression: {e}") from e
        call = _find_config_call(tree.body)
        if call is None:
            raise ValueError(
                f"no ARCroco3DStereoConfig(...) call in checkpoint args string: {args[:200]!r}"
            )
        kwargs = {kw.arg: _literal(kw.value) for kw in call.keywords if kw.arg is not None}
        if call.args:
            raise ValueError(
                "ARCroco3DStereoConfig(...) with positional arguments is not supported"
            )
        # the official loader replaces ManyAR_PatchEmbed by PatchEmbedDust3R and forces
        # landscape_only=False; neither changes parameters
        kwargs["patch_embed_cls"] = "PatchEmbedDust3R"
        kwargs["landscape_only"] = False
        return cls.from_dict(kwargs)


def _find_config_call(node: ast.AST) -> ast.Call | None:
    for sub in ast.walk(node):
        if isinstance(sub, ast.Call):
            fn = sub.func
            name = fn.id if isinstance(fn, ast.Name) else getattr(fn, "attr", None)
            if name == "ARCroco3DStereoConfig":
                return sub
    return None


def _literal(node: ast.AST) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, (ast.Tuple, ast.List)):
        return tuple(_literal(e) for e in node.elts)
    if isinstance(node, ast.Name):
        table = {"inf": INF, "True": True, "False": False, "None": None}
        if node.id in table:
            return table[node.id]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _literal(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "float" and node.args:
        return float(_literal(node.args[0]))
    raise ValueError(f"unsupported expression in checkpoint args: {ast.dump(node)[:120]}")


def _jsonify(x: Any) -> Any:
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if isinstance(x, (list, tuple)):
        return [_jsonify(v) for v in x]
    if isinstance(x, dict):
        return {k: _jsonify(v) for k, v in x.items()}
    return x


def _unjsonify(x: Any) -> Any:
    if isinstance(x, str) and x in ("inf", "-inf", "+inf"):
        return float(x)
    if isinstance(x, list):
        return [_unjsonify(v) for v in x]
    if isinstance(x, tuple):
        return tuple(_unjsonify(v) for v in x)
    if isinstance(x, dict):
        return {k: _unjsonify(v) for k, v in x.items()}
    return x


_RELEASED = dict(
    freeze="encoder",
    state_size=768,
    state_pe="2d",
    pos_embed="RoPE100",
    rgb_head=True,
    pose_head=True,
    output_mode="pts3d+pose",
    enc_embed_dim=1024,
    enc_depth=24,
    enc_num_heads=16,
    dec_embed_dim=768,
    dec_depth=12,
    dec_num_heads=12,
    landscape_only=False,
)

_TINY = dict(
    freeze="encoder",
    state_size=56,
    state_pe="2d",
    pos_embed="RoPE100",
    rgb_head=True,
    pose_head=True,
    img_size=(64, 64),
    output_mode="pts3d+pose",
    enc_embed_dim=128,
    enc_depth=2,
    enc_num_heads=4,
    dec_embed_dim=96,
    dec_num_heads=4,
    state_dec_num_heads=6,
    local_mem_size=16,
    landscape_only=False,
)

NAMED_CONFIGS: dict[str, dict[str, Any]] = {
    "cut3r-224-linear": dict(_RELEASED, img_size=(224, 224), head_type="linear"),
    "cut3r-512-dpt": dict(_RELEASED, img_size=(512, 512), head_type="dpt"),
    "cut3r-tiny-224linear": dict(_TINY, head_type="linear", dec_depth=3),
    "cut3r-tiny-512dpt": dict(_TINY, head_type="dpt", dec_depth=4),
    "cut3r-mini": dict(
        _TINY,
        img_size=(224, 224),
        state_size=256,
        enc_embed_dim=256,
        enc_depth=4,
        enc_num_heads=4,
        dec_embed_dim=192,
        dec_depth=4,
        dec_num_heads=4,
        state_dec_num_heads=4,
        local_mem_size=64,
        head_type="linear",
    ),
    # The shipped trained model's architecture (memix_cut3r.named_weights); its weights file
    # stores the same configuration, so --config and --weights cut3r-synth-tiny agree.
    "cut3r-synth-tiny": dict(
        output_mode="pts3d+pose",
        head_type="linear",
        freeze="none",
        ray_enc_depth=1,
        state_size=64,
        local_mem_size=16,
        state_pe="2d",
        state_dec_num_heads=4,
        rgb_head=False,
        pose_head=True,
        img_size=(48, 64),
        patch_size=8,
        enc_embed_dim=192,
        enc_depth=6,
        enc_num_heads=6,
        dec_embed_dim=64,
        dec_depth=4,
        dec_num_heads=4,
        pos_embed="RoPE100",
        landscape_only=False,
        encoder_rope_dtype="float32",
    ),
}
"""Named configurations. The tiny ones follow the oracle fixtures' ``model_config``;
``cut3r-synth-tiny`` is the architecture of the shipped trained weights of that name."""

PREPROCESS_SIZE: dict[str, int] = {
    "cut3r-224-linear": 224,
    "cut3r-512-dpt": 512,
    "cut3r-tiny-224linear": 224,
    "cut3r-tiny-512dpt": 512,
    "cut3r-mini": 224,
    "cut3r-synth-tiny": 64,
}
"""The official demo's ``size`` argument used to preprocess images for each configuration."""


def get_config(name: str, **options: Any) -> Cut3rConfig:
    """The named configuration, with inference ``options`` (e.g. ``encoder_rope_dtype``)."""
    if name not in NAMED_CONFIGS:
        import difflib

        close = difflib.get_close_matches(name, NAMED_CONFIGS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"unknown CUT3R configuration {name!r}{hint}; valid: {list(NAMED_CONFIGS)}"
        )
    return Cut3rConfig.from_dict(dict(NAMED_CONFIGS[name], **options))


def preprocess_size_for(cfg: Cut3rConfig) -> int:
    """The default preprocessing ``size`` for a config.

    The official rule: 224 for linear heads, else 512. A model built for smaller images
    (``img_size`` below that, e.g. the shipped 64×48 synthetic-room model) is given its own
    long side instead, so frames are not upsampled beyond what it was trained on.
    """
    official = 224 if cfg.head_type == "linear" else 512
    return min(official, max(cfg.img_size))
