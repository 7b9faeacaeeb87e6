"""Empty paths: ``Path("")`` is the current folder, so an unset shell variable passed as
``--out "$DIR"`` wrote the outputs into the working directory, ``--json ''`` and
``policy schema -o ''`` skipped the file, and ``--stream ''`` was "a folder". Each is now one
message naming the option."""

from __future__ import annotations

from pathlib import Path

import pytest

from memix.cli import main
from memix.errors import InputError
from memix.output_paths import check_out_dir, check_out_file


@pytest.fixture(scope="module")
def stream(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from memix_stream import Recorder
    from memix_stream.synth import generate

    path = tmp_path_factory.mktemp("s") / "s.mcap"
    with Recorder(path) as rec:
        for frame in generate(4, width=64, height=48, seed=0):
            rec.add(frame)
    return path


def test_empty_output_paths_are_refused() -> None:
    with pytest.raises(InputError, match=r"^--out: empty path; give an output folder \('\.'"):
        check_out_dir("")
    with pytest.raises(InputError, match=r"^--json: empty path; give a file name$"):
        check_out_file("", "--json")


def _run(stream: str, out: str, *extra: str) -> list[str]:
    return ["run", "--backbone", "toy", "--policy", "cut3r", "--stream", stream, "--out", out,
            "--frames", "2", "--threads", "1", "--no-progress", *extra]  # fmt: skip


@pytest.mark.parametrize(
    ("case", "fragment"),
    [
        ("run out", "--out: empty path; give an output folder ('.' for the current one)"),
        ("run stream", "--stream: empty path; give a stream .mcap file"),
        ("run weights", "--weights: empty path; give a .safetensors weights file"),
        ("run weights folder", "is a folder; give a .safetensors file"),
        ("eval out", "--out: empty path; give an output folder ('.' for the current one)"),
        ("bench json", "--json: empty path; give a file name"),
        ("schema", "--output: empty path; give a file name"),
        ("demo", "memix demo: --out: empty path; give an output folder"),
    ],
)
def test_cli_refuses_an_empty_path(case, fragment, stream, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # where an empty path used to write
    argv = {
        "run out": _run(str(stream), ""),
        "run stream": _run("", "o"),
        "run weights": _run(str(stream), "o", "--weights", ""),
        "run weights folder": _run(str(stream), "o", "--weights", str(tmp_path)),
        "eval out": ["eval", "pose", "--backbone", "toy", "--policy", "cut3r",
                     "--stream", str(stream), "--frames", "2", "--out", "", "--no-plots"],
        "bench json": ["bench", "--backbone", "toy", "--frames", "100", "--json", ""],
        "schema": ["policy", "schema", "-o", ""],
        "demo": ["demo", "--out", ""],
    }[case]  # fmt: skip
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and captured.out == ""
    assert captured.err.startswith("memix: error: ") and fragment in captured.err, captured.err
    assert list(tmp_path.iterdir()) == []
