"""Malformed policies: every documented error message, with the file, line and column."""

from __future__ import annotations

from pathlib import Path

import pytest

from memix.errors import PolicyError
from memix.plugins import create_plugin_manager
from memix.policy import load_policy
from memix.registry import Registries


@pytest.fixture(scope="module")
def regs() -> Registries:
    pm = create_plugin_manager(entry_points=False, dev_modules=False, disabled=[])
    return Registries.from_plugin_manager(pm)


def _error(tmp_path: Path, text: str, regs: Registries) -> tuple[str, PolicyError]:
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(PolicyError) as info:
        load_policy(path, registries=regs)
    assert info.value.source == str(path)
    return str(path), info.value


def test_unknown_key(tmp_path, regs):
    src, err = _error(tmp_path, "version: 1\nselectr: {name: all}\n", regs)
    assert str(err) == (
        f"{src}:2:1: selectr: unknown key 'selectr'. Did you mean 'selector'? Valid keys: "
        "description, first_frame, gate, name, partition, prefix_read, score, seed, selector, "
        "slots, version, writer."
    )
    (issue,) = err.issues
    assert (issue.path, issue.line, issue.column) == (("selectr",), 2, 1)


def test_unknown_key_inside_a_component(tmp_path, regs):
    src, err = _error(tmp_path, "gate:\n  name: ttt3r\n  parms: {}\n", regs)
    assert str(err) == (
        f"{src}:3:3: gate.parms: unknown key 'parms'. Did you mean 'params'? Valid keys: name, "
        "params."
    )


def test_unknown_component_with_did_you_mean(tmp_path, regs):
    src, err = _error(tmp_path, "score: {name: dot}\nselector:\n  name: botom_k\n", regs)
    assert str(err) == (
        f"{src}:3:9: selector.name: unknown selector 'botom_k'. Did you mean 'bottom_k'? Valid "
        "selectors: all, bottom_k, none, random_k, top_k. Run `memix plugins` to see what each "
        "installed plugin provides."
    )


def test_unknown_parameter(tmp_path, regs):
    src, err = _error(tmp_path, "selector:\n  name: bottom_k\n  params: {k: 3, kk: 4}\n", regs)
    assert str(err) == (
        f"{src}:3:18: selector.params.kk: unknown parameter 'kk' for selector 'bottom_k'. Did "
        "you mean 'k'? Valid parameters: anchor, k."
    )


def test_bad_param_type(tmp_path, regs):
    src, err = _error(
        tmp_path, "partition:\n  name: contiguous\n  params:\n    num_patches: '4'\n", regs
    )
    assert str(err) == (
        f"{src}:4:18: partition.params.num_patches: partition 'contiguous': Input should be a "
        "valid integer (got '4')"
    )


def test_bad_k_string(tmp_path, regs):
    src, err = _error(tmp_path, "selector: {name: top_k, params: {k: 7o8/768}}\n", regs)
    assert str(err) == (
        f"{src}:1:37: selector.params.k: selector 'top_k': k '7o8/768': a string k must be a "
        "ratio 'a/b' with b > 0, e.g. '708/768'"
    )


def test_bad_literal_and_type_at_top_level(tmp_path, regs):
    src, err = _error(tmp_path, "first_frame: maskd\nseed: '0'\n", regs)
    assert str(err).splitlines() == [
        f"{src}:1:14: first_frame: 'maskd' is not allowed. Did you mean 'masked'? Valid values: "
        "masked, full.",
        f"{src}:2:7: seed: Input should be a valid integer (got '0')",
    ]


def test_yaml_syntax_error(tmp_path, regs):
    src, err = _error(tmp_path, "selector: {name: bottom_k\ngate: none\n", regs)
    assert str(err) == (
        f"{src}:2:5: YAML syntax error: expected ',' or '}}', but got ':' (while parsing a flow "
        "mapping)"
    )
    assert err.issues[0].line == 2


def test_duplicate_key(tmp_path, regs):
    src, err = _error(tmp_path, "gate: none\nseed: 1\ngate: ttt3r\n", regs)
    assert (
        str(err) == f"{src}:3:1: gate: duplicate key 'gate' (first given at line 1); keep only one"
    )


def test_document_must_be_a_mapping(tmp_path, regs):
    src, err = _error(tmp_path, "- cut3r\n", regs)
    assert str(err).startswith(f"{src}:1:1: a policy must be a YAML mapping with keys version,")


def test_missing_component_name(tmp_path, regs):
    src, err = _error(tmp_path, "selector: {params: {k: 1}}\n", regs)
    assert str(err) == f"{src}:1:11: selector.name: required key 'name' is missing"


def test_all_problems_are_reported_in_line_order(tmp_path, regs):
    _, err = _error(tmp_path, "colour: red\nselector: {name: botom_k}\nseed: -1\n", regs)
    assert [i.line for i in err.issues] == [1, 2, 3]
    assert [i.dotted for i in err.issues] == ["colour", "selector.name", "seed"]


def test_unknown_preset_and_missing_file(regs):
    with pytest.raises(
        PolicyError, match=r"or preset named 'ttt3r_memx'\. Did you mean 'ttt3r_memix'"
    ):
        load_policy("ttt3r_memx", registries=regs)
    with pytest.raises(PolicyError, match=r"nope\.yaml: no such policy file"):
        load_policy("nope.yaml", registries=regs)


def test_string_source_is_named_in_errors(regs):
    with pytest.raises(PolicyError) as info:
        load_policy("seed: x\n", registries=regs)
    assert str(info.value) == "<string>:1:7: seed: Input should be a valid integer (got 'x')"


def test_grid_block_is_checked_without_a_backbone(tmp_path, regs):
    src, err = _error(tmp_path, "partition: {name: grid, params: {block: [0, 2]}}\n", regs)
    assert str(err) == (
        f"{src}:1:42: partition.params.block[0]: partition 'grid': Input should be greater "
        "than or equal to 1 (got 0)"
    )
    _, err = _error(tmp_path, "partition: {name: grid, params: {block: [-1, 0]}}\n", regs)
    assert [i.dotted for i in err.issues] == [
        "partition.params.block[0]",
        "partition.params.block[1]",
    ]
    _, err = _error(tmp_path, "partition: {name: grid, params: {block: [2]}}\n", regs)
    assert str(err).endswith(
        "partition.params.block[1]: partition 'grid': item [1] is missing (got [2])"
    )


def test_per_layer_with_a_decoded_token_score_is_refused_at_validation(tmp_path, regs):
    # it used to pass `memix policy validate` and fail on attach with a bare ValueError
    text = (
        "score: {name: dot, params: {tokens: decoded}}\n"
        "selector: {name: bottom_k, params: {k: 3}}\n"
        "writer: per_layer\n"
    )
    src, err = _error(tmp_path, text, regs)
    assert str(err).startswith(
        f"{src}:1:37: score.params.tokens: score 'dot': tokens 'decoded' (Y_t) cannot be used "
        "with writer 'per_layer'"
    )
    assert "Valid values with writer per_layer: image" in str(err)
    with pytest.raises(PolicyError, match=r"score\.params\.tokens"):
        load_policy("ttt3r_memix_src_cand_decoded", registries=regs).override(
            {"writer": "per_layer"}, registries=regs
        )
    # a selector that never reads the scores makes the pair harmless
    ok = text.replace("bottom_k", "random_k")
    assert load_policy(ok, registries=regs).writer.name == "per_layer"
