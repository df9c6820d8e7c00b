"""The paper's NMG loss (§3.2, Eq. 3-4) and evaluation metrics (§5), on Middlebury's real
ground-truth disparity and on values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from wsvdcurate.sample import Pair
from wsvdcurate.train import depth_metrics, nmg_error, nmg_loss


@pytest.fixture(scope="module")
def middlebury() -> tuple[torch.Tensor, torch.Tensor]:
    """The Middlebury motorcycle ground-truth disparity (a real inverse-depth map up to scale)
    as (1, 1, H, W), and where it is known."""
    disparity = Pair.middlebury().disparity
    valid = np.isfinite(disparity)
    values = torch.from_numpy(np.where(valid, disparity, 0.0).astype(np.float32))
    return values[None, None], torch.from_numpy(valid)[None, None]


def test_zero_for_any_positive_scale_and_shift_of_the_prediction(middlebury):
    truth, valid = middlebury
    pred = truth / 40.0 + 0.01  # an inverse depth that the disparity is an affine map of
    batch = torch.cat([pred, pred, pred])
    disparity = torch.cat([3.0 * pred - 25.0, 0.5 * pred + 4.0, 120.0 * pred])  # d_min < 0 too
    losses = nmg_loss(batch, disparity, valid.expand_as(batch), reduction="none")
    assert losses.shape == (3,)
    # A constant prediction's loss is the disparity's mean absolute gradient: the scale to beat.
    constant = nmg_loss(torch.zeros_like(batch), disparity, valid.expand_as(batch),
                        reduction="none")
    assert torch.all(constant > 0.01) and torch.all(losses < 1e-5 * constant)


def test_positive_for_a_flipped_or_a_different_map_and_finite_gradient(middlebury):
    truth, valid = middlebury
    pred = (truth / 40.0 + 0.01).requires_grad_()
    wrong = torch.cat([-2.0 * pred + 5.0, pred.flip(-1), pred.roll(37, dims=-2)])
    disparity = torch.cat([pred, pred, pred]).detach()
    losses = nmg_loss(wrong, disparity, valid.expand_as(wrong), reduction="none")
    assert torch.all(losses > 0.05 * disparity.abs().mean())
    losses.mean().backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


def test_only_pairs_with_both_ends_valid_count(middlebury):
    truth, valid = middlebury
    pred = truth / 40.0 + 0.01
    disparity = 2.0 * pred + 1.0
    garbage = torch.where(valid, disparity, torch.tensor(float("inf")))
    assert nmg_loss(pred, garbage, valid) < 1e-5
    # The same disparity, wrong where it is marked invalid: no effect. Marked valid: an effect.
    noisy = torch.where(valid, disparity, torch.rand_like(disparity) * 100)
    assert nmg_loss(pred, noisy, valid) < 1e-5
    assert nmg_loss(pred, noisy, torch.ones_like(valid)) > 0.1


def test_a_case_worked_by_hand():
    # One row; spacing 1: ∇q = (1, 2), ∇d = (2, 0), s = (2 + 0) / (1 + 2) = 2/3,
    # L = |2/3 - 2| + |4/3 - 0| = 8/3 over 2 pairs: 4/3. Mean d is 4/3, so the error is 1.
    pred = torch.tensor([[[[0.0, 1.0, 3.0]]]])
    disparity = torch.tensor([[[[0.0, 2.0, 2.0]]]])
    valid = torch.ones_like(pred, dtype=torch.bool)
    assert nmg_loss(pred, disparity, valid, spacings=(1,)).item() == pytest.approx(4 / 3)
    assert nmg_error(pred, disparity, valid, spacings=(1,)).item() == pytest.approx(1.0)
    # Spacing 2 alone: one pair each, ∇q = 3, ∇d = 2, s = 2/3: a perfect fit.
    assert nmg_loss(pred, disparity, valid, spacings=(2,)).item() == pytest.approx(0.0)


def test_matches_the_equation_summed_pair_by_pair():
    """Eq. 3-4 written out with loops over every pixel pair, at the paper's spacings, against
    the batched loss on a real image with a ragged valid mask."""
    from skimage.data import camera

    image = camera()[100:180:2, 60:250:2].astype(np.float64) / 255  # 40 x 95
    rng = np.random.default_rng(0)
    q, d = image, np.sqrt(image) * 7 - 2 + rng.normal(0, 0.05, image.shape)
    valid = rng.random(image.shape) > 0.2
    pairs = [((y, x), (y, x + k)) for k in (2, 8, 32, 64) for y in range(40) for x in range(95 - k)]
    pairs += [((y, x), (y + k, x)) for k in (2, 8, 32) for y in range(40 - k) for x in range(95)]
    pairs = [(a, b) for a, b in pairs if valid[a] and valid[b]]
    s = sum(abs(d[b] - d[a]) for a, b in pairs) / sum(abs(q[b] - q[a]) for a, b in pairs)
    expected = sum(abs(s * (q[b] - q[a]) - (d[b] - d[a])) for a, b in pairs) / len(pairs)
    as_tensor = [torch.from_numpy(a)[None, None] for a in (q, d, valid)]
    assert nmg_loss(*as_tensor).item() == pytest.approx(expected, rel=1e-9)


def test_depth_metrics_after_median_scaling_by_hand():
    # gt 1, 2, 3, 4 (median 2.5); pred 10, 20, 30, 70 (median 25) scales by 0.1 to 1, 2, 3, 7.
    # Errors |p - g| = 0, 0, 0, 3: abs rel 3/4/4, sq rel 9/4/4, RMSE sqrt(9/4), RMSE log
    # sqrt(log(7/4)^2 / 4); ratio 1.75: under 1.25^3 = 1.953 only. The fifth pixel is invalid.
    gt = torch.tensor([[[[1.0, 2.0, 3.0, 4.0, 5.0]]]])
    pred = torch.tensor([[[[10.0, 20.0, 30.0, 70.0, -1.0]]]])
    valid = torch.tensor([[[[True, True, True, True, False]]]])
    found = {k: v.item() for k, v in depth_metrics(pred, gt, valid).items()}
    assert found == pytest.approx({
        "abs_rel": 0.1875, "sq_rel": 0.5625, "rmse": 1.5, "rmse_log": math.log(1.75) / 2,
        "delta1": 0.75, "delta2": 0.75, "delta3": 1.0,
    })
    unscaled = depth_metrics(pred, gt, valid, median_scaling=False)
    assert unscaled["abs_rel"].item() == pytest.approx((9 + 9 + 9 + 16.5) / 4)


def test_depth_metrics_average_per_sample():
    gt = torch.tensor([[[1.0, 2.0]], [[1.0, 1.0]]])
    pred = torch.tensor([[[1.0, 2.0]], [[1.0, 3.0]]])  # exact; then median 2 → 0.5, 1.5
    per_sample = depth_metrics(pred, gt, reduction="none")
    assert per_sample["abs_rel"].tolist() == pytest.approx([0.0, 0.5])
    assert per_sample["delta1"].tolist() == pytest.approx([1.0, 0.0])
    assert depth_metrics(pred, gt)["abs_rel"].item() == pytest.approx(0.25)
