"""The shipped run specs (memix_cut3r.specs): registered, valid, reaching the model and the hook
file, and the source of the oracle replay's numerics."""

from __future__ import annotations

from pathlib import Path

import memix
import pytest
from memix.run_spec import load_run_spec

from memix_cut3r import oracle
from memix_cut3r.specs import SPECS

EXPECTED = {
    # name: (encoder_rope_dtype, pose_query_after_reset, state_write_rule, reset_starts, policy)
    "official_cut3r": ("float16", "retriever", "masked", True, "cut3r"),
    "official_ttt3r": ("float16", "pose_token", "masked", True, "ttt3r"),
    "official_ttt3r_batched": ("float16", "retriever", "masked", False, "ttt3r"),
    "official_ttsa3r": ("float16", "retriever", "ttsa3r", True, "ttsa3r"),
    "official_ttsa3r_batched": ("float16", "retriever", "ttsa3r", False, "ttsa3r"),
    "official_memix": ("float32", "retriever", "masked", False, "cut3r_memix"),
    "official_memix_ttt3r": ("float32", "retriever", "masked", False, "ttt3r_memix"),
}


def test_every_shipped_spec_is_registered_and_valid() -> None:
    registered = memix.get_registries().run_specs
    assert set(SPECS) == set(EXPECTED)
    for name, (rope, pose, rule, reset, policy) in EXPECTED.items():
        assert registered.origin(name) == "cut3r"
        spec = load_run_spec(name)
        assert spec.backbone.name == "cut3r"
        assert spec.backbone.options == {
            "encoder_rope_dtype": rope,
            "pose_query_after_reset": pose,
            "state_write_rule": rule,
        }
        assert spec.backbone.adapter == {"reset_starts_stream": reset}
        assert spec.policy == policy


@pytest.mark.parametrize("name", ["official_ttsa3r", "official_memix"])
def test_a_spec_reaches_the_model_and_the_hook_file(name: str) -> None:
    from memix.evaluation.runner import PolicyRun

    data = load_run_spec(name).model_dump()
    data["backbone"]["config"] = "cut3r-tiny-224linear"
    run = PolicyRun.from_spec(load_run_spec(data))
    try:
        rope, pose, rule, reset, policy = EXPECTED[name]
        cfg = run.model.config
        assert (cfg.encoder_rope_dtype, cfg.pose_query_after_reset, cfg.state_write_rule) == (
            rope,
            pose,
            rule,
        )
        assert run.adapter.reset_starts_stream is reset
        assert run.policy.name == policy
    finally:
        run.close()


def _fixture(tree: str, method: str, policy: str, rope: str | None = None) -> oracle.Fixture:
    config = {
        "policy": policy,
        "numerics": {"tree_kind": tree, **({"encoder_rope_qk_dtype": rope} if rope else {})},
        "entry_point": {"model_method": method},
    }
    return oracle.Fixture(Path(f"/fixtures/{tree}_{policy}"), config, {}, {}, {})


@pytest.mark.parametrize(
    ("tree", "method", "policy", "spec"),
    [
        ("cut3r", "forward", "cut3r", "official_cut3r"),
        ("ttt3r", "forward_recurrent_lighter", "ttt3r", "official_ttt3r"),
        ("ttt3r", "_forward_impl", "ttt3r", "official_ttt3r_batched"),
        ("ttsa3r", "forward_recurrent", "ttsa3r", "official_ttsa3r"),
        ("ttsa3r", "_forward_impl", "ttsa3r", "official_ttsa3r_batched"),
        ("memix", "forward_recurrent", "cut3r_memix", "official_memix"),
        ("memix", "forward_recurrent", "ttt3r_memix", "official_memix_ttt3r"),
    ],
)
def test_each_official_code_path_replays_from_its_spec(tree, method, policy, spec) -> None:
    fx = _fixture(tree, method, policy)
    assert oracle.fixture_spec_name(fx) == spec
    assert oracle.fixture_run_spec(fx).backbone.options == load_run_spec(spec).backbone.options


def test_a_fixture_no_spec_reproduces_is_refused_by_name() -> None:
    with pytest.raises(oracle.FixtureSpecError, match=r"policy 'ttsa3r'.*official_cut3r"):
        oracle.fixture_run_spec(_fixture("cut3r", "forward", "ttsa3r"))
    with pytest.raises(oracle.FixtureSpecError, match="encoder_rope_qk_dtype 'float16'"):
        oracle.fixture_run_spec(_fixture("memix", "x", "cut3r_memix", rope="float16"))
    with pytest.raises(oracle.FixtureSpecError, match="tree 'spann3r' has no shipped run spec"):
        oracle.fixture_spec_name(_fixture("spann3r", "x", "cut3r"))
