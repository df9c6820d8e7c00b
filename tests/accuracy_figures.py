"""The figures of docs/accuracy.md, measured (`make accuracy`; about 35 s on 2 cores, and about
2 min more for the origin judgement's table).

    python tests/accuracy_figures.py docs/accuracy-figures.md

Disparity against ground truth, on the clips and scenes `test_hard_stereo.py` asserts bounds on,
measured the same way (its `_score`): the default backend on every case, DIS medium beside it on
the unshifted ones, and the random piecewise-planar scenes; then, per ground-truth set, what each
valid mask (recipe `[frames] valid`) lets through: the share of its pixels more than 1 and 3 px
off, the share of the truly visible pixels it covers, its mean error and the share of the
occluded pixels it marks valid (`truth_scores`); and the ceiling of any mask: the share of the
visible pixels within 3 px of the truth, for the default and for the costlier sgbm settings
(`VARIANTS`), with each one's CPU time per pair against the default's. Needs the real test
data (WSVD_TEST_DATA) for the ground-truth pairs. Lives beside the tests because it reuses their
fixtures; it asserts nothing.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from fixtures import NO_TEST_DATA, SHARED
from test_hard_stereo import (
    CASES,
    FRAMES,
    PAN_FRAMES,
    VALID_MODES,
    _score,
    pan_clip_scores,
    planar_scene_scores,
)
from test_rectify import rectify_rows

from wsvdcurate import __version__
from wsvdcurate.flow import create_backend
from wsvdcurate.recipe import Recipe

NAMES = {"middlebury": "Middlebury 2014 Motorcycle", "kitti": "KITTI 2015 000046",
         "flyingthings": "FlyingThings3D A-0032-0006"}


DASH = "\N{EN DASH}"  # between the ends of a range, as the docs write them


def _span(values: list[float], fmt: str) -> str:
    """The values' range as the docs write it: one value when both ends read the same."""
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}{DASH}{hi}"


def _cells(frames: list[dict]) -> tuple[str, str]:
    error = _span([f["error"] for f in frames], "{:.2f}") + " px"
    return error, _span([100 * f["coverage"] for f in frames], "{:.0f}") + " %"


def ground_truth_rows(work: Path) -> tuple[list[str], dict[str, list[dict]]]:
    """The backend table's rows, and the default's frames of each set (for `mask_rows`)."""
    default, dis = create_backend(Recipe().flow.backend), create_backend("dis", preset="medium")
    rows, by_set = [], {}
    for name, offset, window in CASES:
        ours = _score(name, work, offset, window, default)
        by_set.setdefault(name, []).extend(ours)
        lo = min(f["range"][0] for f in ours)
        hi = max(f["range"][1] for f in ours)
        error, valid = _cells(ours)
        lr = _span([100 * f["lr"] for f in ours], "{:.0f}") + " %"
        visible = (_span([100 * f["visible"] for f in ours], "{:.0f}") + " %"
                   if ours[0]["visible"] is not None else "")
        reasons = ", ".join(sorted({r for f in ours for r in f["reasons"]})) or "none"
        if offset == 0.0 and window == 0.85:
            dis_error, dis_valid = _cells(_score(name, work, offset, window, dis))
            dis_cell = f"{dis_error} / {dis_valid}"
        else:
            dis_cell = ""
        rows.append(f"| {NAMES[name]} | {offset:+.0f} px, {100 * window:.0f} % | "
                    f"{round(lo)} to {round(hi)} px | "
                    f"{error} / {valid} | {lr} | {visible} | {reasons} | {dis_cell} |")
    return rows, by_set


SETS = {
    "middlebury": f"Middlebury 2014 Motorcycle (3 clips x {len(FRAMES)} frames)",
    "kitti": f"KITTI 2015 000046 (2 clips x {len(FRAMES)} frames; occlusion from the sparse "
             "truth)",
    "flyingthings": f"FlyingThings3D A-0032-0006 (2 clips x {len(FRAMES)} frames)",
    "planar": "16 random piecewise-planar scenes",
    "pan": f"Middlebury pan clips, half SBS, 20 px convergence shift, as shot and swapped (2 x "
           f"{len(PAN_FRAMES)} frames)",
}
MODE_NAMES = {"checked": "`checked` (the left-right check alone: before)",
              "consistent": "`consistent` (default)", "matched": "`matched`"}


def mask_rows(by_set: dict[str, list[dict]]) -> list[str]:
    """Per set and valid mask, its frames' mean of each `truth_scores` measure (the worst
    frame's share > 3 px beside it)."""
    rows = []
    for name, frames in by_set.items():
        for mode in VALID_MODES:
            scores = [f["modes"][mode] for f in frames]

            def mean(key: str, scores: list[dict] = scores) -> float:
                return float(np.mean([s[key] for s in scores]))

            worst = max(s["wrong_3"] for s in scores)
            rows.append(f"| {SETS[name]} | {MODE_NAMES[mode]} | {100 * mean('wrong_1'):.1f} % | "
                        f"{100 * mean('wrong_3'):.2f} % ({100 * worst:.2f} %) | "
                        f"{100 * mean('visible_coverage'):.1f} % | {mean('error'):.2f} px | "
                        f"{100 * mean('occluded_valid'):.1f} % |")
    return rows


# sgbm settings costlier than the default, scored for their ceiling (the figures' last table)
VARIANTS = {"full resolution (`scale = 1.0`)": {"scale": 1.0},
            "8 paths (`mode = \"hh\"`)": {"mode": "hh"}}


def set_scores(work: Path, backend) -> dict[str, list[dict]]:
    """Every set's frames scored with `backend` (the pan clips as shot and swapped)."""
    by_set: dict[str, list[dict]] = {}
    for name, offset, window in CASES:
        by_set.setdefault(name, []).extend(_score(name, work, offset, window, backend))
    by_set["planar"] = planar_scene_scores(work, backend=backend)
    by_set["pan"] = [f for swapped in (False, True)
                     for f in pan_clip_scores(work, swapped, backend=backend)]
    return by_set


def cpu_per_pair(backend, repeats: int = 5) -> float:
    """CPU seconds (every thread's) of one Middlebury pair's disparity at 640 px."""
    from fixtures import VIEW, stereo_gt_pair

    from wsvdcurate.sample import render_views
    from wsvdcurate.stages.stereo_checks import compute_disparity

    pair, _ = stereo_gt_pair("middlebury")
    view = list(render_views(pair, VIEW, 2))[1]
    compute_disparity(view.left, view.right, backend, 1.0)  # its matchers made
    start = time.process_time()
    for _ in range(repeats):
        compute_disparity(view.left, view.right, backend, 1.0)
    return (time.process_time() - start) / repeats


def ceiling_rows(work: Path, by_set: dict[str, list[dict]]) -> list[str]:
    """Per set: the share of the visible pixels within 3 px of the truth with the default and
    each of VARIANTS (the most any mask over that disparity covers with none wrong), beside the
    left-right check's coverage of them (`checked`), and each one's CPU per pair against the
    default's."""
    default = create_backend(Recipe().flow.backend)
    base_cpu = cpu_per_pair(default)
    settings = {"default": (by_set, 1.0)}
    for label, options in VARIANTS.items():
        backend = create_backend(Recipe().flow.backend, **options)
        settings[label] = (set_scores(work, backend), cpu_per_pair(backend) / base_cpu)
    rows = []
    for name in by_set:
        checked = np.mean([f["modes"]["checked"]["visible_coverage"] for f in by_set[name]])
        for label, (scores, cpu) in settings.items():
            within = np.mean([f["within_3"] for f in scores[name]])
            rows.append(f"| {SETS[name]} | {label} | {100 * within:.1f} % | "
                        f"{100 * checked:.1f} % | \N{MULTIPLICATION SIGN}{cpu:.2f} |")
    return rows


def planar_row(scenes: list[dict]) -> str:
    def mean(key: str) -> float:
        return float(np.mean([s[key] for s in scenes]))

    return (f"| 16 random piecewise-planar scenes | {mean('visible_error'):.2f} px | "
            f"{100 * mean('wrong_3'):.1f} % | {100 * mean('visible_coverage'):.0f} % |")


def figures() -> str:
    import cv2

    with tempfile.TemporaryDirectory() as work:
        gt, by_set = ground_truth_rows(Path(work))
        scenes = planar_scene_scores(Path(work))
        by_set["planar"] = scenes
        by_set["pan"] = [f for swapped in (False, True)
                         for f in pan_clip_scores(Path(work), swapped)]
        ceilings = ceiling_rows(Path(work), by_set)
        rectified = rectify_rows(Path(work))
    return "\n".join([
        "<!-- Written by `make accuracy` (tests/accuracy_figures.py): do not edit by hand. -->",
        f"Measured with wsvdcurate {__version__}, OpenCV {cv2.__version__}, default recipe "
        f"(`[flow] backend = \"{Recipe().flow.backend}\"`, `[frames] valid = "
        f"\"{Recipe().frames.valid}\"`).",
        "",
        "| clip | right window shift, window | disparities at 640 px | default: mean error / "
        "marked valid | left-right | visible | reasons | DIS medium: error / valid |",
        "|---|---|---|---|---|---|---|---|",
        *gt,
        "",
        "| scenes | mean error (valid, visible pixels) | valid pixels > 3 px off | visible pixels "
        "marked valid |",
        "|---|---|---|---|",
        planar_row(scenes),
        "",
        "Each valid mask (`[frames] valid`) against the truth, per set: of its pixels, the share "
        "more than 1 and 3 px off (the worst frame's in brackets); the share of the truly "
        "visible pixels (seen by the other view, their match inside it) it covers; its mean "
        "error; and the share of the occluded pixels (their match inside the view, not seen) "
        "it marks valid.",
        "",
        "| set | valid mask | > 1 px off | > 3 px off (worst frame) | visible covered | mean "
        "error | occluded marked valid |",
        "|---|---|---|---|---|---|---|",
        *mask_rows(by_set),
        "",
        "What any mask could reach: the share of the truly visible pixels whose disparity is "
        "within 3 px of the truth, the most a mask over that disparity can cover with no pixel "
        "more than 3 px off; beside it, the left-right check's coverage of them (`checked`), and "
        "the setting's CPU time for one pair's disparity against the default's.",
        "",
        "| set | sgbm setting | visible pixels within 3 px | left-right check's coverage | "
        "CPU per pair |",
        "|---|---|---|---|---|",
        *ceilings,
        "",
        "Misaligned copies (`[rectify]`): each set's pan with every right view offset, rolled "
        "and scaled vertically by a known amount, against the same pan aligned: mean error and "
        "coverage (of the known pixels, over the EXR's mask) of frames 2, 4 and 7 with the "
        "correction the shot's check estimates applied; the correction recorded minus the one "
        "applied on top of the set's own (the first row of each set: the sets are not "
        "rectified to the pixel themselves, and their own correction is under the noise floor, "
        "so not applied); the matches' median vertical residual before and after; the middle "
        "frame's checks; and the same pan with `[rectify] enabled = false` (the paper's "
        "checks on the views as decoded).",
        "",
        "| set | right view | mean error / coverage | recorded - applied (offset, roll, scale) | "
        "vertical residual | checks | not corrected: error / coverage, checks |",
        "|---|---|---|---|---|---|---|",
        *rectified,
        "",
        *origin_rows(),
    ])


def origin_rows() -> list[str]:
    """The origin judgement's confusion table on the labelled set (`train_origin.py`: each
    scene held out of the training of its own verdict), and on the real converters' outputs
    under the shipped weights."""
    from conversions import real_converted
    from train_origin import confusion, dataset, held_out_scores, measured

    from wsvdcurate.stages.origin.model import load_model

    threshold = Recipe().origin.threshold
    pairs, cues = dataset()
    table = confusion(pairs, held_out_scores(pairs, cues), threshold)
    real = real_converted()
    model = load_model()
    for pair, c in zip(real, measured(real), strict=True):
        row = table.setdefault(f"real: {pair.way}", [0, 0])
        row[0] += model.score(c) > threshold
        row[1] += 1
    return [
        f"The origin judgement (`[origin] threshold = {threshold}`): of each kind of pair, how "
        "many are judged converted. The native pairs and their conversions are judged by weights "
        "trained without their scene; the real converters' outputs (rows `real:`) by the "
        "shipped weights, which never saw them.",
        "",
        "| pairs | origin | judged native | judged converted |",
        "|---|---|---|---|",
        *(f"| {way} | {'native' if way == 'native' else 'converted'} | {total - hit} | {hit} |"
          for way, (hit, total) in table.items()),
        "",
    ]


def main() -> None:
    if not SHARED.is_dir():
        sys.exit(f"{NO_TEST_DATA} at {SHARED}: set WSVD_TEST_DATA=/path/to/data/real")
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/accuracy-figures.md")
    path.write_text(figures())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
