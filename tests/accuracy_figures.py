"""The figures of docs/accuracy.md, measured (`make accuracy`; about 30 s on 2 cores).

    python tests/accuracy_figures.py docs/accuracy-figures.md

Disparity against ground truth, on the clips and scenes `test_hard_stereo.py` asserts bounds on,
measured the same way (its `_score`): the default backend on every case, DIS medium beside it on
the unshifted ones, and the random piecewise-planar scenes; then, per ground-truth set, what each
valid mask (recipe `[frames] valid`) lets through: the share of its pixels more than 1 and 3 px
off, the share of the truly visible pixels it covers, its mean error and the share of the
occluded pixels it marks valid (`truth_scores`). Needs the real test data (WSVD_TEST_DATA) for
the ground-truth pairs. Lives beside the tests because it reuses their fixtures; it asserts
nothing.
"""

from __future__ import annotations

import sys
import tempfile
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
    ])


def main() -> None:
    if not SHARED.is_dir():
        sys.exit(f"{NO_TEST_DATA} at {SHARED}: set WSVD_TEST_DATA=/path/to/data/real")
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/accuracy-figures.md")
    path.write_text(figures())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
