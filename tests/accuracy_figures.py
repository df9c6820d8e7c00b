"""The figures of docs/accuracy.md, measured (`make accuracy`; about a minute on 2 cores).

    python tests/accuracy_figures.py docs/accuracy-figures.md

Disparity against ground truth, on the clips and scenes `test_hard_stereo.py` asserts bounds on,
measured the same way (its `_score`): the default backend on every case, DIS medium beside it on
the unshifted ones, and the random piecewise-planar scenes. Needs the real test data
(WSVD_TEST_DATA) for the ground-truth pairs. Lives beside the tests because it reuses their
fixtures; it asserts nothing.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from fixtures import NO_TEST_DATA, SHARED
from test_hard_stereo import CASES, _score, planar_scene_scores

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


def ground_truth_rows(work: Path) -> list[str]:
    default, dis = create_backend(Recipe().flow.backend), create_backend("dis", preset="medium")
    rows = []
    for name, offset, window in CASES:
        ours = _score(name, work, offset, window, default)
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
    return rows


def planar_row(work: Path) -> str:
    errors, wrong, coverage = planar_scene_scores(work)
    return (f"| 16 random piecewise-planar scenes | {np.mean(errors):.2f} px | "
            f"{100 * np.mean(wrong):.1f} % | {100 * np.mean(coverage):.0f} % |")


def figures() -> str:
    import cv2

    with tempfile.TemporaryDirectory() as work:
        gt = ground_truth_rows(Path(work))
        planar = planar_row(Path(work))
    return "\n".join([
        "<!-- Written by `make accuracy` (tests/accuracy_figures.py): do not edit by hand. -->",
        f"Measured with wsvdcurate {__version__}, OpenCV {cv2.__version__}, default recipe "
        f"(`[flow] backend = \"{Recipe().flow.backend}\"`).",
        "",
        "| clip | right window shift, window | disparities at 640 px | default: mean error / "
        "marked valid | left-right | visible | reasons | DIS medium: error / valid |",
        "|---|---|---|---|---|---|---|---|",
        *gt,
        "",
        "| scenes | mean error (valid, visible pixels) | valid pixels > 3 px off | visible pixels "
        "marked valid |",
        "|---|---|---|---|",
        planar,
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
