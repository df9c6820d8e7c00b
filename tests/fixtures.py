"""Test videos made from real content. Each builder says how its clip was made."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import skimage.data as skdata

from wsvdcurate.sample import Pair, encode, render_views, side_by_side, title_card

# The real clips and ground-truth pairs, outside the repository: WSVD_TEST_DATA, else the
# shared/data/real folder beside the checkout. Tests that need them skip with NO_TEST_DATA when it
# is absent (the run's last line counts them); WSVD_REQUIRE_TEST_DATA=1 (CI) fails the run instead.
DEFAULT_TEST_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
SHARED = Path(os.environ.get("WSVD_TEST_DATA") or DEFAULT_TEST_DATA)
NO_TEST_DATA = "real test data not found"


def require_test_data(path: Path = SHARED) -> Path:
    """`path` (inside the test data), or the test skipped with the reason the run counts."""
    import pytest

    if not path.exists():
        pytest.skip(f"{NO_TEST_DATA} at {path}")
    return path
VIEW = (640, 360)


def rgb(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 3 else np.dstack([image] * 3)


def photo_pair(image: np.ndarray) -> Pair:
    """A mono photo as a 'pair' (both views the same), to pan over like the stereo pair."""
    image = rgb(image)
    return Pair(image, image, np.zeros(image.shape[:2], np.float32))


def pan(image: np.ndarray, frames: int, size: tuple[int, int] = VIEW, speed: float = 10.0):
    """A camera panning over a photograph: the left view of `render_views` on a mono pair."""
    return [v.left for v in render_views(photo_pair(image), size, frames, speed_px=speed)]


def middlebury_sbs(path: Path, frames: int = 30, half: bool = True, offset_px: float = 0.0,
                   vertical_px: float = 0.0, size: tuple[int, int] = VIEW) -> Path:
    """Middlebury motorcycle pair panned (camera motion), side by side, H.264; views of `size`
    before a half SBS squeezes them (their ground truth: `render_views(Pair.middlebury(), size,
    frames, offset_px=offset_px)`). `offset_px` shifts the right view (convergence),
    `vertical_px` shifts it down (bad rig)."""
    out = []
    for v in render_views(Pair.middlebury(), size, frames, offset_px=offset_px):
        right = v.right
        if vertical_px:
            m = np.float32([[1, 0, 0], [0, 1, vertical_px]])
            right = cv2.warpAffine(right, m, size, borderMode=cv2.BORDER_REFLECT)
        out.append(side_by_side(v.left, right, half=half))
    return encode(path, out)


def middlebury_top_bottom(path: Path, frames: int = 24, half: bool = False,
                          size: tuple[int, int] = VIEW) -> Path:
    """Middlebury pair panned, left view on top of the right view; half squeezes each view to
    half its height (half top-bottom). Ground truth as for `middlebury_sbs`."""
    out = []
    for v in render_views(Pair.middlebury(), size, frames):
        left, right = v.left, v.right
        if half:
            squeezed = (size[0], size[1] // 2)
            left = cv2.resize(left, squeezed, interpolation=cv2.INTER_AREA)
            right = cv2.resize(right, squeezed, interpolation=cv2.INTER_AREA)
        out.append(np.vstack([left, right]))
    return encode(path, out)


def middlebury_anaglyph(path: Path, frames: int = 24) -> Path:
    """Red-cyan colour anaglyph of the panned Middlebury pair: R from left, G and B from right."""
    return encode(path, [np.dstack([v.left[..., 0], v.right[..., 1], v.right[..., 2]])
                         for v in render_views(Pair.middlebury(), (1280, 720), frames)])


def mono_video(path: Path, image: np.ndarray, frames: int = 24, size=(1280, 720)) -> Path:
    """A mono camera panning over one real photograph, at a 16:9 frame size."""
    return encode(path, pan(image, frames, size))


def brick_wall(path: Path, frames: int = 24) -> Path:
    """Mono footage of repetitive texture: a pan over scikit-image's brick-wall photograph.
    (Not tiled: tiling would put pixel-identical copies in both halves, a zero-baseline pair.)"""
    return encode(path, pan(skdata.brick(), frames, (1280, 720), 6.0))


# Shot layout of `cuts_video`: (content, frames). Boundaries fall at the cumulative sums.
CUTS_LAYOUT = (("moto", 30), ("black", 20), ("title", 20), ("moto_offset", 30), ("same", 24))


def cuts_video(path: Path, size: tuple[int, int] = VIEW) -> tuple[Path, list[int]]:
    """Half-SBS clip with hard cuts between real-content shots: the Middlebury pan, a black
    stretch, a title card in both views, the pair with a convergence offset (negative
    disparities) starting elsewhere, and the same view in both halves (zero baseline); views of
    `size` before the squeeze. Returns the path and the true cut frames."""
    pair = Pair.middlebury()
    card = title_card(size, ["THE END", "OF PART ONE"], background=rgb(skdata.coffee()),
                      scale=2.0 * size[0] / VIEW[0])
    makers = {
        "moto": lambda n: [side_by_side(v.left, v.right) for v in render_views(pair, size, n)],
        "black": lambda n: [np.zeros((size[1], size[0], 3), np.uint8)] * n,
        "title": lambda n: [side_by_side(card, card)] * n,
        "moto_offset": lambda n: [side_by_side(v.left, v.right) for v in
                                  render_views(pair, size, n, offset_px=30.0)],
        "same": lambda n: [side_by_side(f, f) for f in pan(skdata.astronaut(), n, size)],
    }
    frames, cuts = [], []
    for name, count in CUTS_LAYOUT:
        if frames:
            cuts.append(len(frames))
        frames += makers[name](count)
    return encode(path, frames), cuts


# ------------------------------------------------------------------ stereo pairs with ground truth

STEREO_GT = SHARED / "stereo_gt"


def read_pfm(path: Path) -> np.ndarray:
    """A PFM image as float32, top row first (the format stores rows bottom-up; a negative
    scale means little-endian)."""
    with open(path, "rb") as f:
        kind = f.readline().strip()
        dims = f.readline().split()
        while len(dims) < 2:
            dims += f.readline().split()
        width, height = int(dims[0]), int(dims[1])
        scale = float(f.readline())
        data = np.frombuffer(f.read(), ("<" if scale < 0 else ">") + "f4")
    channels = 3 if kind == b"PF" else 1
    return data[: width * height * channels].reshape(height, width, channels)[::-1].squeeze()


def _read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _known(disparity: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(disparity), disparity, np.nan).astype(np.float32)


def stereo_gt_pair(name: str) -> tuple[Pair, np.ndarray | None]:
    """A rectified pair of `stereo_gt/` with its left ground truth (NaN where unknown) and, where
    the set has one, the mask of left pixels the right view also sees."""
    if name == "flyingthings":
        base, frame = STEREO_GT / "SCENE_FLOW", "A-0032-0006"
        occluded = cv2.imread(str(base / "occlusion" / "left" / f"{frame}.png"),
                              cv2.IMREAD_UNCHANGED) > 0
        return Pair(_read_rgb(base / "RGB_cleanpass" / "left" / f"{frame}.png"),
                    _read_rgb(base / "RGB_cleanpass" / "right" / f"{frame}.png"),
                    _known(read_pfm(base / "disparity" / "left" / f"{frame}.pfm"))), ~occluded
    if name == "middlebury":
        base = STEREO_GT / "MIDDLEBURY_2014" / "trainingQ" / "Motorcycle"
        visible = cv2.imread(str(base / "mask0nocc.png"), cv2.IMREAD_GRAYSCALE) == 255
        return Pair(_read_rgb(base / "im0.png"), _read_rgb(base / "im1.png"),
                    _known(read_pfm(base / "disp0GT.pfm"))), visible
    if name == "kitti":
        base = STEREO_GT / "KITTI_2015" / "training"
        raw = cv2.imread(str(base / "disp_occ_0" / "000046_10.png"), cv2.IMREAD_UNCHANGED)
        disparity = np.where(raw > 0, raw / 256, np.nan).astype(np.float32)
        return Pair(_read_rgb(base / "image_2" / "000046_10.png"),
                    _read_rgb(base / "image_3" / "000046_10.png"), disparity), None
    raise ValueError(f"unknown stereo_gt pair {name!r}")


def reencode(source: Path, path: Path, codec: str, first_pts: int = 0, b_frames: int = 0,
             size: tuple[int, int] = (640, 360)) -> Path:
    """`source`'s frames re-encoded at `size` with `codec` into the container the suffix names,
    the first frame's pts `first_pts` (in frames), with up to `b_frames` B-frames.

    MPEG-4 Part 2 ("mpeg4") with B-frames in an AVI is the real case of a first frame with pts 1:
    AVI stores no timestamps, FFmpeg derives them from the decoder delay, and the stream's
    start_time stays 0. An MKV keeps `first_pts` as an offset, its start_time with it.
    """
    from fractions import Fraction

    import av

    from wsvdcurate.video import decode_frames, probe

    rate = Fraction(probe(source).fps).limit_denominator(1001)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=rate)
        stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
        stream.codec_context.max_b_frames = b_frames
        stream.time_base = 1 / rate
        for index, rgb in decode_frames(source, size):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts, frame.time_base = index + first_pts, 1 / rate
            container.mux(stream.encode(frame))
        container.mux(stream.encode())
    return path


FLYINGTHINGS_SEQ = SHARED / "flyingthings_seq"


def flyingthings_seq_clip(path: Path, layout: str = "sbs", repeat: int = 2) -> Path:
    """The 9 rectified FlyingThings3D stereo frames (960x540 a view, disparities up to ~100 px,
    strong motion) as a half-SBS (`sbs`) or half top-bottom (`top_bottom`) H.264 clip of
    960x540, each frame held `repeat` times."""
    frames = []
    for i in range(9):
        left, right = (_read_rgb(FLYINGTHINGS_SEQ / f"{i:07d}-img{eye}.png") for eye in "LR")
        h, w = left.shape[:2]
        size = (w // 2, h) if layout == "sbs" else (w, h // 2)
        halves = [cv2.resize(v, size, interpolation=cv2.INTER_AREA) for v in (left, right)]
        frames += [np.hstack(halves) if layout == "sbs" else np.vstack(halves)] * repeat
    return encode(path, frames)


def equirect_eye(view: np.ndarray, fov_deg: float, size: tuple[int, int], lon_span: float,
                 filler: np.ndarray) -> np.ndarray:
    """A perspective view (pinhole, `fov_deg` wide, looking at the panorama's centre) drawn into
    an equirectangular eye of `size` spanning `lon_span` degrees by 180, over `filler` (what the
    view does not cover), the inverse of the mapping `wsvdcurate` reprojects with."""
    width, height = size
    h, w = view.shape[:2]
    focal = w / 2 / np.tan(np.radians(fov_deg) / 2)
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    lon = ((xs + 0.5) / width - 0.5) * np.radians(lon_span)
    lat = ((ys + 0.5) / height - 0.5) * np.pi
    ray = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], -1)
    ahead = ray[..., 2] > 1e-6
    z = np.where(ahead, ray[..., 2], 1.0)
    map_x = np.where(ahead, focal * ray[..., 0] / z + (w - 1) / 2, -1e4).astype(np.float32)
    map_y = np.where(ahead, focal * ray[..., 1] / z + (h - 1) / 2, -1e4).astype(np.float32)
    drawn = cv2.remap(view, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    inside = cv2.remap(np.ones(view.shape[:2], np.uint8), map_x, map_y, cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT).astype(bool)
    back = cv2.resize(filler, size, interpolation=cv2.INTER_AREA)
    return np.where(inside[..., None], drawn, back)
