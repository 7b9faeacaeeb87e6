"""Image preprocessing: the official 224 / 512 resize-and-crop rules and [−1, 1] scaling."""

from __future__ import annotations

import numpy as np
import pytest

from memix_cut3r.preprocess import preprocess


def img(h, w, value=None):
    if value is not None:
        return np.full((h, w, 3), value, dtype=np.uint8)
    return np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("hw", "size", "crop", "out_hw"),
    [
        ((480, 640), 512, True, (384, 512)),
        ((436, 1024), 512, True, (208, 512)),  # Sintel
        ((436, 1024), 512, False, (208, 512)),
        ((352, 1216), 512, False, (144, 512)),  # KITTI
        ((640, 480), 512, True, (512, 384)),  # portrait
        ((600, 600), 512, True, (384, 512)),  # square → 4:3
        ((480, 640), 224, True, (224, 224)),
        ((640, 480), 224, False, (224, 224)),
        ((100, 60), 224, True, (224, 224)),  # enlarged (bicubic)
    ],
)
def test_official_sizes(hw, size, crop, out_hw):
    x, rgb = preprocess(img(*hw), size=size, crop=crop)
    assert tuple(x.shape) == (1, 3, *out_hw)
    assert rgb.shape == (*out_hw, 3) and rgb.dtype == np.uint8


def test_normalisation_to_minus_one_one():
    x, _ = preprocess(img(384, 512, 0), size=512)
    assert float(x.min()) == float(x.max()) == -1.0
    x, _ = preprocess(img(384, 512, 255), size=512)
    assert float(x.min()) == float(x.max()) == 1.0
    x, rgb = preprocess(img(384, 512), size=512)  # already 512x384: no resampling
    np.testing.assert_array_equal(rgb, img(384, 512))
    np.testing.assert_allclose(x[0].permute(1, 2, 0).numpy(), (rgb / 255 - 0.5) / 0.5, atol=1e-6)


@pytest.mark.parametrize(
    ("image", "kw", "exc", "match"),
    [
        (np.zeros((48, 64, 3), np.float32), {}, TypeError, "uint8"),
        (np.zeros((48, 64), np.uint8), {}, ValueError, r"\[H, W, 3\]"),
        (np.zeros((48, 64, 4), np.uint8), {}, ValueError, r"\[H, W, 3\]"),
        (np.zeros((10, 100, 3), np.uint8), {"size": 32}, ValueError, "too small"),
        (np.zeros((32, 32, 3), np.uint8), {"size": 32}, ValueError, "multiple of 16"),
    ],
)
def test_clear_errors(image, kw, exc, match):
    with pytest.raises(exc, match=match):
        preprocess(image, **kw)


def test_default_preprocessing_size_follows_the_official_rule_and_small_models():
    from memix_cut3r.model.config import get_config, preprocess_size_for

    assert preprocess_size_for(get_config("cut3r-224-linear")) == 224
    assert preprocess_size_for(get_config("cut3r-512-dpt")) == 512
    small = get_config("cut3r-224-linear").with_options(img_size=(48, 64))
    assert preprocess_size_for(small) == 64  # never upsample past what the model was built for


@pytest.mark.parametrize("hw", [(1, 1), (17, 15), (15, 17), (15, 15)])
def test_frames_below_one_patch_are_refused_not_upsampled(hw):
    from memix.errors import FrameSizeError

    for size in (224, 512):
        with pytest.raises(FrameSizeError, match=f"a {hw[1]}x{hw[0]} \\(WxH\\) frame is too small"):
            preprocess(np.zeros((*hw, 3), np.uint8), size=size)
    preprocess(np.zeros((16, 16, 3), np.uint8), size=512)  # one patch is the minimum


@pytest.mark.parametrize("hw", [(10, 4000), (4000, 10), (20, 4000), (4000, 20)])
def test_extreme_aspect_ratios_are_a_clear_error(hw):
    """4000x20 used to end in a traceback deep in the crop; 4000x10 is below one patch."""
    from memix.errors import FrameSizeError

    match = "too small" if min(hw) < 16 else "aspect ratio must stay within 512:16"
    with pytest.raises(FrameSizeError, match=match):
        preprocess(np.zeros((*hw, 3), np.uint8), size=512)
