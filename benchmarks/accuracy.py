"""Disparity against the Middlebury ground truth after an H.264 round trip: the backends the
recipe offers and OpenCV's SGBM, at three convergence offsets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from wsvdcurate.flow import create_backend
from wsvdcurate.sample import Pair, encode, render_views, side_by_side
from wsvdcurate.stages.stereo_checks import compute_disparity
from wsvdcurate.video import decode_frames, split_views

from .clips import FPS
from .common import Scale, table

SGBM_MIN, SGBM_NUM = -48, 144  # one fixed search range for every offset: d in [-48, 96)
OFFSETS_PX = (0.0, 30.0, -20.0)  # convergence shifts of the right view


def sgbm_matcher() -> cv2.StereoSGBM:
    block = 5
    return cv2.StereoSGBM.create(
        minDisparity=SGBM_MIN, numDisparities=SGBM_NUM, blockSize=block,
        P1=8 * 3 * block**2, P2=32 * 3 * block**2, disp12MaxDiff=-1, uniquenessRatio=10,
        speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def sgbm_disparity(left: np.ndarray, right: np.ndarray,
                   tolerance_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """SGBM disparity (d = x_left - x_right) and validity: SGBM's own plus a left-right check.

    The right view's disparity is SGBM on the mirrored pair (mirrored right as the left image):
    the same sign and range, so the same matcher serves both.
    """
    matcher = sgbm_matcher()
    gl, gr = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (left, right))
    d_left = matcher.compute(gl, gr).astype(np.float32) / 16
    d_right = matcher.compute(gr[:, ::-1].copy(), gl[:, ::-1].copy())[:, ::-1]
    d_right = d_right.astype(np.float32) / 16
    own = (d_left > SGBM_MIN - 1) & np.isfinite(d_left)
    xs = np.arange(left.shape[1])[None, :] - np.round(d_left).astype(int)
    inside = (xs >= 0) & (xs < left.shape[1])
    back = np.take_along_axis(d_right, np.clip(xs, 0, left.shape[1] - 1), axis=1)
    consistent = inside & (back > SGBM_MIN - 1) & (np.abs(d_left - back) <= tolerance_px)
    return d_left, own & consistent


def score(d: np.ndarray, valid: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """Mean |d - gt| and >2 px fraction over GT-valid pixels marked valid; their coverage."""
    known = np.isfinite(gt)
    both = known & valid
    if not both.any():
        return float("nan"), 0.0, float("nan")
    err = np.abs(d[both] - gt[both])
    return float(err.mean()), float(both.sum() / known.sum()), float((err > 2).mean())


def accuracy_pair(out: Path, offset: float, frames: int) -> list[tuple[str, tuple]]:
    """Render, encode (full SBS, 640x360 per view), decode back; score both methods per frame."""
    views = list(render_views(Pair.middlebury(), (640, 360), frames, offset_px=offset))
    path = out / "clips" / f"accuracy_offset_{offset:+g}.mp4"
    encode(path, (side_by_side(v.left, v.right, half=False) for v in views), fps=FPS)
    backends = {
        "sgbm (SGBM 0.625x, cross-checked, filled, edges) + LR check": create_backend("sgbm"),
        "DIS medium + LR check (the default before)": create_backend("dis", preset="medium"),
        "DIS fast + LR check (cheaper)": create_backend("dis", preset="fast"),
    }
    results: list[tuple[str, tuple]] = []
    for (_, rgb), view in zip(decode_frames(path, (1280, 360)), views, strict=True):
        left, right = split_views(rgb, "sbs")
        for name, backend in backends.items():
            disp = compute_disparity(left, right, backend, 1.0)
            results.append((name, score(disp.disparity, disp.valid, view.disparity)))
        results.append(("OpenCV SGBM 3-way + LR check",
                        score(*sgbm_disparity(left, right), view.disparity)))
    return results


def bench_accuracy(out: Path, scale: Scale) -> None:
    rows = []
    for offset in OFFSETS_PX:
        results = accuracy_pair(out, offset, scale.accuracy_frames)
        gt = next(render_views(Pair.middlebury(), (640, 360), 1, offset_px=offset)).disparity
        for method in dict.fromkeys(name for name, _ in results):
            values = np.array([r for name, r in results if name == method])
            mean_err, coverage, bad = np.nanmean(values, axis=0)
            rows.append((f"{offset:+g}", f"{np.nanmin(gt):.0f}..{np.nanmax(gt):.0f}", method,
                         mean_err, f"{coverage:.1%}", f"{bad:.1%}"))
    table(f"accuracy vs Middlebury ground truth ({scale.accuracy_frames} frames per offset, "
          "640x360 per view, full SBS H.264 round trip)",
          ["offset px", "GT d range", "method", "mean |d-gt| px", "GT px marked valid",
           "valid >2 px off"], rows)
    print(f"SGBM: fixed range [{SGBM_MIN}, {SGBM_MIN + SGBM_NUM}) for all offsets, block 5; "
          "valid = its own valid disparities and |d_L - d_R| <= 1 px. DIS: LR tolerance 1 px.")
