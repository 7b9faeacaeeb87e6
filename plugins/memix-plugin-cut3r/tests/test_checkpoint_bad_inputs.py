"""Bad checkpoint and snapshot files: one :class:`CheckpointError` naming the file and the
tensor, never a traceback from torch or safetensors, never a silently loaded broken model."""

from __future__ import annotations

import json

import pytest
import torch
from memix import cli
from memix.errors import MemixError
from safetensors.torch import save_file

from memix_cut3r.checkpoint import META_CONFIG, CheckpointError, convert, read_official
from memix_cut3r.loading import build_model, random_init_
from memix_cut3r.model import Cut3rConfig, Cut3rModel
from memix_cut3r.streaming import Cut3rStreamer
from memix_cut3r.testing import make_frames

CONFIG = "cut3r-tiny-224linear"


def _meta(model) -> dict[str, str]:
    return {META_CONFIG: json.dumps(model.config.to_dict())}


def test_checkpoint_errors_are_memix_errors() -> None:
    assert issubclass(CheckpointError, MemixError) and issubclass(CheckpointError, ValueError)


def test_a_pth_given_as_weights_says_to_convert_it(tmp_path, state) -> None:
    pth = tmp_path / "model.pth"
    torch.save({"model": state, "args": None}, pth)
    for config in (None, CONFIG):
        with pytest.raises(CheckpointError) as exc:
            build_model(config, str(pth))
        assert str(exc.value) == (
            f"{pth}: is a PyTorch .pth checkpoint, not safetensors; convert it first: "
            f"memix cut3r convert {pth} OUT.safetensors"
        )


def test_weights_of_an_integer_dtype_are_refused(tmp_path, state, tiny_linear) -> None:
    path = tmp_path / "int.safetensors"
    name = "decoder_embed.weight"
    save_file(dict(state, **{name: state[name].to(torch.int32)}), str(path), _meta(tiny_linear))
    with pytest.raises(CheckpointError) as exc:
        build_model(weights=str(path))
    assert str(exc.value) == (
        f"{path}: 1 tensor(s) have the wrong kind of dtype (floating-point weights need F16, "
        f"BF16, F32 or F64): {name}: file torch.int32 vs model torch.float32"
    )


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused(tmp_path, state, tiny_linear, value) -> None:
    path = tmp_path / "bad.safetensors"
    name = "decoder_embed.bias"
    broken = state[name].clone()
    broken[3] = value
    save_file(dict(state, **{name: broken}), str(path), _meta(tiny_linear))
    with pytest.raises(CheckpointError) as exc:
        build_model(weights=str(path))
    assert str(exc.value) == (
        f"{path}: 1 tensor(s) hold NaN or inf values: {name}; the checkpoint is damaged or "
        "comes from a diverged training run"
    )


@pytest.mark.parametrize(
    ("meta", "fragment"),
    [
        ("{not json", "Expecting property name"),
        (json.dumps({"colour": "red"}), "unknown CUT3R config keys ['colour']"),
        ("[1, 2]", "expected a JSON object, got list"),
    ],
)
def test_a_bad_stored_configuration_is_named(tmp_path, state, meta, fragment) -> None:
    path = tmp_path / "meta.safetensors"
    save_file(state, str(path), {META_CONFIG: meta})
    with pytest.raises(CheckpointError) as exc:
        build_model(weights=str(path))
    text = str(exc.value)
    assert text.startswith(f"{path}: the metadata entry 'cut3r_config' is not a valid CUT3R")
    assert fragment in text and text.endswith(
        "pass config=... (or --config) to use a named configuration"
    )
    assert isinstance(build_model(CONFIG, str(path)), Cut3rModel)  # an explicit config still works


def test_truncated_folder_and_unknown_config(tmp_path, state, tiny_linear) -> None:
    path = tmp_path / "cut.safetensors"
    save_file(state, str(path), _meta(tiny_linear))
    data = path.read_bytes()
    path.write_bytes(data[:40])
    with pytest.raises(CheckpointError, match=r"not a readable safetensors file \(header length"):
        build_model(CONFIG, str(path))
    with pytest.raises(CheckpointError, match="is a folder; give the checkpoint file"):
        build_model(CONFIG, str(tmp_path))
    with pytest.raises(CheckpointError, match="unknown CUT3R configuration 'cut3r-tiny-224'"):
        build_model("cut3r-tiny-224")


def test_cli_run_with_a_bad_checkpoint_is_one_message(tmp_path, state, capsys) -> None:
    pth = tmp_path / "model.pth"
    torch.save(state, pth)
    stream = tmp_path / "s.mcap"
    stream.write_bytes(b"unused: the weights are refused first")
    rc = cli.main(
        ["run", "--backbone", "cut3r", "--weights", str(pth), "--policy", "cut3r",
         "--stream", str(stream), "--out", str(tmp_path / "out"), "--no-progress"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.startswith(f"memix: error: {pth}: is a PyTorch .pth checkpoint, not safetensors")


def test_convert_refuses_bad_input_and_leaves_no_partial_output(tmp_path, state, capsys) -> None:
    plain = tmp_path / "plain.pth"
    torch.save(state, plain)

    def refused(argv: list[str]) -> str:  # memix: error: … on stderr, exit 2, stdout empty
        assert cli.main(["cut3r", "convert", *argv]) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err.startswith("memix: error: ")
        assert "Traceback" not in captured.err
        return captured.err

    assert (
        "cannot infer the configuration from the tensor shapes "
        "(unsupported CUT3R configuration: state_dec: width 96 / 16 heads"
    ) in refused([str(plain), str(tmp_path / "o.safetensors")])
    err = refused([str(plain), str(tmp_path / "o.st"), "--config", "x"])
    assert "unknown CUT3R configuration 'x'" in err
    missing_dir = tmp_path / "no" / "o.safetensors"
    err = refused([str(plain), str(missing_dir)])
    assert f"{missing_dir}: the folder {missing_dir.parent} does not exist" in err
    name = "decoder_embed.weight"
    nan = dict(state, **{name: torch.full_like(state[name], float("nan"))})
    torch.save(nan, tmp_path / "nan.pth")
    out = tmp_path / "nan.safetensors"
    with pytest.raises(CheckpointError, match=f"1 tensor\\(s\\) hold NaN or inf values: {name}"):
        convert(tmp_path / "nan.pth", out, config=CONFIG)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nan.pth", "plain.pth"]
    torch.save({"state_dict": state}, tmp_path / "wrapped.pth")
    with pytest.raises(CheckpointError) as exc:
        read_official(tmp_path / "wrapped.pth")
    assert str(exc.value).endswith(
        "expected a dict with 'model' (the state dict) and 'args', or a plain state dict of "
        "tensors; found a dict with keys ['state_dict']"
    )


def test_snapshot_of_another_pose_memory_size_is_refused(tiny_linear, tmp_path) -> None:
    cfg = Cut3rConfig.from_dict(dict(tiny_linear.config.to_dict(), local_mem_size=8))
    other = random_init_(Cut3rModel(cfg), seed=0).eval()
    with Cut3rStreamer(tiny_linear, policy="ttt3r", size=64) as s:
        s.step(make_frames(1)[0])
        s.save_state(tmp_path / "snap.safetensors")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap.safetensors"]  # no temp file
    with Cut3rStreamer(other, policy="ttt3r", size=64) as s2:
        with pytest.raises(CheckpointError) as exc:
            s2.load_state(tmp_path / "snap.safetensors")
        text = str(exc.value)
        snap = tmp_path / "snap.safetensors"
        assert text.startswith(
            f"{snap}: model: the snapshot was taken with another CUT3R configuration: "
        )
        assert "mem: snapshot (1, 16, 192) vs this model (1, 8, 192)" in text
        with pytest.raises(CheckpointError, match="no such stream snapshot file") as missing:
            s2.load_state(tmp_path / "absent.safetensors")
        assert isinstance(missing.value, FileNotFoundError)  # as safetensors raised before
        (tmp_path / "junk.safetensors").write_bytes(b"junk")
        with pytest.raises(CheckpointError, match="not a readable stream snapshot"):
            s2.load_state(tmp_path / "junk.safetensors")


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ({"size": 7}, "size must be an integer ≥ 16 (224 or 512 rule), got 7"),
        ({"crop": "maybe"}, "crop must be true or false, got 'maybe'"),
        ({"record": 1}, "record must be true or false, got 1"),
        ({"device": "banana"}, "device 'banana' is not a torch device ("),
    ],
)
def test_streamer_options_are_checked_when_built(tiny_linear, tmp_path, capsys, option, message):
    with pytest.raises(ValueError) as exc:
        Cut3rStreamer(tiny_linear, **option)
    assert str(exc.value).startswith(message)
    ((key, value),) = option.items()
    stream = tmp_path / "s.mcap"
    stream.write_bytes(b"unused: the option is refused first")
    rc = cli.main(
        ["run", "--backbone", "cut3r", "--config", CONFIG, "--policy", "cut3r", "--stream",
         str(stream), "--out", str(tmp_path / "o"), "--streamer-opt", f"{key}={value}"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and message in err


def test_streamer_takes_numpy_booleans_and_integers(tiny_linear) -> None:
    """Values from numpy (a sweep grid, an array of flags) are valid options."""
    import numpy as np

    s = Cut3rStreamer(tiny_linear, crop=np.bool_(False), record=np.bool_(False), size=np.int64(224))
    assert s.crop is False and s.size == 224 and type(s.size) is int
    s.close()


def test_a_missing_checkpoint_is_also_a_file_not_found_error(tmp_path) -> None:
    from memix_cut3r.checkpoint import info, mmap_safetensors, read_metadata

    for read in (read_official, read_metadata, info, mmap_safetensors):
        with pytest.raises(FileNotFoundError, match=r"absent\.pth: no such file") as exc:
            read(tmp_path / "absent.pth")
        assert isinstance(exc.value, CheckpointError)
        with pytest.raises(FileNotFoundError, match="is a folder; give the checkpoint file"):
            read(tmp_path)


def test_a_file_that_is_not_a_pth_is_named_before_torch_load(tmp_path, capsys) -> None:
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    text = tmp_path / "notes.pth"
    text.write_text("hello world")
    real = tmp_path / "w.pth"
    save_file({"a": torch.zeros(2)}, str(real))
    for path, message in (
        (empty, f"{empty}: is empty (0 bytes); give an official CUT3R .pth checkpoint"),
        (
            text,
            f"{text}: not a PyTorch .pth checkpoint (a torch.save zip archive or pickle; the "
            "file starts with b'hell')",
        ),
        (
            real,
            f"{real}: not a PyTorch .pth checkpoint (a torch.save zip archive or pickle; the "
            "file starts with b'8\\x00\\x00\\x00'); it looks like a safetensors file, which "
            "needs no conversion (name it *.safetensors)",
        ),
    ):
        with pytest.raises(CheckpointError) as exc:
            read_official(path)
        assert str(exc.value) == message
    with pytest.raises(CheckpointError, match=r"^empty path; give the checkpoint file$"):
        read_official("")  # was ".: is a folder" (Path("") is the current folder)
    assert cli.main(["cut3r", "info", str(empty)]) == 2  # an IndexError traceback before
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith(f"memix: error: {empty}: is empty")


@pytest.mark.parametrize("dtype", [torch.int8, torch.int32, torch.bool])
def test_info_flags_what_loading_refuses(tmp_path, state, tiny_linear, capsys, dtype) -> None:
    """`memix cut3r info` said nothing of an int8 weight that `memix run` then refused: both
    now go through one validation (memix_cut3r.safetensors_io.weight_problems)."""
    from memix_cut3r.checkpoint import info

    path = tmp_path / "int8.safetensors"
    name = "decoder_embed.weight"
    save_file(dict(state, **{name: state[name].to(dtype)}), str(path), _meta(tiny_linear))
    with pytest.raises(CheckpointError) as refused:
        build_model(weights=str(path))
    problems = info(path)["problems"]
    assert problems and str(refused.value) == f"{path}: " + problems[0]
    assert f"{name}: file {dtype} vs model torch.float32" in problems[0]
    assert cli.main(["cut3r", "info", str(path)]) == 1
    assert "wrong kind of dtype" in capsys.readouterr().out


def test_info_problems_are_exactly_what_loading_refuses(tmp_path, state, tiny_linear) -> None:
    from memix_cut3r.checkpoint import info

    ok = tmp_path / "ok.safetensors"
    save_file(state, str(ok), _meta(tiny_linear))
    assert info(ok)["problems"] == []
    build_model(weights=str(ok))  # and it loads


def test_a_pth_with_integer_weights_is_not_converted(tmp_path, state) -> None:
    from memix_cut3r.checkpoint import convert

    name = "decoder_embed.weight"
    pth = tmp_path / "int.pth"
    torch.save({"model": dict(state, **{name: state[name].to(torch.int8)}), "args": None}, pth)
    out = tmp_path / "int.safetensors"
    with pytest.raises(CheckpointError, match="wrong kind of dtype"):
        convert(pth, out, config=CONFIG)
    assert not out.exists()


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_converted_files_and_stream_states_get_the_umask_mode(tmp_path, state, tiny_linear, umask):
    """safetensors writes its files 0600; memix's outputs get what open() gives (0666 & ~umask),
    as documented in memix.filemode."""
    import os
    import stat

    pth = tmp_path / "m.pth"
    torch.save({"model": state, "args": None}, pth)
    old = os.umask(umask)
    try:
        out = tmp_path / "m.safetensors"
        convert(pth, out, config=CONFIG)
        assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask
        with Cut3rStreamer(tiny_linear, size=64) as s:
            s.step(make_frames(1, 48, 64)[0])
            s.save_state(tmp_path / "state.safetensors")
        assert stat.S_IMODE((tmp_path / "state.safetensors").stat().st_mode) == 0o666 & ~umask
    finally:
        os.umask(old)
