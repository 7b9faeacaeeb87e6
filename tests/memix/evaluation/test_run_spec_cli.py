"""One declarative place to choose a variant: ``--spec`` and ``--backbone-option`` on memix run,
eval and bench, and the run spec's strict validation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from memix.cli import main
from memix.errors import InputError
from memix.run_spec import RunSpecError, load_run_spec


def _cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


def _spec(tmp_path: Path, stream: Path, **extra: str) -> Path:
    body = {
        "backbone": "{name: toy, config: toy-tiny}",
        "policy": "ttt3r_memix",
        "stream": str(stream),
        **extra,
    }
    p = tmp_path / "run.yaml"
    p.write_text("version: 1\n" + "".join(f"{k}: {v}\n" for k, v in body.items()), "utf-8")
    return p


def test_run_from_a_spec_equals_the_same_run_from_flags(streams, tmp_path, capsys) -> None:
    spec = _spec(tmp_path, streams[0])
    common = ["--frames", "3", "--threads", "1", "--no-progress"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert _cli(capsys, ["run", "--spec", str(spec), "--out", str(a), *common])[0] == 0
    flags = ["--backbone", "toy", "--config", "toy-tiny", "--policy", "ttt3r_memix"]
    argv = ["run", *flags, "--stream", str(streams[0]), "--out", str(b), *common]
    assert _cli(capsys, argv)[0] == 0
    assert (a / "trajectory.tum").read_bytes() == (b / "trajectory.tum").read_bytes()
    ja, jb = (json.loads((d / "run.json").read_text()) for d in (a, b))
    assert ja["write_counts"] == jb["write_counts"]


def test_a_flag_overrides_the_spec_field(streams, tmp_path, capsys) -> None:
    spec = _spec(tmp_path, streams[0])
    out = tmp_path / "o"
    argv = ["run", "--spec", str(spec), "--policy", "cut3r", "--out", str(out)]
    assert _cli(capsys, [*argv, "--frames", "2", "--threads", "1", "--no-progress"])[0] == 0
    counts = np.asarray(json.loads((out / "run.json").read_text())["write_counts"])
    assert (counts == 2).all()  # cut3r writes every token on every frame


def test_backbone_option_reaches_build_and_a_refusal_is_one_line(streams, tmp_path, capsys) -> None:
    spec = _spec(tmp_path, streams[0])
    out = tmp_path / "o"
    argv = ["run", "--spec", str(spec), "--out", str(out), "--no-progress"]
    rc, err = _cli(capsys, [*argv, "--backbone-option", "colour=blue"])
    assert rc == 2 and err.startswith("memix: error: "), err
    assert "build options ['colour']" in err and "valid: ['device']" in err, err
    assert not out.exists()
    rc, err = _cli(capsys, [*argv, "--backbone-option", "adapter.speed=3"])
    assert rc == 2 and "no hook-file option 'speed'" in err, err


def test_spec_errors_name_file_line_and_field(tmp_path, streams) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nbackbone: {name: toy}\npolicy: cut3r\nstreem: x.mcap\n", "utf-8")
    with pytest.raises(RunSpecError, match=r"bad\.yaml:4:1: streem: unknown key 'streem'"):
        load_run_spec(bad)
    bad.write_text("backbone: {name: toyy}\n", "utf-8")
    with pytest.raises(RunSpecError, match=r"backbone\.name: unknown backbone 'toyy'.*'toy'"):
        load_run_spec(bad)
    bad.write_text("backbone: {name: toy, config: huge}\n", "utf-8")
    with pytest.raises(RunSpecError, match=r"backbone\.config: .*no configuration 'huge'"):
        load_run_spec(bad)
    bad.write_text("backbone: {name: toy}\npolicy: ttt3r_memx\n", "utf-8")
    with pytest.raises(RunSpecError, match=r"bad\.yaml:2:\d+: policy: .*ttt3r_memix"):
        load_run_spec(bad)
    bad.write_text("backbone: {name: toy, options: {device: [cpu]}}\n", "utf-8")
    with pytest.raises(RunSpecError, match=r"backbone\.options\.device"):
        load_run_spec(bad)
    with pytest.raises(RunSpecError, match="no registered run spec of that name"):
        load_run_spec("no_such_spec")


def test_relative_paths_are_relative_to_the_spec_file(tmp_path, streams) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "p.yaml").write_text("gate: {name: ttt3r}\n", "utf-8")
    spec = tmp_path / "sub" / "s.yaml"
    spec.write_text("backbone: {name: toy}\npolicy: p.yaml\nstream: s.mcap\n", "utf-8")
    got = load_run_spec(spec)
    assert got.policy == str(tmp_path / "sub" / "p.yaml")
    assert got.stream == str(tmp_path / "sub" / "s.mcap")


def test_eval_and_bench_take_the_spec(streams, tmp_path, capsys) -> None:
    spec = _spec(tmp_path, streams[0])
    out = tmp_path / "ev"
    argv = ["eval", "pose", "--spec", str(spec), "--frames", "3", "--out", str(out), "--no-plots"]
    assert _cli(capsys, argv)[0] == 0
    table = json.loads((out / "table.json").read_text())
    assert "ttt3r_memix" in json.dumps(table)
    settings = json.loads((out / "settings.json").read_text())
    assert settings["settings"]["config"] == "toy-tiny"
    bench = ["bench", "--spec", str(spec), "--skip-table", "--frames", "100", "--threads", "1"]
    rc, err = _cli(capsys, [*bench, "--backbone-option", "colour=blue"])
    assert rc == 2 and "build options ['colour']" in err, err


def test_options_merge_into_the_right_place() -> None:
    spec = load_run_spec("official_memix")
    merged = spec.with_backbone_options(
        {"state_write_rule": "ttsa3r", "adapter.reset_starts_stream": True}
    )
    assert merged.backbone.options["state_write_rule"] == "ttsa3r"
    assert merged.backbone.options["encoder_rope_dtype"] == "float32"
    assert merged.backbone.adapter == {"reset_starts_stream": True}
    assert spec.backbone.adapter == {"reset_starts_stream": False}  # the original is unchanged
    with pytest.raises(InputError, match="--backbone-option"):
        from memix.run_spec import parse_backbone_options

        parse_backbone_options(["novalue"])


def test_the_reconstruction_environment_takes_the_spec(streams, tmp_path) -> None:
    import gymnasium as gym

    import memix_stream  # noqa: F401  (registers the environments)

    spec = _spec(tmp_path, streams[0])
    env = gym.make("memix/Reconstruction-v0", path=str(streams[0]), spec=str(spec))
    try:
        env.reset(seed=0)
        inner = env.unwrapped
        assert inner.session.policy.name == "ttt3r_memix"
        from memix.testing.toy import CONFIGS

        assert inner.model.config == CONFIGS["toy-tiny"]
    finally:
        env.close()
    with pytest.raises(ValueError, match="give either spec or backbone"):
        gym.make("memix/Reconstruction-v0", path=str(streams[0]), spec=str(spec), backbone="toy")
