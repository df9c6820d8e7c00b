"""The paper's evaluation (§5): the NMG error scaled by the mean ground-truth inverse depth, and
on depth ground truth the Eigen/KITTI errors after median scaling.

Every metric is computed per sample over its valid pixels and then averaged over the batch
(`reduction="none"` keeps the per-sample values).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .loss import PAPER_SPACINGS, nmg_loss

DELTA_BASE = 1.25  # δ < 1.25, 1.25², 1.25³ (Eigen et al.)
DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")


def _reduce(values: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction not in ("none", "mean"):
        raise ValueError(f"reduction must be 'none' or 'mean', not {reduction!r}")
    return values if reduction == "none" else values.mean()


def nmg_error(
    pred: torch.Tensor, gt_inverse_depth: torch.Tensor, valid: torch.Tensor,
    spacings: Sequence[int] = PAPER_SPACINGS, reduction: str = "mean",
) -> torch.Tensor:
    """The NMG loss of `pred` against ground-truth inverse depth, divided by that sample's mean
    ground-truth inverse depth over valid pixels: the paper's metric, which does not favour
    samples with large inverse depths. Tensors are (N, 1, H, W)."""
    valid = valid.bool()
    per_sample = nmg_loss(pred, gt_inverse_depth, valid, spacings, reduction="none")
    total = torch.where(valid, gt_inverse_depth, 0.0).flatten(1).sum(dim=1)
    mean_gt = total / valid.flatten(1).sum(dim=1).clamp_min(1)
    return _reduce(per_sample / mean_gt, reduction)


def _sample_depth_errors(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """The seven errors of one sample's valid pixels (1-D tensors of positive depths)."""
    ratio = torch.maximum(pred / gt, gt / pred)
    squared = (pred - gt) ** 2
    return torch.stack([
        ((pred - gt).abs() / gt).mean(),
        (squared / gt).mean(),
        squared.mean().sqrt(),
        ((pred.log() - gt.log()) ** 2).mean().sqrt(),
        *[(ratio < DELTA_BASE**power).to(pred.dtype).mean() for power in (1, 2, 3)],
    ])


def depth_metrics(
    pred_depth: torch.Tensor, gt_depth: torch.Tensor, valid: torch.Tensor | None = None,
    median_scaling: bool = True, reduction: str = "mean",
) -> dict[str, torch.Tensor]:
    """abs rel, sq rel, RMSE, RMSE log and δ < 1.25^k (k = 1, 2, 3) of predicted against
    ground-truth depth, (N, 1, H, W) or (N, H, W). Pixels count where `valid` and the ground
    truth is positive and finite. With `median_scaling` each prediction is first multiplied by
    median(gt) / median(pred) over those pixels, as for a method without metric scale."""
    usable = (gt_depth > 0) & torch.isfinite(gt_depth)
    if valid is not None:
        usable &= valid.bool()
    rows = []
    for pred, gt, mask in zip(pred_depth, gt_depth, usable, strict=True):
        pred, gt = pred[mask], gt[mask]
        if median_scaling:  # quantile, as np.median: torch.median takes the lower middle value
            pred = pred * (gt.quantile(0.5) / pred.quantile(0.5))
        rows.append(_sample_depth_errors(pred, gt))
    table = torch.stack(rows)
    return {name: _reduce(table[:, i], reduction) for i, name in enumerate(DEPTH_METRICS)}
