"""``memix.load_policy`` and ``UpdatePolicy.override`` given a value of the wrong kind: one
``TypeError`` naming what is accepted (was a pathlib ``TypeError`` / an ``AttributeError``);
a policy file that is not UTF-8 and a ``--set`` / ``--streamer-opt`` value that is not YAML:
one line naming the file or the item (was the codec's / PyYAML's raw, multi-line text).
(Kept out of test_policy.py, which is at the 500-line limit.)"""

from __future__ import annotations

from pathlib import Path

import pytest

import memix
from memix.cli import main
from memix.errors import InputError, PolicyError
from memix.evaluation.runner import parse_options
from memix.policy import parse_overrides


@pytest.mark.parametrize(("source", "kind"), [(None, "NoneType"), (3, "int"), (b"{}", "bytes"),
                                               (["cut3r"], "list")])  # fmt: skip
def test_load_policy_names_the_accepted_kinds(source, kind) -> None:
    with pytest.raises(TypeError) as exc:
        memix.load_policy(source)
    assert str(exc.value).startswith(
        "load_policy: expected a preset name, a policy file path, YAML text, a mapping or an "
        f"UpdatePolicy; got {kind} "
    )


def test_override_needs_a_mapping() -> None:
    with pytest.raises(TypeError, match=r"^override: expected a mapping of dotted paths"):
        memix.load_policy("cut3r").override([("seed", 1)])  # type: ignore[arg-type]


def _latin1_policy(tmp_path: Path) -> Path:
    path = tmp_path / "p.yaml"
    path.write_bytes(b"name: x\ndescription: caf\xe9\n")  # Latin-1 e-acute at offset 24
    return path


def test_a_policy_file_that_is_not_utf8_is_one_policy_error(tmp_path: Path) -> None:
    path = _latin1_policy(tmp_path)
    with pytest.raises(PolicyError) as exc:
        memix.load_policy(path)
    assert str(exc.value) == (
        f"{path}:2: not UTF-8 text (byte 0xe9 at offset 24); save the file as UTF-8"
    )
    assert exc.value.source == str(path) and [i.line for i in exc.value.issues] == [2]


@pytest.mark.parametrize("command", ["validate", "show"])
def test_cli_reports_a_non_utf8_policy_file_in_one_line(command, tmp_path, capsys) -> None:
    path = _latin1_policy(tmp_path)
    assert main(["policy", command, str(path)]) == (1 if command == "validate" else 2)
    prefix = "" if command == "validate" else "memix: error: "  # validate: one block per file
    message = f"{path}:2: not UTF-8 text (byte 0xe9 at offset 24); save the file as UTF-8"
    assert capsys.readouterr().err == f"{prefix}{message}\n"


def test_run_reports_a_non_utf8_policy_file_in_one_line(tmp_path, capsys) -> None:
    path = _latin1_policy(tmp_path)
    stream = tmp_path / "s.mcap"
    assert main(["stream", "synth", str(stream), "--frames", "3"]) == 0
    capsys.readouterr()
    argv = ["run", "--backbone", "toy", "--policy", str(path), "--stream", str(stream),
            "--out", str(tmp_path / "out"), "--threads", "1", "--no-progress"]  # fmt: skip
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        f"memix: error: {path}:2: not UTF-8 text (byte 0xe9 at offset 24); save the file as UTF-8\n"
    )
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("selector.params.k=[1", "--set 'selector.params.k=[1': the value is not valid YAML "
         "(column 3: expected ',' or ']', but got '<stream end>', while parsing a flow sequence)"),
        ("k=@x", "--set 'k=@x': the value is not valid YAML (column 1: found character '@' that "
         "cannot start any token, while scanning for the next token)"),
        ('k="a\n b', "--set 'k=\"a\\n b': the value is not valid YAML (line 2, column 3: found "
         "unexpected end of stream, while scanning a quoted scalar)"),
        ("k=a\x01", "--set 'k=a\\x01': the value is not valid YAML (position 2: character "
         "#x0001: special characters are not allowed)"),
        ("x=" + "[" * 100, "--set 'x=" + "[" * 57 + "…': the value is refused (column 33: "
         "nested more than 32 levels deep; a policy needs only a few)"),
        ("k", "--set 'k' must look like KEY=VALUE, e.g. selector.params.k=52"),
    ],
)  # fmt: skip
def test_a_bad_set_value_is_one_line_naming_the_item(item, message, capsys) -> None:
    with pytest.raises(PolicyError) as exc:
        parse_overrides([item])
    assert str(exc.value) == message
    assert main(["policy", "show", "cut3r", "--set", item]) == 2
    assert capsys.readouterr().err == f"memix: error: {message}\n"


def test_a_bad_streamer_opt_value_is_one_line_naming_the_item() -> None:
    with pytest.raises(InputError) as exc:
        parse_options(["size=[1"])
    assert str(exc.value) == (
        "--streamer-opt 'size=[1': the value is not valid YAML (column 3: expected ',' or ']', "
        "but got '<stream end>', while parsing a flow sequence)"
    )


@pytest.mark.parametrize(
    "text, field",
    [
        ('version: 1\nname: "bad\\udc80name"\n', "name"),
        ('description: "\\ud800"\n', "description"),
        ('score: {name: "dot\\udc80"}\n', "score.name"),
        ('score: {name: dot, params: {state: "c\\udfff"}}\n', "score.params"),
    ],
)
def test_a_lone_surrogate_is_a_clear_policy_error(tmp_path, text, field):
    """A YAML escape like "\\udc80" gives a string no file or terminal can encode: it used to
    pass validation and fail later with UnicodeEncodeError (reports, run folders)."""
    path = tmp_path / "p.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(PolicyError, match=f"{field}: .*lone surrogate U\\+D[89A-F][0-9A-F]{{2}}"):
        memix.load_policy(path)
    with pytest.raises(PolicyError, match="lone surrogate"):
        memix.load_policy({"name": "x\udc80"})
