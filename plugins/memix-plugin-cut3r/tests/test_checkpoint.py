"""Checkpoint conversion (official .pth layout → safetensors), strict loading, refusal of
pickled code, and the ``memix cut3r`` CLI."""

from __future__ import annotations

import json
import os

import pytest
import torch

from memix_cut3r.checkpoint import (
    CheckpointError,
    config_from_file,
    convert,
    info,
    read_metadata,
)
from memix_cut3r.loading import build_model
from memix_cut3r.model import Cut3rConfig
from memix_cut3r.testing import make_views

TINY_ARGS = (
    "ARCroco3DStereo(ARCroco3DStereoConfig(freeze='encoder', state_size=56, state_pe='2d', "
    "pos_embed='RoPE100', rgb_head=True, pose_head=True, "
    "patch_embed_cls='ManyAR_PatchEmbed', img_size=(512, 512), head_type='linear', "
    "output_mode='pts3d+pose', depth_mode=('exp', -inf, inf), conf_mode=('exp', 1, inf), "
    "pose_mode=('exp', -inf, inf), enc_embed_dim=128, enc_depth=2, enc_num_heads=4, "
    "dec_embed_dim=96, dec_depth=3, dec_num_heads=4, state_dec_num_heads=6, "
    "local_mem_size=16))"
)


def _official_args(model_string: str):
    """``args`` as the official trainer stores it: an OmegaConf config (a dict if absent)."""
    try:
        from omegaconf import OmegaConf
    except ImportError:
        return {"model": model_string}
    return OmegaConf.create({"model": model_string, "lr": 1e-4, "data": {"views": [4, 64]}})


@pytest.fixture(scope="module")
def official_ckpt(tmp_path_factory, tiny_linear):
    """A small checkpoint in the official layout, with 'module.' prefixes and extra entries."""
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pth"
    sd = {f"module.{k}": v.clone() for k, v in tiny_linear.state_dict().items()}
    torch.save(
        {"model": sd, "args": _official_args(TINY_ARGS), "epoch": 4, "best_so_far": 0.1},
        path,
    )
    return path


def test_args_string_is_parsed_without_eval():
    cfg = Cut3rConfig.from_args_string(TINY_ARGS)
    assert (cfg.state_size, cfg.enc_embed_dim, cfg.dec_depth, cfg.head_type) == (
        56,
        128,
        3,
        "linear",
    )
    assert cfg.depth_mode == ("exp", -float("inf"), float("inf"))
    assert cfg.patch_embed_cls == "PatchEmbedDust3R" and cfg.landscape_only is False
    with pytest.raises(ValueError, match="unsupported expression"):
        Cut3rConfig.from_args_string(
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=__import__('os')))"
        )


def test_convert_writes_config_and_loads_bit_identically(official_ckpt, tmp_path, tiny_linear):
    out = tmp_path / "tiny.safetensors"
    cfg, n = convert(official_ckpt, out)
    assert n == len(tiny_linear.state_dict())
    meta = read_metadata(out)
    assert meta["format"] == "memix-cut3r/1" and meta["cut3r_config_name"] == "cut3r-tiny-224linear"
    assert config_from_file(out) == cfg
    assert json.loads(meta["cut3r_config"])["state_size"] == 56
    loaded = build_model(weights=str(out))
    for k, v in tiny_linear.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    view = make_views(1)[0]
    with torch.no_grad():
        a, _ = loaded.forward_step(view)
        b, _ = tiny_linear.forward_step(view)
    assert torch.equal(a["pts3d_in_other_view"], b["pts3d_in_other_view"])
    d = info(out)
    assert d["config_name"] == "cut3r-tiny-224linear" and not d["problems"]
    assert info(official_ckpt)["num_tensors"] == n


def test_mismatched_checkpoint_lists_every_problem(tmp_path, tiny_linear):
    sd = dict(tiny_linear.state_dict())
    sd.pop("pose_token")
    sd.pop("dec_norm.bias")
    sd["extra.weight"] = torch.zeros(3)
    sd["decoder_embed.bias"] = torch.zeros(95)
    bad = tmp_path / "bad.pth"
    torch.save({"model": sd, "args": {"model": TINY_ARGS}}, bad)
    with pytest.raises(CheckpointError) as e:
        convert(bad, tmp_path / "bad.safetensors")
    msg = str(e.value)
    for needle in (
        "2 missing",
        "pose_token",
        "dec_norm.bias",
        "1 unexpected",
        "extra.weight",
        "1 mis-shaped",
        "decoder_embed.bias: file (95,) vs model (96,)",
    ):
        assert needle in msg, (needle, msg)
    assert not (tmp_path / "bad.safetensors").exists()
    # the same strictness applies to a safetensors file at load time
    from safetensors.torch import save_file

    st = tmp_path / "bad.safetensors"
    save_file({k: v.contiguous() for k, v in sd.items()}, str(st))
    with pytest.raises(CheckpointError, match="pose_token"):
        build_model("cut3r-tiny-224linear", weights=str(st))


class _Payload:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_checkpoint_with_pickled_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    p = _Payload()
    p.marker = marker
    evil = tmp_path / "evil.pth"
    torch.save({"model": {"w": torch.zeros(1)}, "args": p}, evil)
    with pytest.raises(CheckpointError, match="refused to load"):
        convert(evil, tmp_path / "evil.safetensors")
    assert not marker.exists()
    assert not (tmp_path / "evil.safetensors").exists()


def test_cli_convert_and_info(official_ckpt, tmp_path, capsys):
    cli = pytest.importorskip("memix.cli")
    out = tmp_path / "cli.safetensors"
    assert cli.main(["cut3r", "convert", str(official_ckpt), str(out)]) == 0
    assert out.is_file()
    assert cli.main(["cut3r", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cut3r-tiny-224linear" in text and "state_size: 56" in text
    missing = tmp_path / "missing.safetensors"
    for extra in ([], ["--json"]):  # the error goes to stderr: stdout stays parseable JSON
        assert cli.main(["cut3r", "info", str(missing), *extra]) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and "Traceback" not in captured.err
        assert captured.err.startswith(f"memix: error: {missing}") and captured.err.count("\n") == 1


def test_half_precision_file_loads_as_float32(tmp_path, tiny_linear):
    from safetensors.torch import save_file

    st = tmp_path / "half.safetensors"
    save_file({k: v.half().contiguous() for k, v in tiny_linear.state_dict().items()}, str(st))
    m = build_model("cut3r-tiny-224linear", weights=str(st))
    w = m.decoder_embed.weight
    assert w.dtype == torch.float32
    assert torch.equal(w, tiny_linear.decoder_embed.weight.half().float())


def test_loaded_tensors_are_aligned_as_torch_allocates(official_ckpt, tmp_path):
    """Adopted or copied, every loaded tensor starts on a 64-byte boundary: MKL's small-GEMM
    kernels on some CPUs give alignment-dependent last bits, which would make a loaded model
    compute other bits than the same weights in memory."""
    from memix_cut3r.checkpoint import mmap_safetensors
    from memix_cut3r.safetensors_io import TENSOR_ALIGNMENT

    out = tmp_path / "aligned.safetensors"
    convert(official_ckpt, out)
    mapped = mmap_safetensors(out)
    offsets = {k: v.data_ptr() % TENSOR_ALIGNMENT for k, v in mapped.items() if v.numel()}
    assert offsets and not any(offsets.values()), {k: o for k, o in offsets.items() if o}
    m = build_model(weights=str(out))
    assert all(p.data_ptr() % TENSOR_ALIGNMENT == 0 for p in m.state_dict().values())


def test_weights_are_memory_mapped_copy_on_write(official_ckpt, tmp_path, tiny_linear):
    from safetensors.torch import load_file

    from memix_cut3r.checkpoint import mmap_safetensors

    out = tmp_path / "mm.safetensors"
    convert(official_ckpt, out)
    mapped = mmap_safetensors(out)
    ref = load_file(str(out))
    assert set(mapped) == set(ref) and all(torch.equal(mapped[k], ref[k]) for k in ref)
    m = build_model(weights=str(out))
    with torch.no_grad():
        m.decoder_embed.weight.add_(1.0)  # in-place change of an adopted, mapped tensor
    again = load_file(str(out))["decoder_embed.weight"]
    assert torch.equal(again, tiny_linear.decoder_embed.weight)  # the file is untouched


def test_convert_never_replaces_its_source_or_a_foreign_file(official_ckpt, tmp_path, capsys):
    """``memix cut3r convert x.pth x.pth`` replaced the source with its conversion."""
    from memix.cli import main

    src = tmp_path / "x.pth"
    src.write_bytes(official_ckpt.read_bytes())
    before = src.read_bytes()
    link = tmp_path / "link.safetensors"
    link.symlink_to(src)
    for out in (src, link):
        assert main(["cut3r", "convert", str(src), str(out)]) == 2
        assert "is the input IN" in capsys.readouterr().err
    assert src.read_bytes() == before
    notes = tmp_path / "notes.safetensors"
    notes.write_text("my notes")
    with pytest.raises(CheckpointError, match="exists and is not a safetensors file"):
        convert(src, notes)
    assert notes.read_text() == "my notes"
    out = tmp_path / "w.safetensors"
    convert(src, out)
    convert(src, out)  # an earlier conversion is replaced
    assert (out.stat().st_mode & 0o777) == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
