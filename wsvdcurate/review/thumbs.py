"""The review page's pictures of a shot: its middle frame's left view, that frame's disparity as a
colour map and its valid mask (written by the shot's check, which has them in hand), and a strip
of an accepted shot's kept frames (made by `review` from the frames' images).

OUT/review/thumbs/<id>/shot_NNNN.{left.jpg, disparity.jpg, valid.png, json, strip.jpg}; the JSON
holds the colour map's range in disparity px. Each is a few tens of KB at most.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..out import OutStore
from ..stages.stereo_checks import Disparity

THUMB_WIDTH = 320  # px: a card on the page shows the pictures at about this size
STRIP_FRAMES = 8  # kept frames shown in an accepted shot's strip
STRIP_FRAME_WIDTH = 120
JPEG_QUALITY = 80
COLORMAP = cv2.COLORMAP_TURBO
RANGE_PERCENTILES = (2.0, 98.0)  # as the stereo checks measure the disparity range


@dataclass(frozen=True)
class ShotThumbs:
    """Where one shot's pictures are (or go): their keys in OUT's store."""

    store: OutStore
    left: str
    disparity: str
    valid: str
    meta: str
    strip: str
    origin: str  # a converted shot's evidence (review/origin_picture.py)

    @classmethod
    def of(cls, store: OutStore, video_id: str, index: int) -> ShotThumbs:
        return cls(store, *(store.thumbs_key(video_id, index, kind)
                            for kind in ("left.jpg", "disparity.jpg", "valid.png", "json",
                                         "strip.jpg", "origin.jpg")))

    def has(self, key: str) -> bool:
        return self.store.is_file(key)

    def write(self, key: str, image: np.ndarray, params: list[int]) -> None:
        """An image encoded by the key's extension."""
        write_encoded(self.store, key, image, params)


def write_encoded(store: OutStore, key: str, image: np.ndarray, params: list[int]) -> None:
    ok, data = cv2.imencode(Path(key).suffix, image, params)
    if not ok:
        raise OSError(f"cannot encode {key}")
    store.write_bytes(key, data.tobytes())


def _small(image: np.ndarray, width: int, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
    h, w = image.shape[:2]
    if w <= width:
        return image
    return cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=interpolation)


def disparity_colours(disparity: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The disparity as a BGR colour map over the P2-P98 range of its valid pixels (all pixels
    when none is valid), and that range in px."""
    values = disparity[valid] if valid.any() else disparity.ravel()
    finite = values[np.isfinite(values)]
    lo, hi = (np.percentile(finite, RANGE_PERCENTILES) if finite.size else (0.0, 1.0))
    hi = max(float(hi), float(lo) + 1e-3)
    scaled = np.clip((np.nan_to_num(disparity, nan=lo) - lo) / (hi - lo), 0, 1)
    return cv2.applyColorMap((scaled * 255).astype(np.uint8), COLORMAP), float(lo), float(hi)


def colormap_stops(count: int = 11) -> list[str]:
    """The colour map at `count` evenly spaced values, as CSS colours (the page's scale)."""
    ramp = np.linspace(0, 255, count).astype(np.uint8).reshape(-1, 1)
    bgr = cv2.applyColorMap(ramp, COLORMAP).reshape(-1, 3)
    return [f"#{r:02x}{g:02x}{b:02x}" for b, g, r in bgr.tolist()]


def write_check_thumbnails(thumbs: ShotThumbs, left_rgb: np.ndarray, disp: Disparity | None,
                           valid: np.ndarray | None = None) -> None:
    """The middle frame's pictures; without a disparity (the shot was rejected before the
    stereo checks) only the left view. `valid` is the mask pictured, the one an EXR of the
    frame holds (`Disparity.supervision` of the recipe's `[frames] valid`)."""
    left = _small(cv2.cvtColor(left_rgb, cv2.COLOR_RGB2BGR), THUMB_WIDTH)
    thumbs.write(thumbs.left, left, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    meta: dict[str, float | None] = {"disparity_min": None, "disparity_max": None}
    if disp is not None:
        if valid is None:
            raise ValueError("a disparity's pictures need the valid mask its EXR holds")
        colours, lo, hi = disparity_colours(disp.disparity, valid)
        thumbs.write(thumbs.disparity, _small(colours, THUMB_WIDTH),
                     [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        mask = _small(valid.astype(np.uint8) * 255, THUMB_WIDTH, cv2.INTER_NEAREST)
        thumbs.write(thumbs.valid, mask, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        meta = {"disparity_min": round(lo, 3), "disparity_max": round(hi, 3),
                "valid_fraction": round(float(valid.mean()), 4)}
    else:
        for stale in (thumbs.disparity, thumbs.valid):
            thumbs.store.remove(stale)
    thumbs.store.write_text(thumbs.meta, json.dumps(meta) + "\n")


def strip_frames(images: list[str], count: int = STRIP_FRAMES) -> list[str]:
    """Up to `count` of a shot's kept frames, evenly spread from first to last."""
    if len(images) <= count:
        return list(images)
    picks = np.linspace(0, len(images) - 1, count).round().astype(int)
    return [images[i] for i in picks]


def write_strip(thumbs: ShotThumbs, images: list[str]) -> bool:
    """The kept frames (their images' keys) side by side, each STRIP_FRAME_WIDTH px wide; False
    when none reads."""
    tiles = [thumbs.store.read_image(key) for key in strip_frames(images)]
    tiles = [_small(t, STRIP_FRAME_WIDTH) for t in tiles if t is not None]
    if not tiles:
        return False
    height = min(t.shape[0] for t in tiles)
    strip = np.hstack([t[:height] for t in tiles])
    thumbs.write(thumbs.strip, strip, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return True
