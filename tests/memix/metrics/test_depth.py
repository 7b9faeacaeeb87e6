"""Video-depth metrics and alignment modes on hand-computed and synthetic cases."""

from __future__ import annotations

import numpy as np
import pytest

from memix.metrics.depth import (
    DepthMetrics,
    aggregate,
    align_depth,
    depth_metrics,
    evaluate_depth,
    fit_l1_scale,
    fit_l1_scale_shift,
    lower_median,
)


def test_metric_mode_hand_computed() -> None:
    gt = np.array([1.0, 2.0, 4.0])
    pred = gt + 1.0
    m = evaluate_depth(pred, gt, "metric")
    assert m.abs_rel == pytest.approx((1 + 0.5 + 0.25) / 3)
    assert m.sq_rel == pytest.approx((1 + 0.5 + 0.25) / 3)
    assert m.rmse == pytest.approx(1.0)
    assert m.log_rmse == pytest.approx(np.sqrt(np.mean(np.log([2.0, 1.5, 1.25]) ** 2)))
    # ratios 2, 1.5, 1.25: none < 1.25 (strict), two < 1.5625, two < 1.953125
    assert (m.delta_1, m.delta_2, m.delta_3) == (0.0, pytest.approx(2 / 3), pytest.approx(2 / 3))
    m2 = evaluate_depth(np.array([1.9, 3.0, 5.0]), gt, "metric")  # ratios 1.9, 1.5, 1.25
    assert m2.delta_3 == 1.0
    assert m.valid_pixels == 3 and m.scale == 1.0 and m.shift == 0.0


def test_median_and_scale_modes_recover_exact_scale() -> None:
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 20.0, size=(4, 8, 8))
    for mode in ("median", "scale"):
        m = evaluate_depth(gt / 3.5, gt, mode)
        assert m.scale == pytest.approx(3.5, rel=1e-12), mode
        assert m.abs_rel == pytest.approx(0.0, abs=1e-12)
        assert m.delta_1 == 1.0


def test_median_scale_hand_computed() -> None:
    gt = np.array([1.0, 2.0, 3.0, 10.0, 20.0])
    pred = np.array([1.0, 1.0, 1.0, 2.0, 4.0])
    assert align_depth(pred, gt, "median") == (3.0, 0.0)


def test_l1_scale_is_robust_to_outliers() -> None:
    # L1 optimum of Σ|s − g_i| over g = (2, 2, 2, 10) is the median, 2; least squares would give 4.
    s = fit_l1_scale(np.ones(4), np.array([2.0, 2.0, 2.0, 10.0]))
    assert s == pytest.approx(2.0, abs=1e-4)
    # clamp at 1e-3
    assert fit_l1_scale(np.full(3, 1e6), np.full(3, 1.0)) == pytest.approx(1e-3)


def test_scale_and_shift_matches_torch_adam_step_for_step() -> None:
    """The official ``absolute_value_scaling2`` as called by ``depth_evaluation``: initial scale
    ``torch.median(gt) / torch.median(pred)`` (torch's lower median: 2000 values, an even count),
    then Adam, stepping before the convergence test."""
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    gt = rng.uniform(1.0, 10.0, size=2000)
    pred = 0.5 * gt + 0.3 + rng.normal(0, 0.05, size=gt.shape)
    s_ours, t_ours = fit_l1_scale_shift(pred, gt, max_iters=300)

    p_t = torch.from_numpy(pred)
    g_t = torch.from_numpy(gt)
    s = torch.tensor(
        [(torch.median(g_t) / torch.median(p_t)).item()], dtype=torch.float64, requires_grad=True
    )
    t = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([s, t], lr=1e-4)
    prev = None
    for _ in range(300):
        opt.zero_grad()
        loss = torch.sum(torch.abs(s * p_t + t - g_t))
        loss.backward()
        opt.step()
        if prev is not None and abs(prev - loss.item()) < 1e-6:
            break
        prev = loss.item()
    assert s_ours == pytest.approx(s.item(), abs=1e-12)
    assert t_ours == pytest.approx(t.item(), abs=1e-12)
    # and it improves the L1 loss over its median initialisation
    s0 = lower_median(gt) / lower_median(pred)
    assert np.abs(s_ours * pred + t_ours - gt).sum() < np.abs(s0 * pred - gt).sum()


def test_caps_mask_and_post_clip() -> None:
    gt = np.array([[0.0, 5.0, 80.0, -1.0, 10.0]])
    pred = np.array([[3.0, 5.0, 1.0, 2.0, 100.0]])
    m = evaluate_depth(pred, gt, "metric", max_depth=70.0)
    assert m.valid_pixels == 2  # gt 0, −1 and ≥ 70 are excluded
    assert m.abs_rel == pytest.approx((0.0 + 9.0) / 2)
    clipped = evaluate_depth(pred, gt, "metric", max_depth=70.0, post_clip_max=70.0)
    assert clipped.abs_rel == pytest.approx((0.0 + 6.0) / 2)
    no_cap = evaluate_depth(pred, gt, "metric")
    assert no_cap.valid_pixels == 3
    with pytest.raises(ValueError, match="no valid"):
        evaluate_depth(pred, np.zeros_like(gt), "metric")
    with pytest.raises(ValueError, match="shape"):
        evaluate_depth(pred[:, :3], gt, "metric")
    with pytest.raises(ValueError, match="valid: metric, median, scale, scale&shift"):
        evaluate_depth(pred, gt, "affine")  # type: ignore[arg-type]


def test_alignment_is_per_sequence() -> None:
    # Two frames with different scales: a single per-sequence scale cannot fit both.
    gt = np.ones((2, 2, 2))
    pred = np.stack([np.full((2, 2), 0.5), np.full((2, 2), 1.0)])
    m = evaluate_depth(pred, gt, "median")
    assert m.scale == pytest.approx(1 / 0.75)
    assert m.abs_rel > 0.3


def test_aggregate_weights_by_valid_pixels() -> None:
    a = depth_metrics(np.array([2.0]), np.array([1.0]))  # abs_rel 1, one pixel
    b = depth_metrics(np.array([1.0, 1.0, 1.0]), np.ones(3))  # abs_rel 0, three pixels
    agg = aggregate([a, b])
    assert isinstance(agg, DepthMetrics)
    assert agg.abs_rel == pytest.approx(0.25)
    assert agg.delta_1 == pytest.approx(0.75)
    assert agg.valid_pixels == 4


def test_an_all_non_finite_prediction_is_named_as_such() -> None:
    gt = np.ones((2, 3, 3))
    with pytest.raises(ValueError) as exc:
        evaluate_depth(np.full((2, 3, 3), np.nan), gt)
    assert str(exc.value) == (
        "evaluate_depth: the prediction is NaN or inf at all 18 valid GT pixels"
    )


def test_scale_and_shift_starts_from_torch_lower_medians() -> None:
    # Even count: torch.median (official init) takes the lower middle value, np.median averages.
    pred = np.array([1.0, 2.0, 3.0, 4.0])
    gt = np.array([2.0, 3.0, 10.0, 20.0])
    assert (lower_median(pred), lower_median(gt)) == (2.0, 3.0)
    assert lower_median(np.array([5.0, 1.0, 3.0])) == 3.0
    assert fit_l1_scale_shift(pred, gt, max_iters=0) == (1.5, 0.0)  # np.median would give 2.6
    torch = pytest.importorskip("torch")
    assert lower_median(gt) == torch.median(torch.from_numpy(gt)).item()


@pytest.mark.parametrize(
    ("mode", "fragment"),
    [
        ("scale", "evaluate_depth: no 'scale' alignment: fit_l1_scale: the prediction's mean"),
        ("median", "evaluate_depth: no 'median' alignment: the prediction's median over the 18"),
        ("scale&shift", "evaluate_depth: no 'scale&shift' alignment: fit_l1_scale_shift: the"),
    ],
)
def test_an_all_zero_prediction_cannot_be_aligned_and_says_so(mode, fragment) -> None:
    gt = np.full((2, 3, 3), 5.0)
    with pytest.raises(ValueError) as exc:  # it used to return NaN metrics and a NaN/inf scale
        evaluate_depth(np.zeros_like(gt), gt, mode)
    assert str(exc.value).startswith(fragment)
    with pytest.raises(ValueError, match="align_depth: no 'scale' alignment"):
        align_depth(np.zeros_like(gt), gt, "scale")
    m = evaluate_depth(np.zeros_like(gt), gt, "metric")  # no fit: a well-defined Abs Rel of 1
    assert m.abs_rel == 1.0 and m.delta_1 == 0.0


def test_a_partly_non_finite_prediction_is_refused_not_scored_on_the_rest() -> None:
    gt = np.full((2, 3, 3), 5.0)
    pred = gt.copy()
    pred[1, 2, 0] = np.nan
    pred[1, 2, 2] = np.inf
    with pytest.raises(ValueError) as exc:  # it used to score the 16 finite pixels: Abs Rel 0
        evaluate_depth(pred, gt, "metric")
    assert str(exc.value) == (
        "evaluate_depth: the prediction is NaN or inf at 2 of the 18 valid GT pixels (the first "
        "at index (1, 2, 0)); scoring only the others would hide the failure"
    )
    gt[1, 2] = 0.0  # at invalid GT pixels the prediction is not looked at
    assert evaluate_depth(pred, gt, "metric").valid_pixels == 15
    with pytest.raises(ValueError, match=r"^align_depth: the prediction is NaN or inf at all 18"):
        align_depth(np.full((2, 3, 3), np.nan), np.ones((2, 3, 3)))


def test_infinite_ground_truth_is_invalid() -> None:
    gt = np.array([1.0, np.inf, 2.0])
    m = evaluate_depth(np.array([1.0, 7.0, 2.0]), gt, "metric")
    assert m.valid_pixels == 2 and m.abs_rel == 0.0


def test_depth_metrics_and_aggregate_refuse_what_would_give_nan() -> None:
    with pytest.raises(ValueError, match="gt must be > 0 at every pixel; 1 are not"):
        depth_metrics(np.ones(3), np.array([1.0, 0.0, 2.0]))
    with pytest.raises(ValueError, match="finite"):
        depth_metrics(np.array([1.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match="same size"):
        depth_metrics(np.ones(3), np.ones(2))
    with pytest.raises(ValueError, match="non-empty"):
        depth_metrics(np.ones(0), np.ones(0))
    empty = DepthMetrics(0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, valid_pixels=0)
    with pytest.raises(ValueError, match="no valid pixels"):
        aggregate([empty])
