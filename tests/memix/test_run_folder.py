"""``memix.run_folder``: the manifest, ownership and input checks, the folder lock, and the
single-file writers (``memix stream convert/synth``, ``memix new-plugin``) using them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from memix.cli import main
from memix.errors import InputError
from memix.run_folder import (
    MANIFEST,
    FolderInUseError,
    RunFolder,
    check_file_not_input,
    check_folder_not_input,
    is_mcap,
    is_safetensors,
)


def test_manifest_names_tool_version_inputs_and_state(tmp_path) -> None:
    import memix

    folder = RunFolder(tmp_path / "d", "run", outputs=("a.txt",))
    with folder.lock():
        folder.claim({"--stream": "s.mcap", "--weights": None})
        folder.set_state("complete", frames=3)
    m = json.loads((tmp_path / "d" / MANIFEST).read_text())
    assert m["tool"] == "memix" and m["version"] == memix.__version__ and m["command"] == "run"
    assert m["inputs"] == {"--stream": "s.mcap"} and m["state"] == "complete" and m["frames"] == 3
    assert m["pid"] == os.getpid()


def test_foreign_folder_holding_an_output_name_is_refused(tmp_path) -> None:
    (tmp_path / "a.txt").write_text("x")
    folder = RunFolder(tmp_path, "run", outputs=("a.txt", "b"))
    with pytest.raises(InputError, match=r"not a memix run folder .* holds a.txt; memix never"):
        folder.check_owned()
    with pytest.raises(InputError, match=r"holds a\.txt"), folder.lock():
        folder.claim()
    assert not (tmp_path / MANIFEST).exists()
    RunFolder(tmp_path, "run", outputs=("b",)).check_owned()  # holds none of its names: fine


def test_a_damaged_manifest_is_refused(tmp_path) -> None:
    (tmp_path / MANIFEST).write_text("{")
    with pytest.raises(InputError, match=rf"{MANIFEST}: unreadable run manifest"):
        RunFolder(tmp_path, "run", outputs=()).check_owned()


def test_output_is_or_contains_an_input(tmp_path) -> None:
    (tmp_path / "sub").mkdir()
    src = tmp_path / "sub" / "in.mcap"
    src.write_bytes(b"x")
    for out in (tmp_path, tmp_path / "sub"):
        with pytest.raises(InputError, match="contains the input --stream"):
            check_folder_not_input(out, {"--stream": src}, "--out")
    check_folder_not_input(tmp_path / "other", {"--stream": src, "--weights": None}, "--out")
    link = tmp_path / "l.mcap"
    link.symlink_to(src)
    with pytest.raises(InputError, match="is the input IN"):
        check_file_not_input(link, {"IN": src}, "OUT")
    check_file_not_input(tmp_path / "new.mcap", {"IN": src}, "OUT")


def test_the_lock_refuses_a_second_holder_and_is_released(tmp_path) -> None:
    a = RunFolder(tmp_path, "eval", outputs=())
    with a.lock():
        a.claim()
        second = RunFolder(tmp_path, "eval", outputs=())
        with pytest.raises(FolderInUseError) as exc, second.lock():
            pass
        assert f"is in use by pid {os.getpid()} (memix eval)" in str(exc.value)
    with RunFolder(tmp_path, "eval", outputs=()).lock():
        pass


def test_file_kinds() -> None:
    assert is_mcap(b"\x89MCAP0\r\n") and not is_mcap(b"hello")
    assert is_safetensors((2).to_bytes(8, "little") + b"{}")
    assert not is_safetensors(b"my notes, not a tensor file")


def test_stream_synth_and_convert_never_replace_a_foreign_file_or_their_input(
    tmp_path, capsys
) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    assert main(["stream", "synth", str(notes), "--frames", "2"]) == 2
    assert "exists and is not an MCAP file" in capsys.readouterr().err
    assert notes.read_text() == "mine"
    assert main(["stream", "synth", str(tmp_path), "--frames", "2"]) == 2
    assert "is a folder" in capsys.readouterr().err
    out = tmp_path / "s.mcap"
    assert (
        main(["stream", "synth", str(out), "--frames", "2", "--width", "32", "--height", "24"]) == 0
    )
    assert (
        main(["stream", "synth", str(out), "--frames", "3", "--width", "32", "--height", "24"]) == 0
    )
    capsys.readouterr()
    images = tmp_path / "images"
    images.mkdir()
    (images / "x.mcap").write_bytes(out.read_bytes())
    assert (
        main(["stream", "convert", "images", str(images / "x.mcap"), str(images / "x.mcap")]) == 2
    )
    assert "is the input SRC" in capsys.readouterr().err


def test_new_plugin_refuses_a_file_as_dir_and_a_dangling_link(tmp_path, capsys) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["new-plugin", "demo", "--dir", str(f)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "memix-plugin-demo").symlink_to(tmp_path / "nowhere")
    assert main(["new-plugin", "demo", "--dir", str(tmp_path)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "memix-plugin-demo").is_symlink()
    assert not Path(tmp_path / "nowhere").exists()
