"""The ``memix stream`` commands (through the plugin hook) and their registration cost."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import memix_stream as ms
from memix import stream_cli


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="memix")
    sub = parser.add_subparsers(dest="command")
    stream_cli.add_commands(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_synth_info_convert(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    assert (
        _run(
            [
                "stream",
                "synth",
                str(out),
                "--frames",
                "5",
                "--width",
                "8",
                "--height",
                "6",
                "--seed",
                "2",
            ]
        )
        == 0
    )
    assert len(ms.open(out)) == 5
    capsys.readouterr()
    assert _run(["stream", "info", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stream"]["frames"] == 5 and d["stream"]["resolution"] == [8, 6]
    assert d["stream"]["ground_truth"] == {
        "depth_frames": 5,
        "intrinsics": True,
        "pose": True,
        "depth": True,
    }
    assert _run(["stream", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames: 5" in text and "pose (camera-to-world): /tf" in text
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    from PIL import Image

    for i in range(2):
        Image.new("RGB", (4, 3), (i, 2, 3)).save(imgs / f"{i}.png")
    assert (
        _run(["stream", "convert", "images", str(imgs), str(tmp_path / "i.mcap"), "--fps", "5"])
        == 0
    )
    assert ms.open(tmp_path / "i.mcap")[1].timestamp_ns == 200_000_000
    assert _run(["stream", "convert", "tum", str(imgs), str(tmp_path / "t.mcap")]) == 1
    assert "rgb.txt" in capsys.readouterr().err


def test_info_on_a_file_without_images(capsys):
    talker = Path(__file__).resolve().parents[1] / "data" / "mcap" / "talker.mcap"
    assert _run(["stream", "info", str(talker)]) == 2
    out = capsys.readouterr().out
    assert "/rosout" in out and "no image topic" in out


def test_registration_does_not_import_torch():
    code = (
        "import argparse, sys\n"
        "import memix.stream_plugin as p\n"
        "p.register_commands(argparse.ArgumentParser().add_subparsers())\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_info_reports_damage(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    from memix_stream import synth

    synth.write(out, 20)  # one zstd chunk of several blocks: the cut one is salvaged in part
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert _run(["stream", "info", str(cut), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["indexed_from"] == "scan" and "truncated" in d["damage"]["reason"]
    assert 0 < d["stream"]["frames"] < 20


def test_stream_writers_missing_scipy_name_the_convert_extra(tmp_path, monkeypatch, capsys):
    from memix.cli import main

    monkeypatch.setitem(sys.modules, "scipy", None)  # `import scipy` now fails
    src = tmp_path / "src"
    src.mkdir()
    cases = [
        (["stream", "synth", str(tmp_path / "s.mcap"), "--frames", "2"], "memix stream synth"),
        (["stream", "convert", "tum", str(src), str(tmp_path / "t.mcap")], "memix stream convert"),
    ]
    for argv, command in cases:
        assert main(argv) == 2, argv
        assert capsys.readouterr().err == (
            f"memix: error: {command} needs the 'convert' extra (scipy is not installed): "
            "pip install 'memix[convert]'\n"
        )
    assert not list(tmp_path.glob("*.mcap"))
