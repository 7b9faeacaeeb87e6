"""Run an oracle parity fixture (``shared/oracle/<name>/``) on this implementation.

A fixture holds a tiny ``ARCroco3DStereo`` configuration, seeded random weights (rebuilt
with the fixture root's ``make_weights.py``), the views fed to the official code, every
output of every frame and the recurrent state around every frame; see the fixture
README. :func:`run_fixture` replays the views through :class:`Cut3rModel` as the fixture's run
spec says (:func:`fixture_run_spec`: the shipped spec of the official code path that made it
sets the numerics options, the hook-file options and the policy) and :func:`compare` applies
the README's tolerance.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from memix.errors import InputError

from . import oracle_weights
from .model import Cut3rConfig, Cut3rModel

OUTPUT_KEYS = (
    "pts3d_in_self_view",
    "conf_self",
    "rgb",
    "camera_pose",
    "pts3d_in_other_view",
    "conf",
)


def fixture_spec_name(fx: Fixture) -> str:
    """The shipped run spec (:mod:`memix_cut3r.specs`) whose numerics made ``fx``.

    Chosen from the official tree that ran the fixture, its entry point and its policy:

    * CUT3R (any path): ``official_cut3r``.
    * TTT3R: its streaming path (``forward_recurrent_lighter``) ``official_ttt3r``, its
      batched ``_forward_impl`` ``official_ttt3r_batched``.
    * TTSA3R: streaming ``forward_recurrent`` ``official_ttsa3r``, else
      ``official_ttsa3r_batched``.
    * MeMix: ``official_memix`` (policy ``cut3r_memix``) or ``official_memix_ttt3r``
      (``ttt3r_memix``).

    Raises:
        FixtureSpecError: no shipped spec reproduces the fixture's tree and policy.
    """
    tree = fx.tree_kind
    method = str(fx.config.get("entry_point", {}).get("model_method", ""))
    policy = str(fx.config.get("policy", "cut3r"))
    if tree == "ttt3r":
        name = "official_ttt3r" if "lighter" in method else "official_ttt3r_batched"
    elif tree == "ttsa3r":
        streaming = "forward_recurrent" in method
        name = "official_ttsa3r" if streaming else "official_ttsa3r_batched"
    elif tree == "memix":
        name = "official_memix_ttt3r" if policy.startswith("ttt3r") else "official_memix"
    elif tree == "cut3r":
        name = "official_cut3r"
    else:
        raise FixtureSpecError(
            f"{fx.path}: official tree {tree!r} has no shipped run spec "
            "(known trees: cut3r, ttt3r, ttsa3r, memix)"
        )
    return name


class FixtureSpecError(InputError):
    """A fixture whose official code path no shipped run spec reproduces."""


def fixture_run_spec(fx: Fixture) -> Any:
    """The :class:`memix.run_spec.RunSpec` the fixture is replayed from (numerics, hook-file
    options and policy come from it alone; the fixture adds its tiny model configuration,
    its weights and the policy's k / patch overrides for its state size).

    Raises:
        FixtureSpecError: no spec fits, or the spec's policy or encoder RoPE dtype disagrees
            with what the fixture says ran.
    """
    from memix.run_spec import load_run_spec

    from .specs import SPECS

    name = fixture_spec_name(fx)
    spec = load_run_spec(SPECS[name])
    policy = str(fx.config.get("policy", "cut3r"))
    if spec.policy != policy:
        raise FixtureSpecError(
            f"{fx.path}: policy {policy!r}, but run spec {name} (the {fx.tree_kind} tree's) "
            f"runs {spec.policy!r}"
        )
    stated = fx.config.get("numerics", {}).get("encoder_rope_qk_dtype")
    used = spec.backbone.options.get("encoder_rope_dtype")
    if stated is not None and stated != used:
        raise FixtureSpecError(
            f"{fx.path}: numerics.encoder_rope_qk_dtype {stated!r}, but run spec {name} sets "
            f"encoder_rope_dtype {used!r}"
        )
    return spec


def default_oracle_dir() -> Path:
    """``$MEMIX_ORACLE_DIR`` or ``../shared/oracle`` next to the repository root."""
    env = os.environ.get("MEMIX_ORACLE_DIR")
    if env:
        return Path(env)
    repo_root = Path(__file__).resolve().parents[4]
    return repo_root.parent / "shared" / "oracle"


def discover_fixtures(root: Path | None = None) -> list[Path]:
    """Every sub-directory of ``root`` holding a fixture ``config.json``, sorted by name."""
    root = Path(root) if root is not None else default_oracle_dir()
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if (p / "config.json").is_file())


@dataclass
class Fixture:
    """A loaded fixture: its directory, config.json, and the three npz archives."""

    path: Path
    config: dict[str, Any]
    views: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]
    states: dict[str, np.ndarray]

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def tree_kind(self) -> str:
        return self.config.get("numerics", {}).get("tree_kind") or self.config.get(
            "variant_setup", {}
        ).get("tree_kind", "cut3r")


def load_fixture(path: Path) -> Fixture:
    path = Path(path)
    with open(path / "config.json") as f:
        config = json.load(f)

    def npz(name: str) -> dict[str, np.ndarray]:
        p = path / name
        if not p.is_file():
            return {}
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    return Fixture(path, config, npz("views.npz"), npz("outputs.npz"), npz("states.npz"))


def _make_weights_module(root: Path):
    """Import the fixture root's make_weights.py (not copied); None if there is none."""
    p = Path(root) / "make_weights.py"
    if not p.is_file():
        return None
    name = "_memix_oracle_make_weights"
    if name in sys.modules and getattr(sys.modules[name], "__file__", None) == str(p):
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, p)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def fixture_model_config(fx: Fixture) -> Cut3rConfig:
    """Our config for a fixture: its model_config plus the build options of its run spec
    (:func:`fixture_run_spec`)."""
    mc = dict(fx.config["model_config"])
    mc.update(fixture_run_spec(fx).backbone.options)
    return Cut3rConfig.from_dict(mc)


def fixture_state_dict(fx: Fixture) -> dict[str, torch.Tensor]:
    """The fixture's weights, checked against ``config.json → weights.sha256`` when given.

    Rebuilt by the fixture root's own ``make_weights.py`` when there is one (it defines the
    recipe), else by :mod:`memix_cut3r.oracle_weights` for recipe ``oracle-init-v2``.
    """
    w = fx.config.get("weights", {})
    keys = fx.path / "keys.json"
    mw = _make_weights_module(fx.path.parent)
    if mw is not None:
        sd = mw.build_state_dict(str(keys), seed=w["seed"])
    elif w.get("recipe") == oracle_weights.RECIPE:
        sd = oracle_weights.build_state_dict(keys, seed=int(w["seed"]))
    else:
        raise oracle_weights.FixtureWeightsError(
            f"{fx.path}: weights recipe {w.get('recipe')!r} and no make_weights.py beside the "
            f"fixture; without one only {oracle_weights.RECIPE!r} can be rebuilt"
        )
    want = w.get("sha256")
    if want and (got := oracle_weights.state_dict_sha256(sd)) != want:
        raise oracle_weights.FixtureWeightsError(
            f"{fx.path}: rebuilt weights have sha256 {got[:16]}…, config.json says "
            f"{want[:16]}…; the generator or this torch's CPU randn differs from the one "
            "that made the fixture"
        )
    return sd


def build_fixture_model(fx: Fixture) -> Cut3rModel:
    """The fixture's model with its weights rebuilt (:func:`fixture_state_dict`, strict)."""
    sd = fixture_state_dict(fx)
    with torch.device("meta"):
        model = Cut3rModel(fixture_model_config(fx))
    model.load_state_dict(sd, strict=True, assign=True)
    # shared (aliased) DPT convolutions: assign=True keeps one tensor per alias group
    return model.eval()


def fixture_views(fx: Fixture) -> list[dict[str, torch.Tensor]]:
    """The fixture's per-frame view dicts as torch tensors (bookkeeping keys dropped)."""
    keys = [k for k in fx.views if k not in ("idx", "instance")]
    n = fx.views["img"].shape[0]
    return [
        {k: torch.from_numpy(np.ascontiguousarray(fx.views[k][f])) for k in keys} for f in range(n)
    ]


def fixture_policy_overrides(fx: Fixture) -> dict[str, Any]:
    """Overrides of the memix preset for the fixture's k, patch count and first-frame rule."""
    over: dict[str, Any] = {}
    c = fx.config
    setup = c.get("variant_setup", {})
    state = int(c["state_size"])
    # MeMix caps its patch count at the state size and its k at the eligible patches (all but
    # an excluded anchor); every k ≤ 0 writes nothing
    patches = min(int(c.get("num_patches") or state), state)
    anchored = setup.get("mom_update_anchor") is False and setup.get("mom_anchor_idx") is not None
    if patches != state:
        over["partition.params.num_patches"] = patches
    if c.get("topk") is not None:
        over["selector.params.k"] = min(max(int(c["topk"]), 0), patches - int(anchored))
        over["first_frame"] = "masked" if c.get("first_frame_masked") else "full"
    if anchored:
        over["selector.params.anchor"] = int(setup["mom_anchor_idx"])
    if setup.get("mom_pose_sparse_read"):
        over["prefix_read"] = "selected"
    if fx.tree_kind == "memix":
        # MeMix zeroes its update mask at k ≤ 0, which freezes the pose memory too
        over["slots.pose_memory"] = "with_state"
    return over


@dataclass
class RunResult:
    outputs: dict[str, np.ndarray]
    states: dict[str, np.ndarray]


@dataclass
class Comparison:
    """Per-key worst statistic over frames and pass/fail."""

    statistic: str
    rtol: float
    worst: dict[str, float] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures


def frame_statistic(a: np.ndarray, x: np.ndarray, statistic: str) -> float:
    """The README's per-frame statistic of e = |a − x| / (|x| + mean |x|).

    Where the reference frame is exactly zero (e.g. a write gate on a frame with
    ``update=False``) the denominator is 0: equal zeros count as 0, anything else as inf.
    """
    a = np.asarray(a, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        return math.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.abs(a - x) / (np.abs(x) + np.mean(np.abs(x)))
    e = np.nan_to_num(e, nan=0.0, posinf=math.inf)  # 0/0 where both are exactly 0
    if statistic == "max":
        return float(e.max(initial=0.0))
    if statistic == "p999":
        if not e.size:
            return 0.0
        # inf (a non-zero value where the reference is all zero) would make the quantile's
        # interpolation inf − inf; a huge finite stand-in keeps it ordered, then maps back
        huge = np.finfo(np.float64).max / 4
        q = float(np.quantile(np.minimum(e, huge), 0.999))
        return math.inf if q >= huge / 2 else q
    raise ValueError(f"unknown statistic {statistic!r}")


def compare(fx: Fixture, result: RunResult) -> Comparison:
    """Compare every output and state array with the fixture at its stated tolerance."""
    tol = fx.config["tolerance"]
    cmp = Comparison(tol["statistic"], float(tol["rtol"]))
    pairs = [(f"outputs.{k}", result.outputs.get(k), v) for k, v in fx.outputs.items()]
    pairs += [(f"states.{k}", result.states.get(k), v) for k, v in fx.states.items()]
    for name, mine, ref in pairs:
        if mine is None:
            if name == "states.memix_update_gate":
                continue  # MeMix's own diagnostic trace, not part of the model state
            cmp.failures.append(f"{fx.name}: {name} not produced")
            continue
        if tuple(mine.shape) != tuple(ref.shape):
            cmp.failures.append(f"{fx.name}: {name} shape {mine.shape} != fixture {ref.shape}")
            continue
        if not np.issubdtype(ref.dtype, np.floating):
            if not np.array_equal(mine, ref):
                cmp.failures.append(f"{fx.name}: {name} differs (non-float, must be equal)")
            continue
        frames = ref.shape[0] if name.split(".")[1] not in _NO_FRAME_AXIS else 1
        refs = [ref] if frames == 1 and name.split(".")[1] in _NO_FRAME_AXIS else list(ref)
        mines = [mine] if len(refs) == 1 and name.split(".")[1] in _NO_FRAME_AXIS else list(mine)
        worst = 0.0
        for f, (a, x) in enumerate(zip(mines, refs, strict=True)):
            s = frame_statistic(a, x, cmp.statistic)
            worst = max(worst, s)
            if not s <= cmp.rtol:
                cmp.failures.append(
                    f"{fx.name}: {name} frame {f}: {cmp.statistic} {s:.3g} > rtol {cmp.rtol:g}"
                )
        cmp.worst[name] = worst
    return cmp


_NO_FRAME_AXIS = {"state_pos", "init_state_feat", "init_mem"}


def run_fixture(
    fx: Fixture, model: Cut3rModel | None = None, *, use_memix: bool | None = None
) -> RunResult:
    """Replay the fixture's views through our model; returns outputs and states in the
    fixture's layout (frames on axis 0).

    ``use_memix``: attach the fixture's memix preset through :mod:`memix_cut3r.adapter`
    (default: only when the fixture's policy is not plain ``cut3r``). A model built for
    another fixture of the same configuration may be passed to save construction time;
    its numerics options are switched to this fixture's.
    """
    if model is None:
        model = build_fixture_model(fx)
    else:
        want = fixture_model_config(fx)
        model.set_encoder_rope_dtype(want.encoder_rope_dtype)
        model.config = model.config.with_options(
            pose_query_after_reset=want.pose_query_after_reset,
            state_write_rule=want.state_write_rule,
        )
    spec = fixture_run_spec(fx)
    if use_memix is None:
        use_memix = spec.policy != "cut3r"
    handle = None
    if use_memix:
        import memix

        policy = memix.load_policy(spec.policy_source())
        over = fixture_policy_overrides(fx)
        if over:
            policy = policy.override(over)
        handle = memix.attach(model, policy, adapter=spec.make_adapter())
    captured: dict[str, torch.Tensor] = {}
    hook = model.dec_norm_state.register_forward_hook(
        lambda _m, _i, out: captured.__setitem__("state_new", out.detach().clone())
    )
    outs: dict[str, list[np.ndarray]] = {k: [] for k in OUTPUT_KEYS}
    st: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "state_before",
            "state_new",
            "write_gate",
            "state_after",
            "mem_before",
            "mem_new",
            "mem_after",
            "feat",
            "pose_in",
        )
    }
    rs = None
    try:
        with torch.no_grad():
            for view in fixture_views(fx):
                if rs is None:
                    rs = model.initial_state(view["img"].shape[0])
                    init = rs
                before = rs
                res, rs, aux = model.forward_step(view, rs, return_aux=True)
                for k in OUTPUT_KEYS:
                    outs[k].append(res[k].numpy())
                u = (
                    view["img_mask"].bool()
                    & view.get("update", torch.ones_like(view["img_mask"])).bool()
                )
                if model.config.state_write_rule == "ttsa3r" and before.frames > 0:
                    u = u | ~before.after_reset  # TTSA3R: its gate is not multiplied by u
                gate = u[:, None].float().expand(-1, before.state_feat.shape[1])
                if handle is not None:
                    rec = handle.session.last_step
                    gate = gate * rec.gate.float()
                st["state_before"].append(before.state_feat.numpy())
                st["state_new"].append(captured["state_new"].numpy())
                st["write_gate"].append(gate.numpy())
                st["state_after"].append(rs.state_feat.numpy())
                st["mem_before"].append(before.mem.numpy())
                st["mem_new"].append(aux["new_mem"].numpy())
                st["mem_after"].append(rs.mem.numpy())
                st["feat"].append(aux["feat"].numpy())
                st["pose_in"].append(aux["pose_in"].numpy())
    finally:
        hook.remove()
        if handle is not None:
            handle.detach()
    outputs = {k: np.stack(v) for k, v in outs.items() if v}
    states = {k: np.stack(v) for k, v in st.items()}
    states["state_pos"] = init.state_pos.numpy()
    states["init_state_feat"] = init.init_state_feat.detach().numpy()
    states["init_mem"] = init.init_mem.detach().numpy()
    return RunResult(outputs, states)
