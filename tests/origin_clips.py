"""The origin judgement's check through `run`, on clips it never saw in training:

    python tests/origin_clips.py WORK_DIR

Converted clips: a camera panning over each real converter's output (3d-photo-inpainting,
Depth Anything V2 warp-and-fill, iw3; `conversions.real_converted`). Native clips: the same pan
over the genji native photos and the real cameras' pairs. Each clip is 36 frames, full side by
side at 640 px a view, H.264; all are run with the default recipe (text off: the pans have
none). Prints, per clip, its shots' verdicts and origin, and the counts against the targets.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from conftest import run_cli
from conversions import Labelled, native_pairs, real_converted, working

from wsvdcurate.sample import Pair, encode, render_views, side_by_side

FRAMES = 36


def pan_clip(pair: Labelled, path: Path) -> Path:
    """A pan over the pair, full side by side, 640 px a view."""
    still = Pair(pair.left, pair.right, np.zeros(pair.left.shape[:2], np.float32))
    frames = [side_by_side(v.left, v.right, half=False)
              for v in render_views(still, (640, 360), FRAMES, speed_px=6.0)]
    return encode(path, frames, fps=24)


def clips(work: Path) -> dict[str, bool]:
    """The clips written under work/videos, name -> converted."""
    videos = work / "videos"
    videos.mkdir(parents=True, exist_ok=True)
    made = {}
    for pair in real_converted():
        made[pan_clip(pair, videos / f"conv_{pair.name}.mp4").name] = True
    for pair in native_pairs(clips=False):
        made[pan_clip(working(pair), videos / f"native_{pair.name}.mp4").name] = False
    return made


def main(work: Path) -> None:
    made = clips(work)
    recipe = work / "recipe.toml"
    recipe.write_text("[text]\nenabled = false\n")
    code, output = run_cli("run", str(work / "videos"), "--out", str(work / "out"),
                           "--workers", "1", "--recipe", str(recipe))
    if code != 0:
        sys.exit(output)
    reached = caught = flagged = natives = 0
    for path in sorted((work / "out" / "manifests").glob("*.json")):
        m = json.loads(path.read_text())
        name = Path(m["video"]["path"]).name
        for shot in m["shots"]:
            origin = shot.get("origin") or {}
            codes = [r["code"] for r in shot["reasons"]]
            print(f"{name:44s} {shot['status']:9s} {','.join(codes) or '-':22s} "
                  f"{origin.get('label')} {origin.get('score')}")
            stereo_ok = not (set(codes) - {"converted", "static"})
            if made[name]:
                reached += stereo_ok and origin != {}
                caught += stereo_ok and "converted" in codes
            else:
                natives += 1
                flagged += origin.get("label") == "converted"
    print(f"converted shots passing the stereo checks: {reached}, rejected converted: {caught}")
    print(f"native shots: {natives}, judged converted: {flagged}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
