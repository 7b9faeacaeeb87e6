"""Policies: presets, YAML round trips, overrides, building, the schema and validation at build
time (the documented error messages of malformed files: test_policy_errors.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import memix
from memix.adapter import StateSpec
from memix.errors import PolicyError
from memix.plugins import create_plugin_manager
from memix.policy import (
    ComponentRef,
    UpdatePolicy,
    build_components,
    list_presets,
    load_policy,
    parse_overrides,
    policy_json_schema,
    preset_path,
)
from memix.registry import Registries

BASE = ["cut3r", "ttt3r", "ttsa3r", "cut3r_memix", "ttt3r_memix", "ttsa3r_memix"]
ABLATIONS = [
    "ttt3r_memix_topk",
    "ttt3r_memix_randomk",
    "ttt3r_memix_cos",
    "ttt3r_memix_attn",
    "ttt3r_memix_per_layer",
    "ttt3r_memix_no_update",
    "ttt3r_memix_src_prev_image",
    "ttt3r_memix_src_prev_decoded",
    "ttt3r_memix_src_cand_decoded",
]
DOT = {"name": "dot", "params": {"state": "candidate", "tokens": "image"}}
BOTTOM = {"name": "bottom_k", "params": {"k": "708/768"}}


@pytest.fixture(scope="module")
def regs() -> Registries:
    pm = create_plugin_manager(entry_points=False, dev_modules=False, disabled=[])
    return Registries.from_plugin_manager(pm)


def test_preset_set_is_exactly_the_paper_rows():
    assert sorted(list_presets()) == sorted(BASE + ABLATIONS)


@pytest.mark.parametrize("name", BASE + ABLATIONS)
def test_every_preset_round_trips(name, regs):
    policy = load_policy(name, registries=regs)
    assert policy.name == name and policy.description
    text = policy.to_yaml()
    assert load_policy(text, registries=regs) == policy
    assert yaml.safe_load(text) == policy.to_dict()
    resolved = policy.resolved(regs)
    assert load_policy(resolved.to_yaml(), registries=regs) == resolved
    assert load_policy(preset_path(name), registries=regs) == policy  # by path too


@pytest.mark.parametrize(
    ("name", "score", "selector", "gate", "first_frame", "writer"),
    [
        (
            "cut3r",
            {"name": "dot", "params": {}},
            {"name": "all", "params": {}},
            "none",
            "full",
            "single",
        ),
        (
            "ttt3r",
            {"name": "dot", "params": {}},
            {"name": "all", "params": {}},
            "ttt3r",
            "full",
            "single",
        ),
        (
            "ttsa3r",
            {"name": "dot", "params": {}},
            {"name": "all", "params": {}},
            "ttsa3r",
            "full",
            "single",
        ),
        ("cut3r_memix", DOT, BOTTOM, "none", "masked", "single"),
        ("ttt3r_memix", DOT, BOTTOM, "ttt3r", "masked", "single"),
        ("ttsa3r_memix", DOT, BOTTOM, "ttsa3r", "masked", "single"),
        (
            "ttt3r_memix_topk",
            DOT,
            {"name": "top_k", "params": {"k": "708/768"}},
            "ttt3r",
            "masked",
            "single",
        ),
        (
            "ttt3r_memix_randomk",
            DOT,
            {"name": "random_k", "params": {"k": "708/768"}},
            "ttt3r",
            "masked",
            "single",
        ),
        (
            "ttt3r_memix_cos",
            {"name": "cos", "params": {"state": "candidate", "tokens": "image"}},
            BOTTOM,
            "ttt3r",
            "masked",
            "single",
        ),
        (
            "ttt3r_memix_attn",
            {"name": "attn", "params": {"state": "candidate"}},
            BOTTOM,
            "ttt3r",
            "masked",
            "single",
        ),
        ("ttt3r_memix_per_layer", DOT, BOTTOM, "ttt3r", "masked", "per_layer"),
        ("ttt3r_memix_no_update", DOT, {"name": "none", "params": {}}, "ttt3r", "masked", "single"),
        (
            "ttt3r_memix_src_prev_image",
            {"name": "dot", "params": {"state": "previous", "tokens": "image"}},
            BOTTOM,
            "ttt3r",
            "masked",
            "single",
        ),
        (
            "ttt3r_memix_src_prev_decoded",
            {"name": "dot", "params": {"state": "previous", "tokens": "decoded"}},
            BOTTOM,
            "ttt3r",
            "masked",
            "single",
        ),
        (
            "ttt3r_memix_src_cand_decoded",
            {"name": "dot", "params": {"state": "candidate", "tokens": "decoded"}},
            BOTTOM,
            "ttt3r",
            "masked",
            "single",
        ),
    ],
)
def test_presets_match_method_md(name, score, selector, gate, first_frame, writer, regs):
    d = load_policy(name, registries=regs).to_dict()
    assert d["score"] == score
    assert d["selector"] == selector
    assert d["gate"] == {"name": gate, "params": {}}
    assert d["partition"] == {"name": "contiguous", "params": {}}
    assert d["writer"] == {"name": writer, "params": {}}
    assert (d["first_frame"], d["seed"], d["version"]) == (first_frame, 0, 1)


def test_defaults_are_the_cut3r_rule(regs):
    empty = load_policy("{}", registries=regs)
    assert empty == UpdatePolicy() == load_policy({}, registries=regs)
    assert (
        load_policy("cut3r", registries=regs).model_copy(update={"name": None, "description": ""})
        == empty
    )
    assert empty.score.name == "dot" and empty.selector.name == "all"
    assert empty.first_frame == "full" and empty.seed == 0


def test_python_built_policy_round_trips(regs):
    policy = UpdatePolicy(
        name="custom",
        score=ComponentRef(name="cos", params={"state": "previous", "tokens": "decoded"}),
        partition=ComponentRef(name="grid", params={"block": (2, 2)}),
        selector=ComponentRef(name="random_k", params={"k": 0.25, "anchor": 3}),
        gate="ttt3r",
        writer=ComponentRef(name="per_layer"),
        first_frame="masked",
        seed=7,
    ).validate_components(regs)
    assert policy.partition.params == {"block": [2, 2]}  # tuples normalised at construction
    assert policy.gate == ComponentRef(name="ttt3r")  # string shorthand
    again = load_policy(policy.to_yaml(), registries=regs)
    assert again == policy
    assert again.selector.params["k"] == 0.25 and isinstance(again.selector.params["k"], float)


def test_policy_is_frozen():
    with pytest.raises(Exception, match="frozen"):
        UpdatePolicy().seed = 3


def test_override(regs):
    base = load_policy("ttt3r_memix", registries=regs)
    changed = base.override({"selector.params.k": 52, "first_frame": "full"}, registries=regs)
    assert changed.selector.params == {"k": 52} and changed.first_frame == "full"
    assert base.selector.params == {"k": "708/768"} and base.first_frame == "masked"
    assert base.override({"gate": "none"}, registries=regs).gate == ComponentRef(name="none")
    with pytest.raises(PolicyError) as info:
        base.override({"selector.params.k": [1]}, registries=regs)
    assert str(info.value).startswith(
        "<override>: selector.params.k: invalid value [1] for selector 'bottom_k'"
    )
    with pytest.raises(PolicyError, match=r"first_frame\.x: cannot set it because first_frame"):
        base.override({"first_frame.x": 1}, registries=regs)
    with pytest.raises(PolicyError, match=r"unknown key 'sed'\. Did you mean 'seed'"):
        base.override({"sed": 1}, registries=regs)


def test_parse_overrides():
    assert parse_overrides(["selector.params.k=52", "first_frame=full", "name=a=b"]) == {
        "selector.params.k": 52,
        "first_frame": "full",
        "name": "a=b",
    }
    with pytest.raises(PolicyError, match="must look like KEY=VALUE"):
        parse_overrides(["novalue"])


# ---- building and schema ------------------------------------------------------------------


def test_build_components(regs):
    spec = StateSpec(num_tokens=12, dim=8, num_layers=2, grid=(3, 4))
    built = build_components(load_policy("ttt3r_memix_per_layer", registries=regs), spec, regs)
    assert type(built.score).__name__ == "DotScore"
    assert type(built.partition).__name__ == "ContiguousPartition"
    assert type(built.selector).__name__ == "BottomKSelector"
    assert type(built.gate).__name__ == "Ttt3rGate"
    assert type(built.writer).__name__ == "PerLayerWriter" and built.writer.layer_seams
    grid = load_policy("partition: {name: grid, params: {block: [1, 2]}}", registries=regs)
    with pytest.raises(PolicyError, match="partition: partition 'grid' cannot be used with"):
        build_components(grid, StateSpec(num_tokens=12, dim=8, num_layers=2), regs)


def test_json_schema_lists_components_and_params(regs):
    schema = policy_json_schema(regs)
    assert schema["$schema"].endswith("2020-12/schema")
    assert schema["additionalProperties"] is False
    selector = schema["properties"]["selector"]["anyOf"]
    assert selector[0] == {
        "type": "string",
        "enum": ["all", "bottom_k", "none", "random_k", "top_k"],
    }
    bottom = next(v for v in selector[1:] if v["properties"]["name"] == {"const": "bottom_k"})
    ref = bottom["properties"]["params"]["$ref"].split("/")[-1]
    assert set(schema["$defs"][ref]["properties"]) == {"k", "anchor"}
    assert schema["properties"]["first_frame"]["enum"] == ["masked", "full"]


def test_public_names():
    assert memix.load_policy is load_policy and memix.UpdatePolicy is UpdatePolicy
    assert memix.PolicyError is PolicyError


def test_a_folder_is_not_a_policy_file(tmp_path, monkeypatch, regs):
    folder = tmp_path / "policies"
    folder.mkdir()
    with pytest.raises(PolicyError) as exc:
        load_policy(str(folder), registries=regs)
    assert str(exc.value).startswith(
        f"{folder}: is a folder, not a policy file; give a .yaml file or a preset name (cut3r, "
    )
    # a folder that happens to carry a preset's name does not hide the preset
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ttt3r").mkdir()
    assert load_policy("ttt3r", registries=regs).gate.name == "ttt3r"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("version: '1'\n", "<string>:1:10: version: '1' (str) is not allowed: write 1 without "
         "quotes. Valid values: 1."),
        ("first_frame: yes\n", "<string>:1:14: first_frame: True is not allowed (YAML reads "
         "yes/no/on/off as booleans). Valid values: masked, full."),
        ("seed: 18446744073709551616\n", "<string>:1:7: seed: Input should be less than or "
         "equal to 18446744073709551615 (got 18446744073709551616)"),
        ("version: yes\n", "<string>:1:10: version: True (bool) is not allowed (YAML reads "
         "yes/no/on/off/true/false as booleans): write 1. Valid values: 1."),
        ("version: false\n", "<string>:1:10: version: False (bool) is not allowed (YAML reads "
         "yes/no/on/off/true/false as booleans): write 1. Valid values: 1."),
        ("version: 1.0\n", "<string>:1:10: version: 1.0 (float) is not allowed: write 1. "
         "Valid values: 1."),
    ],
)  # fmt: skip
def test_literal_type_slips_and_seed_range_are_explained(text, message, regs):
    with pytest.raises(PolicyError) as exc:
        load_policy(text, registries=regs)
    assert str(exc.value) == message
    assert load_policy("seed: 18446744073709551615\n", registries=regs).seed == 2**64 - 1


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ("", "empty policy path '': give a policy .yaml file, a preset name (cut3r, "),
        ("  ", "empty policy path '  ': give a policy .yaml file, a preset name (cut3r, "),
        ("/dev/null", "/dev/null: is not a regular file (it is a character device); give a "
         "policy .yaml file or a preset name (cut3r, "),
        (Path("/dev/null"), "/dev/null: is not a regular file (it is a character device)"),
        (Path("nope.yaml"), "nope.yaml: no such policy file"),
    ],
)  # fmt: skip
def test_empty_and_special_paths_are_named(source, message, regs):
    with pytest.raises(PolicyError) as exc:
        load_policy(source, registries=regs)
    assert str(exc.value).startswith(message), str(exc.value)


def test_a_path_like_folder_is_not_a_policy_file(tmp_path, regs):
    with pytest.raises(PolicyError, match=r": is a folder, not a policy file; give a \.yaml"):
        load_policy(tmp_path, registries=regs)


def test_an_anchor_outside_the_partition_fails_when_built(regs):
    spec = StateSpec(num_tokens=12, dim=4, num_layers=1, grid=(3, 4), num_prefix_keys=1)
    text = "selector: {name: bottom_k, params: {k: 2, anchor: 3}}\n"
    ok = load_policy(text, registries=regs)  # 3 is a fine anchor for 12 one-token patches
    assert build_components(ok, spec, regs).selector.params.anchor == 3
    few = load_policy(
        text + "partition: {name: contiguous, params: {num_patches: 3}}\n", registries=regs
    )
    with pytest.raises(PolicyError) as exc:
        build_components(few, spec, regs)
    assert str(exc.value) == (
        "<policy>: selector.params.anchor: anchor 3 is out of range: partition 'contiguous' "
        "gives 3 patches on this backbone (valid anchors 0..2)"
    )


def test_an_int_k_beyond_the_patches_fails_when_built_like_an_anchor(regs):
    spec = StateSpec(num_tokens=12, dim=4, num_layers=1, grid=(3, 4), num_prefix_keys=1)
    fits = load_policy("selector: {name: bottom_k, params: {k: 12}}\n", registries=regs)
    assert build_components(fits, spec, regs).selector.params.k == 12  # all 12: allowed
    many = load_policy("selector: {name: bottom_k, params: {k: 13}}\n", registries=regs)
    with pytest.raises(PolicyError) as exc:
        build_components(many, spec, regs)
    assert str(exc.value).startswith(
        "<policy>: selector.params.k: k 13 is out of range: partition 'contiguous' gives 12 "
        "patches on this backbone (valid int k 0..12;"
    )
    anchored = load_policy("selector: {name: top_k, params: {k: 12, anchor: 0}}\n", registries=regs)
    with pytest.raises(PolicyError, match=r"less the anchor 0 \(valid int k 0\.\.11;"):
        build_components(anchored, spec, regs)
    ratio = load_policy("selector: {name: bottom_k, params: {k: '12/12'}}\n", registries=regs)
    assert build_components(ratio, spec, regs).selector.params.k == "12/12"
