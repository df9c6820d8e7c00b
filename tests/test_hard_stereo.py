"""Disparity on hard real stereo, against ground truth: large and signed disparities (KITTI 2015,
Middlebury 2014, FlyingThings3D from `stereo_gt/`), vertical misalignment, and the default
against DIS on the same frames.

Each clip pans one window over both views by the same offset, so the ground truth holds on
every frame; shifting the right window makes disparities signed (a convergence plane inside the
scene). Frames go through H.264 as full SBS at 640 px a view and are decoded back.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fixtures import VIEW, stereo_gt_pair

from wsvdcurate.flow import create_backend
from wsvdcurate.recipe import Recipe
from wsvdcurate.sample import Pair, ViewFrame, encode, render_views, side_by_side
from wsvdcurate.stages.stereo_checks import (
    compute_disparity,
    stereo_metrics,
    stereo_reasons,
    texture_strength,
)
from wsvdcurate.video import decode_frames

FRAMES = (2, 7)  # the frames scored of each clip


def _clip(tmp_path, pair: Pair, offset: float, window: float) -> tuple[list[ViewFrame], list]:
    views = list(render_views(pair, VIEW, 9, window=window, offset_px=offset))
    path = encode(tmp_path / "clip.mp4", [side_by_side(v.left, v.right, half=False)
                                          for v in views])
    decoded = [rgb for _, rgb in decode_frames(path, (2 * VIEW[0], VIEW[1]))]
    return views, decoded


def _visible(pair_visible: np.ndarray, pair: Pair, offset: float, window: float) -> list:
    mask = pair_visible.astype(np.float32)
    return [v.left > 0.5 for v in render_views(Pair(mask, mask, pair.disparity), VIEW, 9,
                                               window=window, offset_px=offset)]


def _score(name, tmp_path, offset, window, backend):
    pair, visible = stereo_gt_pair(name)
    views, decoded = _clip(tmp_path, pair, offset, window)
    masks = _visible(visible, pair, offset, window) if visible is not None else None
    cfg = Recipe().stereo_checks
    found = []
    for i in FRAMES:
        left, right = decoded[i][:, : VIEW[0]], decoded[i][:, VIEW[0]:]
        disp = compute_disparity(left, right, backend, cfg.lr_tolerance_px)
        truth = views[i].disparity
        known = np.isfinite(truth)
        scored = known & disp.valid
        metrics = stereo_metrics(disp, cfg, texture_strength(left))
        found.append({
            "error": float(np.abs(disp.disparity - truth)[scored].mean()),
            "coverage": float(scored.sum() / known.sum()),
            "lr": metrics["lr_fraction"],
            "visible": float(masks[i].mean()) if masks is not None else None,
            "reasons": [r.code for r in stereo_reasons(metrics, cfg)],
            "range": (float(np.nanmin(truth)), float(np.nanmax(truth))),
        })
    return found


# (pair, right-window offset in source px, window as a fraction of the image)
# ranges at 640 px: Middlebury 10..64 and (zoomed, shifted) -88..0, -> signed, 15 % of the width;
# KITTI 3..40 and -15..22; FlyingThings 1..102 and -38..63.
CASES = [("middlebury", 0.0, 0.85), ("middlebury", 60.0, 0.5), ("middlebury", -20.0, 0.7),
         ("kitti", 0.0, 0.85), ("kitti", 30.0, 0.85),
         ("flyingthings", 0.0, 0.85), ("flyingthings", 50.0, 0.85)]


@pytest.mark.parametrize(("name", "offset", "window"), CASES)
def test_large_and_signed_disparities_are_accepted_and_right(shared, tmp_path, name, offset,
                                                             window):
    """The default backend at the paper's thresholds: the shot passes every stereo check, and
    over the ground-truth pixels marked valid the mean error is at most 2 px, with at least 65 %
    of them marked valid and the left-right fraction within 0.15 of the visible fraction."""
    backend = create_backend(Recipe().flow.backend)
    for frame in _score(name, tmp_path, offset, window, backend):
        assert frame["coverage"] >= 0.65, frame
        assert frame["error"] <= 2.0, frame
        assert frame["reasons"] == [], frame
        if frame["visible"] is not None:
            assert abs(frame["lr"] - frame["visible"]) <= 0.15, frame


@pytest.mark.parametrize("name", ["middlebury", "kitti", "flyingthings"])
def test_default_is_no_worse_than_dis(shared, tmp_path, name):
    """Against DIS medium on the same decoded frames: no more error, no less coverage (within
    0.1 px and 2 points), where DIS was the default before."""
    ours = _score(name, tmp_path, 0.0, 0.85, create_backend(Recipe().flow.backend))
    dis = _score(name, tmp_path, 0.0, 0.85, create_backend("dis", preset="medium"))
    for a, b in zip(ours, dis, strict=True):
        assert a["coverage"] >= b["coverage"] - 0.02, (a, b)
        if name != "flyingthings":  # DIS's 31 % there are its easy pixels only
            assert a["error"] <= b["error"] + 0.1, (a, b)


@pytest.mark.parametrize(("name", "offset", "window", "shift_px"), [
    *[(name, 0.0, 0.85, shift) for name in ("middlebury", "kitti") for shift in (1.5, 2.5, 3.0)],
    # zoomed 1.7x (soft): 1.5 px reads 9.7 % of pixels over 1 px, just under the limit
    ("middlebury", 60.0, 0.5, 2.0), ("middlebury", 60.0, 0.5, 3.0),
])
def test_vertical_check_measures_misalignment(shared, name, offset, window, shift_px):
    """A rectified pair passes the vertical check whatever its disparities; the same pair with
    its right view 1.5-3 px lower fails it."""
    pair, _ = stereo_gt_pair(name)
    view = list(render_views(pair, VIEW, 2, window=window, offset_px=offset))[1]
    lowered = cv2.warpAffine(view.right, np.float32([[1, 0, 0], [0, 1, shift_px]]), VIEW,
                             borderMode=cv2.BORDER_REFLECT)
    cfg = Recipe().stereo_checks
    backend = create_backend(Recipe().flow.backend)
    aligned = stereo_metrics(compute_disparity(view.left, view.right, backend, 1.0), cfg,
                             texture_strength(view.left))
    shifted = stereo_metrics(compute_disparity(view.left, lowered, backend, 1.0), cfg,
                             texture_strength(view.left))
    assert aligned["vertical_fraction"] <= cfg.max_vertical_fraction, aligned
    assert shifted["vertical_fraction"] > cfg.max_vertical_fraction, shifted
