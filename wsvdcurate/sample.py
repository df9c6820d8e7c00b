"""Real-content stereo clips made from scikit-image's Middlebury 'motorcycle' pair.

Used by `make dataset` (the embedded sample: nothing is downloaded) and by the tests. The pair is
rectified, with ground-truth disparity, so every rendering here comes with its own ground truth.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np


@dataclass(frozen=True)
class Pair:
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray  # left(x, y) = right(x - d, y); NaN where unknown

    @classmethod
    def middlebury(cls) -> Pair:
        from skimage.data import stereo_motorcycle

        left, right, disparity = stereo_motorcycle()
        disparity = np.where(np.isfinite(disparity), disparity, np.nan).astype(np.float32)
        return cls(left, right, disparity)


@dataclass(frozen=True)
class ViewFrame:
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray  # ground truth at the view's size, NaN where unknown


def render_views(
    pair: Pair, size: tuple[int, int] = (640, 360), frames: int = 48, window: float = 0.85,
    speed_px: float = 12.0, offset_px: float = 0.0,
) -> Iterator[ViewFrame]:
    """A camera panning over the pair: a window of `window` x the image moves `speed_px` per frame
    (in source pixels, bouncing at the edges) and is scaled to `size`. `offset_px` shifts the right
    view horizontally (a post-production convergence shift), so disparities become d - offset."""
    h, w = pair.left.shape[:2]
    out_w, out_h = size
    win_w = min(w, round(w * window))
    win_h = min(h, round(win_w * out_h / out_w))
    scale = out_w / win_w
    span_x, span_y = w - win_w, h - win_h
    for i in range(frames):
        x0 = _bounce(i * speed_px, span_x)
        y0 = _bounce(i * speed_px * 0.4, span_y)
        yield ViewFrame(
            left=_crop_resize(pair.left, x0, y0, win_w, win_h, size),
            right=_crop_resize(pair.right, x0 - offset_px, y0, win_w, win_h, size),
            disparity=(_crop_resize(pair.disparity, x0, y0, win_w, win_h, size, cv2.INTER_NEAREST)
                       - offset_px) * scale,
        )


def _bounce(position: float, span: float) -> float:
    if span <= 0:
        return 0.0
    period = position % (2 * span)
    return period if period <= span else 2 * span - period


def _crop_resize(
    image: np.ndarray, x0: float, y0: float, w: int, h: int, size: tuple[int, int],
    interpolation: int = cv2.INTER_AREA,
) -> np.ndarray:
    """Sub-pixel crop by an affine warp, so that a fractional pan stays exact."""
    sx, sy = size[0] / w, size[1] / h
    matrix = np.array([[sx, 0, -x0 * sx], [0, sy, -y0 * sy]], np.float32)
    if interpolation == cv2.INTER_AREA:
        interpolation = cv2.INTER_LINEAR if max(sx, sy) >= 1 else cv2.INTER_AREA
    flags = interpolation if interpolation != cv2.INTER_AREA else cv2.INTER_LINEAR
    return cv2.warpAffine(image, matrix, size, flags=flags, borderMode=cv2.BORDER_REFLECT)


def side_by_side(left: np.ndarray, right: np.ndarray, half: bool = True) -> np.ndarray:
    """One SBS frame; half SBS squeezes each view to half its width (as YouTube stores 3D)."""
    if half:
        h, w = left.shape[:2]
        left = cv2.resize(left, (w // 2, h), interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, (w // 2, h), interpolation=cv2.INTER_AREA)
    return np.hstack([left, right])


def encode(path: Path, frames: Iterable[np.ndarray], fps: int = 24, crf: int = 16,
           stereo_mode: str | None = None, gop: int = 12) -> Path:
    """H.264 (libx264) of RGB frames, every `gop`th frame a key frame, in the container the
    suffix names. `stereo_mode` (Matroska only: left_right, right_left, top_bottom,
    bottom_top, ...) declares the stereo packing in the file, as a 3D camera's muxer would."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps))
        stream.pix_fmt = "yuv420p"
        if stereo_mode is not None:
            stream.metadata["stereo_mode"] = stereo_mode
        stream.options = {"crf": str(crf), "g": str(gop), "preset": "veryfast"}
        for rgb in frames:
            if stream.width == 0 or not stream.codec_context.is_open:
                stream.height, stream.width = rgb.shape[:2]
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            container.mux(stream.encode(frame))
        container.mux(stream.encode())
    return path


def title_card(size: tuple[int, int], lines: Iterable[str], background: np.ndarray | None = None,
               scale: float = 2.0) -> np.ndarray:
    """Large white text centred on black, or on a darkened photo."""
    w, h = size
    card = np.zeros((h, w, 3), np.uint8)
    if background is not None:
        card = (cv2.resize(background, size, interpolation=cv2.INTER_AREA) * 0.3).astype(np.uint8)
    lines = list(lines)
    step = int(45 * scale)
    top = h // 2 - step * (len(lines) - 1) // 2
    for i, text in enumerate(lines):
        (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, 3)
        cv2.putText(card, text, ((w - tw) // 2, top + i * step), cv2.FONT_HERSHEY_DUPLEX, scale,
                    (255, 255, 255), 3, cv2.LINE_AA)
    return card


def make_sample(path: Path, fps: int = 24) -> Path:
    """The embedded demo: a half-SBS clip whose shots show each verdict.

    Shot 0: the Middlebury pair, panning (accepted). Then a black stretch (dark), a title card
    in both views (text), and the left view in both halves, a zero baseline (disparity_range).
    """
    pair = Pair.middlebury()
    size = (640, 360)
    views = list(render_views(pair, size, frames=36))
    card = title_card(size, ["WSVD CURATE", "SAMPLE"])
    frames: list[np.ndarray] = [side_by_side(v.left, v.right) for v in views]
    frames += [np.zeros_like(frames[0])] * 20
    frames += [side_by_side(card, card)] * 20
    frames += [side_by_side(v.left, v.left) for v in render_views(pair, size, frames=24)]
    return encode(path, frames, fps)
