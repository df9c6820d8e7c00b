"""One shot as the review page draws it, in a single PNG: the middle frame's left view, its
disparity as a colour map with the scale under it (px), and the valid mask (`make figure`).

    python -m wsvdcurate.review.figure OUT PNG [--video ID|NAME] [--shot N]

It reads the review pictures of OUT (`wsvdcurate review OUT` makes any a run did not), so the
figure is the page's own pictures, side by side.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..manifest import Manifest
from ..out import OutStore, atomic_write_bytes, open_existing
from .thumbs import COLORMAP, ShotThumbs

GAP = 8  # px between panels
CAPTION = 26  # px of caption band above each panel
SCALE = 34  # px for the colour bar and its labels under the disparity
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _text(image: np.ndarray, text: str, origin: tuple[int, int], size: float = 0.45) -> None:
    cv2.putText(image, text, origin, FONT, size, (40, 40, 40), 1, cv2.LINE_AA)


def _panel(picture: np.ndarray, caption: str, height: int) -> np.ndarray:
    """`picture` on white under its caption, `height` px tall in all."""
    panel = np.full((height, picture.shape[1], 3), 255, np.uint8)
    panel[CAPTION:CAPTION + picture.shape[0]] = picture
    _text(panel, caption, (2, CAPTION - 8))
    return panel


def _colour_bar(width: int, lo: float, hi: float) -> np.ndarray:
    """The colour map from `lo` to `hi` px, labelled at both ends and the middle."""
    band = np.full((SCALE, width, 3), 255, np.uint8)
    ramp = np.linspace(0, 255, width).astype(np.uint8).reshape(1, -1)
    band[2:12] = cv2.applyColorMap(np.repeat(ramp, 10, axis=0), COLORMAP)
    labels = [(f"{lo:.1f} px", 0), (f"{(lo + hi) / 2:.1f}", width // 2 - 14),
              (f"{hi:.1f} px", width - 58)]
    for label, x in labels:
        _text(band, label, (max(0, x), 28), 0.4)
    return band


def shot_figure(out: OutStore, manifest: Manifest, shot: int) -> np.ndarray:
    """The shot's left view, disparity with its scale and valid mask, side by side (BGR)."""
    thumbs = ShotThumbs.of(out, manifest.video.id, shot)
    left, disparity = out.read_image(thumbs.left), out.read_image(thumbs.disparity)
    valid = out.read_image(thumbs.valid)
    if left is None or disparity is None or valid is None:
        raise FileNotFoundError(f"{out} lacks shot {shot}'s pictures: run "
                                f"`wsvdcurate review {out}` first")
    meta = json.loads(out.read_text(thumbs.meta))
    lo, hi = meta["disparity_min"], meta["disparity_max"]
    height = CAPTION + left.shape[0] + SCALE
    share = meta.get("valid_fraction", float((valid[..., 0] > 127).mean()))
    panels = [
        _panel(left, "left view (middle frame)", height),
        _panel(np.vstack([disparity, _colour_bar(disparity.shape[1], lo, hi)]),
               "disparity d = x_left - x_right", height),
        _panel(valid, f"valid mask (white: {100 * share:.0f} % of pixels)", height),
    ]
    gap = np.full((height, GAP, 3), 255, np.uint8)
    return np.hstack([panels[0], gap, panels[1], gap, panels[2]])


def first_accepted(manifests: Sequence[Manifest]) -> tuple[Manifest, int]:
    """The first accepted shot of the first video that has one."""
    for m in manifests:
        for shot in m.shots:
            if shot.status == "accepted":
                return m, shot.index
    raise LookupError("no accepted shot to draw")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a run's output folder")
    parser.add_argument("png", type=Path, help="where the figure goes")
    parser.add_argument("--video", default=None, help="id prefix or file name [default: the "
                        "first video with an accepted shot]")
    parser.add_argument("--shot", type=int, default=None, help="[default: its first accepted]")
    args = parser.parse_args(argv)
    from ..inspect import find_video
    from ..tables import Tables

    store = open_existing(args.out)
    if args.video is not None:
        manifests = [store.read_manifest(find_video(Tables(store), args.video))]
    else:
        manifests = list(store.manifests())
    m, shot = first_accepted(manifests) if args.shot is None else (manifests[0], args.shot)
    ok, png = cv2.imencode(".png", shot_figure(store, m, shot), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise OSError(f"cannot encode {args.png}")
    atomic_write_bytes(args.png, png.tobytes())
    print(f"wrote {args.png}: {Path(m.video.path).name} shot {shot}")


if __name__ == "__main__":
    main()
