"""The DPT head runs its convolutions in channels-last memory, as the official code does.

The official ``DPTOutputAdapter`` turns tokens into maps through a concatenated copy and an
einops rearrange, which leaves them channels-last; every convolution of the head then stays
channels-last. Ours must do the same: on the released size a strided NCHW map gives other
numerics (oneDNN picks another algorithm) and is slower (issue 29)."""

from __future__ import annotations

import torch

from memix_cut3r.model.heads.dpt import DPTOutputAdapter, _token_grid


def test_token_grid_is_the_row_major_patch_map_in_channels_last_memory() -> None:
    tokens = torch.randn(2, 1 + 6 * 4, 5)[:, 1:]  # a sliced view, as the decoder's tokens are
    grid = _token_grid(tokens, 6, 4)
    assert grid.shape == (2, 5, 6, 4)
    assert grid.is_contiguous(memory_format=torch.channels_last)
    assert grid.data_ptr() != tokens.data_ptr()  # a fresh copy, not a view of the slice
    assert torch.equal(grid, tokens.transpose(1, 2).reshape(2, 5, 6, 4))


def test_every_convolution_of_the_adapter_sees_channels_last_input() -> None:
    torch.manual_seed(0)
    head = DPTOutputAdapter(4, (32, 16, 16, 16), patch_size=16).eval()
    nh, nw = 8, 6
    tokens = [torch.randn(1, nh * nw, 32)] + [
        torch.randn(1, 1 + nh * nw, 16)[:, 1:] for _ in range(3)
    ]
    seen: dict[str, bool] = {}

    def record(name: str):
        def hook(_m: torch.nn.Module, inputs: tuple[torch.Tensor, ...], _out: object) -> None:
            seen[name] = inputs[0].is_contiguous(memory_format=torch.channels_last)

        return hook

    for name, mod in head.named_modules():
        if isinstance(mod, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            mod.register_forward_hook(record(name))
    with torch.no_grad():
        out = head(tokens, (nh * 16, nw * 16))
    assert out.shape == (1, 4, nh * 16, nw * 16)
    assert seen and all(seen.values()), sorted(n for n, ok in seen.items() if not ok)
