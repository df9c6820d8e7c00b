"""The paper's normalized multi-scale gradient (NMG) loss (§3.2, Eq. 3-4).

Disparity from a 3D video is inverse depth up to an unknown scale and an unknown shift (d_min), so
the loss compares gradients, which the shift cancels out of, after scaling the prediction's
gradients to the disparity's:

    L = sum_k sum_i |s ∇x^k q_i - ∇x^k d_i| + |s ∇y^k q_i - ∇y^k d_i|
    s = (sum_k sum_i |∇x^k d_i| + |∇y^k d_i|) / (sum_k sum_i |∇x^k q_i| + |∇y^k q_i|)

with ∇^k the difference between pixels k apart (k in 2, 8, 32, 64) and q the predicted inverse
depth. Only pixel pairs whose two ends are valid (passed the left-right check) take part, in the
sums of s too. s is estimated per sample, and gradients flow through it as through the rest.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch

PAPER_SPACINGS = (2, 8, 32, 64)  # the paper's k, px
_TINY = 1e-12  # keeps s finite for a constant prediction (no gradient at all)


def gradient_pairs(
    image: torch.Tensor, valid: torch.Tensor, spacings: Sequence[int] = PAPER_SPACINGS,
) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """For each spacing k, in x then in y: the differences image(p + k) - image(p) and whether
    both p and p + k are valid. Tensors are (N, 1, H, W); a spacing past the image is skipped."""
    for k in spacings:
        if k < image.shape[-1]:
            yield (image[..., :, k:] - image[..., :, :-k]), valid[..., :, k:] & valid[..., :, :-k]
        if k < image.shape[-2]:
            yield (image[..., k:, :] - image[..., :-k, :]), valid[..., k:, :] & valid[..., :-k, :]


def _per_sample_sum(values: torch.Tensor) -> torch.Tensor:
    return values.flatten(1).sum(dim=1)


def _masked_sum(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample sum over the mask (an invalid pixel's value, even inf, takes no part)."""
    return _per_sample_sum(torch.where(mask, values, values.new_zeros(())))


def nmg_loss(
    pred: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor,
    spacings: Sequence[int] = PAPER_SPACINGS, reduction: str = "mean",
) -> torch.Tensor:
    """The NMG loss of predicted inverse depth `pred` against `disparity`, both (N, 1, H, W),
    over the pixel pairs whose ends are both `valid` (bool, same shape).

    Each sample's value is the paper's sum divided by its number of valid pairs (over all
    spacings and both directions), so that images of any size and validity weigh alike; it is
    zero exactly when disparity = a * pred + b with a > 0 on the valid pixels. `reduction`:
    "none" gives the (N,) per-sample values, "mean" their mean.
    """
    if reduction not in ("none", "mean"):
        raise ValueError(f"reduction must be 'none' or 'mean', not {reduction!r}")
    if pred.shape != disparity.shape or pred.shape != valid.shape or pred.dim() != 4:
        raise ValueError("pred, disparity and valid must all be (N, 1, H, W); got "
                         f"{tuple(pred.shape)}, {tuple(disparity.shape)}, {tuple(valid.shape)}")
    valid = valid.bool()
    pairs = list(zip(gradient_pairs(pred, valid, spacings),
                     gradient_pairs(disparity, valid, spacings), strict=True))
    zero = pred.new_zeros(pred.shape[0])
    pred_total, disp_total, count = zero, zero, zero
    for (grad_pred, both), (grad_disp, _) in pairs:
        pred_total = pred_total + _masked_sum(grad_pred.abs(), both)
        disp_total = disp_total + _masked_sum(grad_disp.abs(), both)
        count = count + _per_sample_sum(both.to(pred.dtype))
    scale = (disp_total / pred_total.clamp_min(_TINY)).view(-1, 1, 1, 1)
    loss = zero
    for (grad_pred, both), (grad_disp, _) in pairs:
        loss = loss + _masked_sum((scale * grad_pred - grad_disp).abs(), both)
    per_sample = loss / count.clamp_min(1.0)
    return per_sample if reduction == "none" else per_sample.mean()
