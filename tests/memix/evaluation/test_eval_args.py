"""``memix eval`` refuses, before anything runs, a ``--policy`` or ``--stream`` given twice
(it was computed twice, under labels ``x`` and ``x_1``) and ``--ray`` with ``--workers N>1``
(``--workers`` was silently ignored)."""

from __future__ import annotations

from pathlib import Path

import pytest

from memix.cli import main


def _argv(stream: Path, out: Path, *extra: str) -> list[str]:
    return ["eval", "pose", "--backbone", "toy", "--stream", str(stream), "--frames", "4",
            "--out", str(out), "--threads", "1", "--no-plots", *extra]  # fmt: skip


def test_a_policy_given_twice_is_refused(streams, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    argv = _argv(streams[0], out, "--policy", "cut3r", "--policy", "ttt3r", "--policy", "cut3r")
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        "memix: error: --policy cut3r is given twice; give each policy once\n"
    )
    assert not out.exists()


def test_a_stream_given_twice_is_refused(streams, tmp_path, capsys, monkeypatch) -> None:
    out = tmp_path / "out"
    assert main([*_argv(streams[0], out, "--policy", "cut3r"), "--stream", str(streams[0])]) == 2
    assert capsys.readouterr().err == (
        f"memix: error: --stream {streams[0]} is given twice; give each stream once\n"
    )
    monkeypatch.chdir(streams[0].parent)  # one file, two spellings
    again = f"./{streams[0].name}"
    assert main([*_argv(streams[0], out, "--policy", "cut3r"), "--stream", again]) == 2
    assert capsys.readouterr().err == (
        f"memix: error: --stream {streams[0]} and --stream {again} are the same file; give "
        "each stream once\n"
    )
    assert not out.exists()


@pytest.mark.parametrize("ray", ["local", "auto"])
def test_ray_with_workers_is_refused(ray, streams, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    argv = _argv(streams[0], out, "--policy", "cut3r", "--ray", ray, "--workers", "3")
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        f"memix: error: --ray and --workers are alternatives: --ray {ray} runs the jobs on "
        "Ray, --workers 3 in 3 local processes; give one of them\n"
    )
    assert not out.exists()


def test_same_named_policies_from_different_files_still_run(streams, tmp_path, capsys) -> None:
    """Two different files whose labels collide are not duplicates (labels ``p`` and ``p_1``)."""
    paths = []
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        paths.append(tmp_path / sub / "p.yaml")
        paths[-1].write_text("{}\n")
    out = tmp_path / "out"
    argv = _argv(streams[0], out, "--policy", str(paths[0]), "--policy", str(paths[1]))
    assert main(argv) == 0
    assert "p_1" in (out / "report.md").read_text()
