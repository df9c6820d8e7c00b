"""The right view's correction (`[rectify]`) against ground truth: misaligned copies of the
ground-truth sets, with known vertical offsets, rolls and vertical scales applied to the right
view, give the disparity of their aligned copies, and the correction recorded is the one
applied; a misaligned rig's clip is accepted where the paper's checks reject it, and the
recipe's limits and switch do what they say.

Each copy pans one window over both views (`sample.render_views`, as `test_hard_stereo.py`),
misaligns every right view by the same `Correction` (`misaligned`), and goes through H.264 as
full SBS at 640 px a view, decoded back.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import manifests, run_cli
from fixtures import VIEW, stereo_gt_pair
from test_hard_stereo import occluded_from_truth, truth_scores

from wsvdcurate.flow import create_backend
from wsvdcurate.manifest import Rectification
from wsvdcurate.recipe import Recipe, RectifyConfig
from wsvdcurate.sample import Pair, encode, render_views, side_by_side
from wsvdcurate.stages.rectify import Correction, misaligned_reason, rectify_shot
from wsvdcurate.stages.stereo_checks import (
    compute_disparity,
    stereo_metrics,
    stereo_reasons,
    texture_strength,
)
from wsvdcurate.video import decode_frames

# What a real rig does, as the misalignments measured on real rigs and hand-held pairs
MISALIGNMENTS = {
    "2.5 px lower": Correction(offset_y_px=2.5),
    "rolled 0.6 deg": Correction(roll_deg=0.6),
    "rolled -0.4 deg, 1 % taller": Correction(roll_deg=-0.4, scale_y=1.01),
    "1.5 px higher, rolled 0.3 deg, 0.6 % shorter": Correction(-1.5, 0.3, 0.994),
}
SETS = ("middlebury", "kitti", "flyingthings")
FRAMES = 9
SCORED = (2, 4, 7)  # the frames scored of each copy (4: the middle frame, the shot's check)
# The targets: against the aligned copy, and the parameters against those applied
ERROR_PX, COVERAGE = 0.1, 0.02
OFFSET_PX, ROLL_DEG, SCALE = 0.1, 0.05, 0.002


def misaligned(view: np.ndarray, c: Correction) -> np.ndarray:
    """The view as a misaligned right camera sees it: where the correction `c` finds each
    aligned pixel (`Correction.source_of`, affine without a keystone), bicubic."""
    h, w = view.shape[:2]
    x, y = c.source_of(np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), h, w)
    to_misaligned = np.array([[x[1] - x[0], x[2] - x[0], x[0]], [y[1] - y[0], y[2] - y[0], y[0]]])
    return cv2.warpAffine(view, to_misaligned, (w, h), flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REPLICATE)


def _copy_clip(folder: Path, name: str, c: Correction | None, half: bool = False) -> Path:
    pair, _ = stereo_gt_pair(name)
    views = render_views(pair, VIEW, FRAMES)
    label = "aligned" if c is None else f"{c.offset_y_px}_{c.roll_deg}_{c.scale_y}"
    return encode(folder / f"{name}_{label}.mp4",
                  [side_by_side(v.left, v.right if c is None else misaligned(v.right, c), half)
                   for v in views])


def copy_scores(folder: Path, name: str, c: Correction | None, correct: bool = True) -> dict:
    """A set's copy misaligned by `c` (None: aligned), as a shot's check and frames see it: the
    correction estimated on its sampled frames and applied (`correct=False`: not, as with
    `[rectify] enabled = false`); the scored frames' mean error and coverage of the EXR's mask
    against the truth, the correction recorded and the verdict of the middle frame's checks."""
    pair, visible = stereo_gt_pair(name)
    truths = [v.disparity for v in render_views(pair, VIEW, FRAMES)]
    seen = visible.astype(np.float32) if visible is not None else None
    masks = ([v.left > 0.5 for v in render_views(Pair(seen, seen, pair.disparity), VIEW, FRAMES)]
             if seen is not None else None)
    decoded = [(rgb[:, : VIEW[0]], rgb[:, VIEW[0]:]) for _, rgb in
               decode_frames(_copy_clip(folder, name, c), (2 * VIEW[0], VIEW[1]))]
    recipe = Recipe()
    grey = [tuple(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in pair_) for pair_ in decoded]
    record, sizes = rectify_shot([grey[0], grey[2], grey[len(grey) // 2]], recipe.rectify)
    correction = Correction.of(record) if correct else None
    backend, cfg = create_backend(recipe.flow.backend), recipe.stereo_checks
    scores = []
    for i in SCORED:
        left, right = decoded[i]
        if correction is not None:
            right = correction.apply(right)
        disp = compute_disparity(left, right, backend, cfg.lr_tolerance_px)
        truth = truths[i]
        hidden = masks[i] if masks is not None else ~occluded_from_truth(truth)
        scores.append(truth_scores(disp.supervision(recipe.frames.valid), disp.disparity, truth,
                                   hidden))
        if i == len(decoded) // 2:
            metrics = stereo_metrics(disp, cfg, texture_strength(left))
            reasons = [r.code for r in stereo_reasons(metrics, cfg)]
            if correct and (limit := misaligned_reason(sizes, recipe.rectify)) is not None:
                reasons.insert(0, limit.code)
    return {"error": float(np.mean([s["error"] for s in scores])),
            "coverage": float(np.mean([s["coverage"] for s in scores])),
            "record": record, "reasons": reasons}


@pytest.fixture(scope="module")
def aligned(shared, tmp_path_factory) -> dict[str, dict]:
    folder = tmp_path_factory.mktemp("aligned")
    return {name: copy_scores(folder, name, None) for name in SETS}


def expected_record(applied: Correction, own: Rectification) -> Correction:
    """What a copy's recorded correction should be: the one applied on top of the set's own.
    The sets are not rectified to the pixel themselves: their aligned copies read (offset,
    roll, scale) Middlebury 2014 (-0.31 px, -0.005 deg, 1.0005), KITTI 2015 (0.17 px, 0.02 deg,
    1.0012), FlyingThings3D, a render, (-0.03 px, -0.01 deg, 0.9999)."""
    return Correction(applied.offset_y_px + own.offset_y_px, applied.roll_deg + own.roll_deg,
                      applied.scale_y * own.scale_y)


# Every misalignment on one set; the others take the one that mixes all three
CASES = [("middlebury", what) for what in MISALIGNMENTS] + [
    (name, "1.5 px higher, rolled 0.3 deg, 0.6 % shorter") for name in ("kitti", "flyingthings")]


@pytest.mark.parametrize(("name", "what"), CASES)
def test_a_misaligned_copy_gives_the_aligned_copys_disparity(aligned, tmp_path, name, what):
    """Mean error within 0.1 px and coverage within 0.02 of the aligned copy's, the shot's
    checks pass as the aligned copy's do, and the correction recorded is the one applied to
    within 0.1 px, 0.05 deg and 0.002 (on top of the set's own: `expected_record`)."""
    found = copy_scores(tmp_path, name, MISALIGNMENTS[what])
    record = found["record"]
    expected = expected_record(MISALIGNMENTS[what], aligned[name]["record"])
    assert record.applied
    assert abs(record.offset_y_px - expected.offset_y_px) <= OFFSET_PX, record
    assert abs(record.roll_deg - expected.roll_deg) <= ROLL_DEG, record
    assert abs(record.scale_y - expected.scale_y) <= SCALE, record
    assert record.residual_after_px < 0.25 < record.residual_before_px, record
    assert abs(found["error"] - aligned[name]["error"]) <= ERROR_PX, (found, aligned[name])
    assert abs(found["coverage"] - aligned[name]["coverage"]) <= COVERAGE, (found, aligned[name])
    assert found["reasons"] == aligned[name]["reasons"]


def test_aligned_copies_are_left_as_decoded(aligned):
    """Below the noise floor nothing is corrected: the ground-truth sets are rectified pairs."""
    for name, found in aligned.items():
        assert not found["record"].applied, (name, found["record"])
        assert found["record"].largest_shift_px < RectifyConfig().min_shift_px


def test_a_correction_beyond_the_limits_rejects_the_shot_misaligned(aligned, tmp_path):
    """A right view 20 px lower is not a rig a small correction mends: `misaligned`, with the
    offset measured and the limit; raising the limit corrects it."""
    applied = Correction(offset_y_px=20.0)
    found = copy_scores(tmp_path, "flyingthings", applied)
    assert found["reasons"][0] == "misaligned"
    expected = expected_record(applied, aligned["flyingthings"]["record"])
    assert abs(found["record"].offset_y_px - expected.offset_y_px) <= OFFSET_PX
    sizes = {"rectify_offset_px": found["record"].offset_y_px}
    reason = misaligned_reason(sizes, RectifyConfig())
    assert reason.value == sizes["rectify_offset_px"] and reason.threshold == 16.0
    assert misaligned_reason(sizes, RectifyConfig(max_offset_px=24)) is None


@pytest.mark.slow
def test_a_misaligned_rigs_clip_is_kept_and_the_switch_gives_the_papers_verdict(shared,
                                                                                 tmp_path):
    """Through `wsvdcurate run`: a half-SBS pan whose right view is rolled -0.4 deg and 1 %
    taller is accepted, its correction recorded in the manifest and the shots table, its
    frames' vertical disparity small; with `[rectify] enabled = false` the paper's checks reject
    it `vertical_disparity`."""
    applied = MISALIGNMENTS["rolled -0.4 deg, 1 % taller"]
    clip = _copy_clip(tmp_path / "videos", "middlebury", applied, half=True)
    code, output = run_cli("run", str(clip.parent), "--out", str(tmp_path / "out"))
    assert code == 0, output
    shot = next(iter(manifests(tmp_path / "out").values()))["shots"][0]
    assert shot["status"] == "accepted", shot["reasons"]
    record = shot["rectification"]
    assert record["applied"] and abs(record["roll_deg"] - applied.roll_deg) <= ROLL_DEG
    assert abs(record["scale_y"] - applied.scale_y) <= SCALE
    assert shot["frames"] and all(f["vertical_fraction"] < 0.05 for f in shot["frames"])
    code, output = run_cli("inspect", str(tmp_path / "out"), "--video", clip.name)
    assert code == 0 and "right view corrected: offset" in output, output
    row = _shots_table(tmp_path / "out")[0]
    assert row["rectification_applied"] and row["rectification_roll_deg"] == record["roll_deg"]

    recipe = tmp_path / "paper.toml"
    recipe.write_text("[rectify]\nenabled = false\n")
    code, output = run_cli("run", str(clip.parent), "--out", str(tmp_path / "paper"),
                           "--recipe", str(recipe))
    assert code == 0, output
    shot = next(iter(manifests(tmp_path / "paper").values()))["shots"][0]
    assert shot["status"] == "rejected" and shot["rectification"] is None
    assert "vertical_disparity" in [r["code"] for r in shot["reasons"]]


def _shots_table(out: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(out / "tables" / "shots.parquet").to_pylist()


def rectify_rows(folder: Path) -> list[str]:
    """`make accuracy`'s table: per set and misalignment, the error and coverage against the
    aligned copy's and the correction recorded (docs/accuracy-figures.md)."""
    rows = []
    for name in SETS:
        base = copy_scores(folder, name, None)
        own = base["record"]
        rows.append(f"| {name} | none (the set as it is) | {_cells(base)} | "
                    f"{own.offset_y_px:+.2f} px, {own.roll_deg:+.3f}\N{DEGREE SIGN}, "
                    f"{own.scale_y:.4f} (not applied) | | {_verdict(base)} | |")
        for what, applied in MISALIGNMENTS.items():
            found = copy_scores(folder, name, applied)
            paper = copy_scores(folder, name, applied, correct=False)
            r, expected = found["record"], expected_record(applied, own)
            rows.append(
                f"| {name} | {what} | {_cells(found)} | "
                f"{r.offset_y_px - expected.offset_y_px:+.3f} px, "
                f"{r.roll_deg - expected.roll_deg:+.4f}\N{DEGREE SIGN}, "
                f"{r.scale_y - expected.scale_y:+.5f} | "
                f"{r.residual_before_px:.2f} \N{RIGHTWARDS ARROW} {r.residual_after_px:.2f} px | "
                f"{_verdict(found)} | {_cells(paper)}, {_verdict(paper)} |")
    return rows


def _cells(found: dict) -> str:
    return f"{found['error']:.2f} px / {100 * found['coverage']:.1f} %"


def _verdict(found: dict) -> str:
    return ", ".join(found["reasons"]) or "passes"


HAND_HELD = ("converted/genji/native/Test_Dog.jpg", "converted/genji/native/Test_Hydrant.jpg",
             "converted/genji/native/Test_90596.jpg", "stereopi_tutorial/photo.png")


@pytest.mark.parametrize("photo", HAND_HELD)
def test_a_hand_held_pair_rolled_a_degree_is_side_by_side_not_mono(shared, photo):
    """Real stereo photos (hand-held cross-view pairs, a StereoPi capture) with their second
    view rolled a further degree are side-by-side: the format test levels their matches as one
    rig would (a roll and a vertical scale allowed), where a common offset alone judged the
    first two mono (scores 0.045 and 0.039 against 0.06). Their score keeps three quarters of
    the unrolled pair's (it kept a third to two thirds)."""
    from wsvdcurate.recipe import StereoFormatConfig
    from wsvdcurate.stages.stereo_format import detect_format, sample_scores
    from wsvdcurate.video import scaled_size

    cfg = StereoFormatConfig()
    image = cv2.cvtColor(cv2.imread(str(shared / photo), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    h, w = image.shape[:2]
    image = cv2.resize(image, scaled_size(w, h, cfg.analysis_width), interpolation=cv2.INTER_AREA)
    first, second = image[:, : image.shape[1] // 2], image[:, image.shape[1] // 2:]
    rolled = np.hstack([first, misaligned(second, Correction(roll_deg=1.0))])
    fmt = detect_format([rolled], w, h, cfg)
    assert fmt.label == "sbs", fmt.scores
    level = sample_scores(image, cfg)["sbs"]
    assert fmt.scores["sbs"] >= 0.75 * level, (fmt.scores, level)
