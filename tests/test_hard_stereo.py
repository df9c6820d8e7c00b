"""Disparity on hard real stereo, against ground truth: large and signed disparities (KITTI 2015,
Middlebury 2014, FlyingThings3D from `stereo_gt/`), vertical misalignment, and the default
against DIS on the same frames.

Each clip pans one window over both views by the same offset, so the ground truth holds on
every frame; shifting the right window makes disparities signed (a convergence plane inside the
scene). Frames go through H.264 as full SBS at 640 px a view and are decoded back.
"""

from __future__ import annotations

from pathlib import Path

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
VALID_MODES = ("checked", "consistent", "matched")  # recipe [frames] valid, each scored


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


def _visible_fraction(visible: np.ndarray, truth: np.ndarray) -> float:
    """The fraction of the left view's pixels the right view sees, among those whose true match
    lies inside it: on the footing of the left-right fraction, which leaves out the pixels whose
    match falls outside the other view (a window cut from the image makes a strip of them that
    the full image's mask calls visible)."""
    match_x = np.arange(truth.shape[1])[None, :] - truth
    in_view = (match_x >= 0) & (match_x <= truth.shape[1] - 1)
    return float((visible & in_view).sum() / in_view.sum())


def occluded_from_truth(truth: np.ndarray) -> np.ndarray:
    """The left pixels the right view cannot see, from the left's truth alone (NaN: unknown): x
    is hidden where a pixel right of it lands at or left of its match, x' - d(x') < x - d(x)
    (half a pixel of slack). For a set that ships no occlusion map (KITTI 2015); its sparse
    truth finds only the occlusions between known pixels."""
    w = truth.shape[1]
    match_x = np.where(np.isfinite(truth), np.arange(w, dtype=np.float32)[None, :] - truth,
                       np.inf)
    nearest = np.minimum.accumulate(match_x[:, ::-1], axis=1)[:, ::-1]  # min over x' >= x
    after = np.full_like(match_x, np.inf)
    after[:, :-1] = nearest[:, 1:]
    return np.isfinite(truth) & (after < match_x - 0.5)


def truth_scores(valid: np.ndarray, disparity: np.ndarray, truth: np.ndarray,
                 visible: np.ndarray) -> dict[str, float]:
    """A frame's valid mask and disparity against its truth (NaN: unknown) and the mask of the
    left pixels the right view sees: the mean error and the share more than 1 and 3 px off over
    the valid pixels of known truth, the share of the known pixels marked valid ("coverage"),
    the share of the truly visible ones (their match inside the other view) marked valid, and
    the share of the occluded ones (known, their match inside the view, not seen) marked
    valid; and, whatever the mask, the share of the truly visible pixels whose disparity is
    within 3 px ("within_3"): the most a mask over this disparity can cover with no pixel more
    than 3 px off."""
    known = np.isfinite(truth)
    match_x = np.arange(truth.shape[1])[None, :] - truth
    in_view = known & (match_x >= 0) & (match_x <= truth.shape[1] - 1)
    seen, hidden = in_view & visible, in_view & ~visible
    scored = known & valid
    off = np.abs(disparity - truth)
    error = off[scored]
    return {"within_3": float((seen & (off <= 3)).sum() / seen.sum()),
            "error": float(error.mean()), "wrong_1": float((error > 1).mean()),
            "wrong_3": float((error > 3).mean()), "coverage": float(scored.sum() / known.sum()),
            "visible_coverage": float((valid & seen).sum() / seen.sum()),
            "occluded_valid": float((valid & hidden).sum() / max(hidden.sum(), 1))}


def _score(name, tmp_path, offset, window, backend, as_in_a_shot=False, mode=None):
    """Each of FRAMES matched alone, scored against the truth (`truth_scores`) over the mask the
    EXR holds (recipe `[frames] valid`, or `mode`); `as_in_a_shot`: also matched as a shot's
    frame is, on the misalignment the backend measured on the clip's middle frame (and so over
    the span of disparities the frame covers: "shot_error", "shot_coverage")."""
    pair, visible = stereo_gt_pair(name)
    views, decoded = _clip(tmp_path, pair, offset, window)
    masks = _visible(visible, pair, offset, window) if visible is not None else None
    cfg, mode = Recipe().stereo_checks, mode or Recipe().frames.valid
    views_of = [(rgb[:, : VIEW[0]], rgb[:, VIEW[0]:]) for rgb in decoded]
    rig = (compute_disparity(*views_of[len(views_of) // 2], backend, cfg.lr_tolerance_px).rig
           if as_in_a_shot else None)
    found = []
    for i in FRAMES:
        left, right = views_of[i]
        disp = compute_disparity(left, right, backend, cfg.lr_tolerance_px)
        truth = views[i].disparity
        known = np.isfinite(truth)
        metrics = stereo_metrics(disp, cfg, texture_strength(left))
        if rig is not None:
            in_shot = compute_disparity(left, right, backend, cfg.lr_tolerance_px, rig)
            shot_scored = known & in_shot.supervision(mode)
            found.append({
                "shot_error": float(np.abs(in_shot.disparity - truth)[shot_scored].mean()),
                "shot_coverage": float(shot_scored.sum() / known.sum())})
        else:
            found.append({})
        seen = masks[i] if masks is not None else ~occluded_from_truth(truth)
        found[-1].update(truth_scores(disp.supervision(mode), disp.disparity, truth, seen))
        found[-1]["modes"] = {m: truth_scores(disp.supervision(m), disp.disparity, truth, seen)
                              for m in VALID_MODES}
        found[-1].update({
            "lr": metrics["lr_fraction"],
            "visible": _visible_fraction(masks[i], truth) if masks is not None else None,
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
    of them marked valid and the left-right fraction within 0.15 of the visible fraction.

    FlyingThings' box runs off the top and right of the view: with its top filled by the
    membrane alone, frame 7 read 0.71-0.72 against 0.88-0.89 visible; with the plane its outline
    implies, 0.80-0.82, and the error fell from 1.2-1.6 px to 0.9-1.0.

    Matched as a shot's frames are (over the span a quarter-size match of each finds, and a
    margin, on the middle frame's misalignment), the same frames come out as right: their mean
    error within 0.08 px of a full search's and their coverage within 0.01 (measured:
    -0.031..+0.039 px and -0.007..+0.003)."""
    backend = create_backend(Recipe().flow.backend)
    frames = _score(name, tmp_path, offset, window, backend, as_in_a_shot=True)
    for frame in frames:
        assert frame["coverage"] >= 0.65, frame
        assert frame["error"] <= 2.0, frame
        assert frame["reasons"] == [], frame
        if frame["visible"] is not None:
            assert abs(frame["lr"] - frame["visible"]) <= 0.15, frame
        assert frame["shot_error"] <= 2.0 and frame["shot_coverage"] >= 0.65, frame
    for measure, bound in (("error", 0.08), ("coverage", 0.01)):
        moved = np.mean([f[f"shot_{measure}"] - f[measure] for f in frames])
        assert abs(moved) <= bound, (measure, frames)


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


def _through_h264(path, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A still view pair as a few frames of full-SBS H.264, decoded back: the views a run sees."""
    h, w = left.shape[:2]
    clip = encode(path, [side_by_side(left, right, half=False)] * 3)
    _, decoded = next(iter(decode_frames(clip, (2 * w, h), 1)))
    return decoded[:, :w], decoded[:, w:]


def _slanted_wall(flat: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A scene that is one slanted plane, disparity 20 + 0.05 (x - 320) + 0.03 (y - 180) px at
    the right view's x: real texture (skimage's 'astronaut', greyed) everywhere but in `flat`,
    which is painted one flat grey. Returns the left and right views and the left's truth."""
    import skimage.data

    texture = cv2.resize(skimage.data.astronaut(), VIEW, interpolation=cv2.INTER_AREA)
    h, w = VIEW[1], VIEW[0]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    a, bx, by = 20.0, 0.05, 0.03
    plane = a + bx * (xs - 320) + by * (ys - 180)
    scene_x = np.linspace(-40, w + 120, 2 * w, dtype=np.float32)  # scene texture, wider
    scene = cv2.resize(texture, (2 * w, h), interpolation=cv2.INTER_LINEAR)
    scene[flat[0], :] = np.where(
        ((scene_x[None, :, None] >= flat[1].start) & (scene_x[None, :, None] < flat[1].stop)),
        128, scene[flat[0], :])

    def sample(x: np.ndarray) -> np.ndarray:
        column = np.interp(x, scene_x, np.arange(2 * w, dtype=np.float32)).astype(np.float32)
        return cv2.remap(scene, column, ys, cv2.INTER_LINEAR)

    left = sample(xs)
    right = sample(xs + plane)  # the right pixel at x sees the left's x + d(x)
    # the left pixel at x is the right's x_r with x_r + d(x_r) = x, so d_left = d(x_r)
    x_r = (xs - a + bx * 320 - by * (ys - 180)) / (1 + bx)
    truth = a + bx * (x_r - 320) + by * (ys - 180)
    return left, right, truth


@pytest.mark.parametrize(("flat", "scored", "bound"), [
    # 200 x 140 px inside the view: 0.08 px (0.38 with the membrane alone, 1.3 for the
    # cross-checked matches)
    ((slice(110, 250), slice(220, 420)), (slice(120, 240), slice(230, 410)), 0.2),
    # cut by the view's top-right corner, no outline on two sides: 0.25 px (1.6 with the
    # membrane alone, which flattens towards the open sides)
    ((slice(0, 190), slice(400, 900)), (slice(0, 180), slice(410, 640)), 0.5),
], ids=["inside", "cut-by-the-corner"])
def test_a_textureless_slanted_wall_comes_out_as_the_wall(tmp_path, flat, scored, bound):
    """A flat grey patch on a slanted plane, through H.264: the default backend's disparity
    there is the plane (95 % or more of it marked valid, mean error within `bound`), whether the
    patch's outline closes around it or the view cuts it off."""
    left, right, truth = _slanted_wall(flat)
    left, right = _through_h264(tmp_path / "wall.mp4", left, right)
    backend = create_backend(Recipe().flow.backend)
    disp = compute_disparity(left, right, backend, Recipe().stereo_checks.lr_tolerance_px)
    inside = np.zeros(truth.shape, bool)
    inside[scored] = True
    error = np.abs(disp.disparity - truth)[inside & disp.valid]
    assert disp.valid[inside].mean() >= 0.95, disp.valid[inside].mean()
    assert error.mean() <= bound, error.mean()


def _flat_square(disparity_of) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 200 x 120 grid with a flat 80 x 60 square in it; matches everywhere else, fully
    trusted, with the disparity `disparity_of(x, y)`. Returns the disparity, the support, a
    grey image and the square's mask."""
    ys, xs = np.mgrid[0:120, 0:200].astype(np.float32)
    square = (xs >= 60) & (xs < 140) & (ys >= 30) & (ys < 90)
    support = np.where(square, 0.0, 1.0).astype(np.float32)
    return (disparity_of(xs, ys).astype(np.float32), support, np.full((120, 200), 128, np.uint8),
            square)


@pytest.mark.parametrize(("case", "disparity_of", "planar"), [
    ("one plane", lambda x, y: 10 + 0.1 * x - 0.05 * y, True),
    ("four surfaces", lambda x, y: 10 + 10 * (x > 100) + 20 * (y > 60), False),
    ("a line of matches", lambda x, y: np.where(y < 40, 10 + 0.1 * x, np.nan), False),
])
def test_a_flat_surface_takes_a_plane_only_where_its_outline_agrees_on_one(case, disparity_of,
                                                                           planar):
    """The plane step replaces a flat surface's fill only where the matches around it agree on
    one plane (at least half within 0.5 px) spread across it; a surface seen between four
    others at different depths, or with matches along one side only (a line, which leaves the
    plane's tilt free), keeps the membrane's fill."""
    from wsvdcurate.flow.sgbm_planes import fit_flat_surfaces

    disparity, support, gray, square = _flat_square(disparity_of)
    support[~np.isfinite(disparity)] = 0
    fill = np.full(disparity.shape, -1.0, np.float32)
    fit_flat_surfaces(fill, np.nan_to_num(disparity), support, gray, gray, 0.01)
    if planar:
        ys, xs = np.nonzero(square)
        assert np.abs(fill[square] - disparity_of(xs, ys)).max() < 0.01, case
    else:
        assert (fill[square] == -1).all(), case


PANEL_D = 14  # the panel's disparity, px


def _panel_before_a_wall() -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """A flat blue 180 x 160 px panel 12 px in front of a textured wall (skimage's 'astronaut'
    at 2 px), as testRoom1's 360 clip has one: the left and right views, the wall's disparity
    and the panel's inside (10 px in from its edges)."""
    import skimage.data

    w, h = VIEW
    wall = cv2.resize(skimage.data.astronaut(), (w + 64, h), interpolation=cv2.INTER_AREA)
    x0, x1, y0, y1, wall_d, panel_d = 240, 420, 90, 250, 2, PANEL_D
    left, right = wall[:, 32:32 + w].copy(), wall[:, 32 + wall_d:32 + wall_d + w].copy()
    left[y0:y1, x0:x1] = right[y0:y1, x0 - panel_d:x1 - panel_d] = (40, 50, 120)
    inside = np.zeros((h, w), bool)
    inside[y0 + 10:y1 - 10, x0 + 10:x1 - 10] = True
    return left, right, wall_d, inside


def test_a_flat_panel_before_a_wall_is_not_given_the_walls_plane(tmp_path):
    """The matches around a flat panel are mostly the wall's, and a plane through the most of
    them is the wall's: without the check that the plane lines the panel's edges up with the
    other view, 94 % of the panel came out valid at the wall's disparity, 12 px off."""
    left, right, wall_d, inside = _panel_before_a_wall()
    left, right = _through_h264(tmp_path / "panel.mp4", left, right)
    disp = compute_disparity(left, right, create_backend(Recipe().flow.backend),
                             Recipe().stereo_checks.lr_tolerance_px)
    as_the_wall = disp.valid & (np.abs(disp.disparity - wall_d) < 2)
    assert as_the_wall[inside].mean() <= 0.05, as_the_wall[inside].mean()


def test_a_flat_panel_before_a_wall_is_valid_only_where_it_is_right(tmp_path):
    """The panel keeps the membrane's fill, right along its outline (where its edges' matches
    hold it) and drifting towards the wall inside: 86 % of its inside came out valid and more
    than 3 px off under the left-right check alone. The EXR's valid mask leaves the fill out
    beyond the reach of the outline: at most 5 % of the inside stays valid and wrong (1.3 %
    here), and no pixel is `matched`."""
    left, right, _, inside = _panel_before_a_wall()
    left, right = _through_h264(tmp_path / "panel.mp4", left, right)
    disp = compute_disparity(left, right, create_backend(Recipe().flow.backend),
                             Recipe().stereo_checks.lr_tolerance_px)
    wrong = disp.supervision(Recipe().frames.valid) & (np.abs(disp.disparity - PANEL_D) > 3)
    assert wrong[inside].mean() <= 0.05, wrong[inside].mean()
    assert not disp.matched[inside].any()


@pytest.mark.parametrize("name", ["middlebury", "kitti", "flyingthings"])
def test_the_valid_mask_leaves_out_filled_occlusions(shared, tmp_path, name):
    """On the real pairs, the EXR's valid mask (`consistent`) against the left-right check alone
    (`checked`): fewer pixels more than 3 px off (Middlebury 6.8 -> 5.1 %, KITTI 0.51 -> 0.27 %,
    FlyingThings3D 3.2 -> 2.0 %) and fewer occluded pixels marked valid (38 -> 28 %, 40 -> 34 %,
    13 -> 7 %), for at most 8 points of the visible pixels' coverage; `matched` is a part of
    the pixels the check passes, and covers less."""
    frames = _score(name, tmp_path, 0.0, 0.85, create_backend(Recipe().flow.backend))
    for frame in frames:
        checked, consistent, matched = (frame["modes"][m] for m in VALID_MODES)
        assert consistent["wrong_3"] <= 0.8 * checked["wrong_3"], frame["modes"]
        assert consistent["occluded_valid"] < checked["occluded_valid"], frame["modes"]
        assert consistent["visible_coverage"] >= checked["visible_coverage"] - 0.08, frame
        assert matched["visible_coverage"] < consistent["visible_coverage"], frame["modes"]


def test_random_planar_scenes_with_flat_surfaces(tmp_path):
    """16 random piecewise-planar scenes (`planar_scenes.py`: flat and textured polygons on
    planes of their own before a textured wall, some cut by the view), through H.264, with
    exact ground truth: over the visible pixels marked valid the mean error is at most 0.6 px,
    at most 3 % of the valid pixels are more than 3 px off, and at least 84 % of the visible
    pixels are marked valid (0.50 px, 2.0 % and 85 % here; with the left-right check alone,
    `[frames] valid = "checked"`: 0.78 px, 4.4 % and 91 %; with the membrane alone, no plane
    step: 0.88 px, 5.1 % and 92 %)."""
    scenes = planar_scene_scores(tmp_path)
    assert np.mean([s["visible_error"] for s in scenes]) <= 0.6, scenes
    assert np.mean([s["wrong_3"] for s in scenes]) <= 0.03, scenes
    assert np.mean([s["visible_coverage"] for s in scenes]) >= 0.84, scenes


def planar_scene_scores(folder: Path, mode: str | None = None, backend=None
                        ) -> list[dict[str, float]]:
    """Per scene of the 16 random planar ones, through H.264 (its clips written in `folder`):
    `truth_scores` over the EXR's valid mask (recipe `[frames] valid`, or `mode`), and the mean
    error over the visible pixels marked valid ("visible_error"); `backend`, the default's if
    None."""
    from planar_scenes import random_surfaces, render

    backend = backend or create_backend(Recipe().flow.backend)
    mode = mode or Recipe().frames.valid
    scenes = []
    for seed in range(16):
        scene = render(random_surfaces(seed))
        left, right = _through_h264(folder / f"scene{seed}.mp4", scene.left, scene.right)
        disp = compute_disparity(left, right, backend, Recipe().stereo_checks.lr_tolerance_px)
        valid = disp.supervision(mode)
        scores = truth_scores(valid, disp.disparity, scene.disparity, scene.visible)
        error = np.abs(disp.disparity - scene.disparity)[valid & scene.visible]
        scenes.append(scores | {"visible_error": float(error.mean()), "modes": {
            m: truth_scores(disp.supervision(m), disp.disparity, scene.disparity, scene.visible)
            for m in VALID_MODES}})
    return scenes


PAN_OFFSET = 20.0  # the eye-order clips' convergence shift (test_eye_order.py)
PAN_FRAMES = (0, 6, 12, 18)


def pan_clip_scores(folder: Path, swapped: bool, mode: str | None = None, backend=None
                    ) -> list[dict[str, float]]:
    """The Middlebury pair panned as half SBS with a convergence shift (disparities of both
    signs, as `test_eye_order.py` makes it), its halves swapped or not, decoded at the working
    size a run decodes it at and split in the eye order the run finds: `truth_scores` of
    PAN_FRAMES over the EXR's valid mask; `backend`, the default's if None."""
    pair, visible = stereo_gt_pair("middlebury")
    views = list(render_views(pair, VIEW, 24, offset_px=PAN_OFFSET))
    seen = visible.astype(np.float32)
    masks = [v.left > 0.5 for v in render_views(Pair(seen, seen, pair.disparity), VIEW, 24,
                                                offset_px=PAN_OFFSET)]
    clip = encode(folder / f"pan_swapped_{swapped}.mp4",
                  [side_by_side(v.right, v.left) if swapped else side_by_side(v.left, v.right)
                   for v in views])
    backend, cfg = backend or create_backend(Recipe().flow.backend), Recipe().stereo_checks
    mode = mode or Recipe().frames.valid
    scores = []
    for index, rgb in decode_frames(clip, (2 * VIEW[0], VIEW[1])):
        if index not in PAN_FRAMES:
            continue
        first, second = rgb[:, : VIEW[0]], rgb[:, VIEW[0]:]
        left, right = (second, first) if swapped else (first, second)
        disp = compute_disparity(left, right, backend, cfg.lr_tolerance_px)
        truth = views[index].disparity
        scores.append(truth_scores(disp.supervision(mode), disp.disparity, truth, masks[index])
                      | {"modes": {m: truth_scores(disp.supervision(m), disp.disparity, truth,
                                                   masks[index]) for m in VALID_MODES}})
    return scores


def test_the_membrane_is_the_minimiser_of_its_energy_on_every_grid_it_is_refactored_for():
    """The fill's membrane x minimises sum w (x - d)^2 + s sum c (x_i - x_j)^2 over 4-neighbours:
    its gradient vanishes. Checked against a dense solve of that system, built here term by
    term, on a real photograph's grey levels as the guide (edges couple weakly), with matches
    on a third of the grid: two grid shapes, each solved twice with new values (the sparse
    factorisation is ordered once per grid and then only refactored)."""
    from skimage import data

    from wsvdcurate.flow.sgbm_fill import _coupling, _solve_membrane

    photo = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY)
    rng = np.random.default_rng(3)
    for h, w in ((13, 29), (31, 17), (13, 29), (31, 17)):
        guide = cv2.resize(photo, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
        weight = (rng.random((h, w)) < 1 / 3) * rng.random((h, w))
        target = rng.uniform(-40, 40, (h, w))
        x = _solve_membrane(weight * target, weight, guide, 0.25)

        system = np.diag(weight.ravel() + 1e-9)
        for (dy, dx) in ((1, 0), (0, 1)):
            for y in range(h - dy):
                for x0 in range(w - dx):
                    i, j = y * w + x0, (y + dy) * w + x0 + dx
                    c = 0.25 * _coupling(guide[y + dy, x0 + dx] - guide[y, x0])
                    system[i, i] += c
                    system[j, j] += c
                    system[i, j] -= c
                    system[j, i] -= c
        expected = np.linalg.solve(system, (weight * target).ravel()).reshape(h, w)
        assert np.abs(x - expected).max() < 1e-8, (h, w, np.abs(x - expected).max())
