"""Defaults and messages a new user meets first: one backbone / thread default, plain-text help,
WIDTHxHEIGHT sizes, progress switches, stream info errors, demo --list, eval's horizon."""

from __future__ import annotations

import io

import pytest

from memix.cli import main
from memix.cli_text import plain_doc
from memix.errors import InputError
from memix.progress import progress_bar, rate_text, shown
from memix.sizes import parse_wxh


def test_plain_doc_removes_rst_markup():
    doc = (
        "``memix run``: see :mod:`memix.evaluation.run_cmd` and :class:`~memix.adapter.StateSpec`;"
        " **Speed** and *not* 2 * 3."
    )
    assert plain_doc(doc) == (
        "memix run: see memix.evaluation.run_cmd and StateSpec; Speed and not 2 * 3."
    )
    assert plain_doc(None) == ""


@pytest.mark.parametrize("command", [["run"], ["eval", "pose"], ["bench"]])
def test_help_has_no_restructuredtext(command, capsys):
    with pytest.raises(SystemExit):
        main([command[0], "--help"])
    text = capsys.readouterr().out
    assert "``" not in text and ":mod:" not in text and ":class:" not in text
    assert "--threads" in text and "default 1" in text


def test_one_backbone_and_thread_default_for_run_eval_bench():
    from memix.cli import build_parser
    from memix.evaluation.spec_args import resolve_spec_arguments

    parser = build_parser()
    common = ["--policy", "cut3r", "--stream", "s.mcap", "--out", "o"]
    for argv in (["run", *common], ["eval", "pose", *common], ["bench"]):
        args = parser.parse_args(argv)
        assert args.backbone is None  # not given: a --spec may name it, else the default
        resolve_spec_arguments(args)
        assert (args.backbone, args.config, args.weights, args.threads) == ("cut3r", None, None, 1)
    assert parser.parse_args(["check", "toy"]).threads == 1
    assert parser.parse_args(["demo"]).threads == 1


def test_sizes_are_width_by_height_everywhere():
    assert parse_wxh("64x48") == (64, 48)
    assert parse_wxh(" 96×64 ") == (96, 64)
    for bad in ("64", "64x", "0x48", "64x48x3", "-1x4", "axb"):
        with pytest.raises(InputError, match=r"expected WIDTHxHEIGHT in pixels, width first"):
            parse_wxh(bad, "--size")


def test_check_reads_the_size_as_width_by_height(capsys):
    assert main(["check", "toy", "--frames", "2", "--size", "24x16", "--no-progress"]) == 0
    assert "2 frames 24x16" in capsys.readouterr().out
    assert main(["check", "toy", "--size", "16", "--no-progress"]) == 2
    assert "width first" in capsys.readouterr().err


def test_rates_below_a_twentieth_of_a_frame_per_second_are_seconds_per_frame():
    assert rate_text(10, 1.0) == "10.0 fps"
    assert rate_text(1, 20.0) == "0.1 fps"  # 0.05 fps and above: fps
    assert rate_text(1, 187.0) == "187 s/frame"
    assert rate_text(0, 1.0) == "– fps"


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_only_on_a_terminal_and_not_when_switched_off(monkeypatch):
    assert shown(True, _Tty()) and not shown(False, _Tty()) and not shown(True, io.StringIO())
    monkeypatch.setattr("sys.stderr", io.StringIO())
    bar = progress_bar(3, desc="x")
    assert bar.disable  # not a TTY: nothing drawn
    bar.close()
    monkeypatch.setattr("sys.stderr", _Tty())
    assert not progress_bar(3, desc="x").disable
    assert progress_bar(3, desc="x", enabled=False).disable


def test_stream_info_errors_like_every_command(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["stream", "info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("memix: error: ") and str(bad) in err


def test_demo_list_marks_the_default(capsys):
    from memix.demo import demo_names

    assert main(["demo", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(demo_names()[0]) and lines[0].endswith("[default]")
    assert not any(line.endswith("[default]") for line in lines[1:])


def test_eval_without_frames_scores_the_whole_shortest_stream(tmp_path):
    from memix.evaluation.eval_cmd import run_eval
    from memix_stream import synth

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    synth.write(a, 5, seed=0)
    synth.write(b, 7, seed=1)
    table = run_eval(tasks=("pose",), policies=["cut3r"], streams=[str(a), str(b)],
                     out=tmp_path / "o", plots=False, log=lambda _m: None)  # fmt: skip
    assert table
    jobs = sorted(p.relative_to(tmp_path / "o" / "jobs").as_posix()
                  for p in (tmp_path / "o" / "jobs").rglob("n*.json"))  # fmt: skip
    assert jobs == ["a/cut3r/n5.json", "b/cut3r/n5.json"]


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["eval", "pose", "--policy", "cut3r", "--stream", "s.mcap", "--out", "o"], "memix eval"),
        (["run", "--policy", "cut3r", "--stream", "s.mcap", "--out", "o"], "memix run"),
        (["demo", "toy", "--out", "o"], "memix demo"),
    ],
)
def test_a_command_missing_its_extra_names_it(argv, command, monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "scipy", None)  # `import scipy` now fails
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        f"memix: error: {command} needs the 'eval' extra (scipy is not installed): "
        "pip install 'memix[eval]'\n"
    )


def test_core_dependencies_leave_the_heavy_parts_to_extras():
    from pathlib import Path

    import tomllib

    meta = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["project"]
    core = {d.split(">")[0].split("<")[0].split("[")[0] for d in meta["dependencies"]}
    assert {"torch", "numpy", "pluggy", "gymnasium", "pydantic", "safetensors", "mcap"} <= core
    assert not core & {"scipy", "matplotlib", "ray", "evo", "open3d"}
    extras = meta["optional-dependencies"]
    assert {"eval", "ray", "foxglove", "dev"} <= set(extras)
    assert any(d.startswith("memix[eval") for d in extras["dev"])
