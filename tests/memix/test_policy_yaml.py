"""Bounded policy YAML reading (``memix._policy_yaml``): recursive aliases, deep nesting and
alias bombs are one positioned :class:`PolicyError`, never a RecursionError or a hang."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml

from memix import _policy_yaml as pyaml
from memix.cli import main
from memix.errors import PolicyError
from memix.policy import load_policy, parse_overrides

LAUGHS = "a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 9)
)


def _error(tmp_path: Path, text: str) -> tuple[str, PolicyError]:
    path = tmp_path / "p.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(PolicyError) as info:
        load_policy(path)
    return str(path), info.value


def test_a_recursive_alias_is_refused_at_its_position(tmp_path) -> None:
    src, err = _error(tmp_path, "selector: &s {name: bottom_k, params: {k: 3, self: *s}}\n")
    assert str(err) == (
        f"{src}:1:52: alias *s refers to a node that contains it (a recursive alias); a policy "
        "cannot hold recursive data"
    )
    _, err = _error(tmp_path, "a: &a [1, [2, *a]]\n")  # also through an inner sequence
    assert "alias *a refers to a node that contains it" in str(err)


def test_deep_nesting_is_refused_before_pyyaml_recurses(tmp_path) -> None:
    src, err = _error(tmp_path, "selector: " + "[" * 3000 + "]" * 3000 + "\n")
    assert str(err) == (
        f"{src}:1:{10 + pyaml.MAX_DEPTH}: nested more than {pyaml.MAX_DEPTH} levels deep; a "
        "policy needs only a few"
    )
    assert err.issues[0].line == 1


def test_nesting_through_a_chain_of_aliases_is_refused(tmp_path) -> None:
    chain = "a0: &a0 [x]\n" + "".join(f"a{i}: &a{i} [*a{i - 1}]\n" for i in range(1, 200))
    _, err = _error(tmp_path, chain)
    assert f"nests more than {pyaml.MAX_DEPTH} levels deep through aliases" in str(err)
    merges = "a0: &a0 {x: 1}\n" + "".join(f"a{i}: &a{i} {{<<: *a{i - 1}}}\n" for i in range(1, 200))
    _, err = _error(tmp_path, merges)
    assert "levels deep through aliases" in str(err)


def test_an_alias_bomb_is_refused_quickly(tmp_path) -> None:
    start = time.perf_counter()
    src, err = _error(tmp_path, LAUGHS)
    assert time.perf_counter() - start < 2.0
    assert str(err) == (
        f"{src}:5:5: this value expands to more than {pyaml.MAX_NODES:,} nodes through aliases "
        "(*name references to &name anchors); refused (a policy needs a few dozen)"
    )


def test_ordinary_aliases_still_work() -> None:
    text = "score: &s {name: dot}\nselector: {name: bottom_k, params: {k: &k 3, anchor: *k}}\n"
    policy = load_policy(text)
    assert policy.selector.params == {"k": 3, "anchor": 3}
    data, root, issues = pyaml.parse("a: &a [1, 2]\nb: [*a, *a]\n")
    assert data == {"a": [1, 2], "b": [[1, 2], [1, 2]]} and root is not None and issues == []


def test_overrides_and_values_are_bounded() -> None:
    with pytest.raises(yaml.YAMLError, match="nested more than"):
        pyaml.load_value("[" * 2000)
    with pytest.raises(PolicyError, match=r"--set 'x=\[\[.*value is refused \(column 33: nested"):
        parse_overrides(["x=" + "[" * 2000])
    assert parse_overrides(["selector.params.k=[1, 2]"]) == {"selector.params.k": [1, 2]}


@pytest.mark.parametrize(
    "text",
    [
        "selector: &s {name: bottom_k, params: {k: 3, self: *s}}\n",
        "selector: " + "[" * 3000 + "]" * 3000 + "\n",
        LAUGHS,
    ],
)
def test_policy_validate_reports_them_without_a_traceback(text, tmp_path, capsys) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(text, encoding="utf-8")
    assert main(["policy", "validate", str(path)]) == 1
    out, err = capsys.readouterr()
    assert out == "" and err.startswith((f"{path}:1:", f"{path}:5:"))
    assert "Traceback" not in err and err.count("\n") == 1


def test_policy_validate_names_empty_and_special_paths(capsys) -> None:
    assert main(["policy", "validate", "/dev/null", ""]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("/dev/null: is not a regular file (it is a character device)")
    assert err[1].startswith("empty policy path '': give a policy .yaml file")


@pytest.mark.parametrize(("text", "kind"), [("3\n", "int"), ("[1, 2]", "list"), ("[]\n", "list")])
def test_non_mapping_yaml_text_is_refused_as_such_not_as_a_missing_preset(text, kind) -> None:
    with pytest.raises(PolicyError, match=f"must be a YAML mapping.*got {kind}"):
        load_policy(text)
