"""Labelled stereo of known origin, made from the native stereo in the shared test data.

Native pairs (`native_pairs`): the ground-truth sets, the motorcycle and aloe pairs, the MPO
photos, the StereoPi captures, the genji native photos and the middle frames of the real stereo
clips, each at the checks' working width. Conversions (`convert`): a pair's left view and a
disparity (its ground truth, the default backend's, or a smoothed one) taken through each way
converters make a second view (SOURCES.md of converted/):

- `forward_stretch`: forward warp by disparity (nearest wins), holes filled by stretching the
  background beside them (generic DIBR);
- `forward_inpaint`: the same, holes inpainted (cv2.inpaint, Telea);
- `forward_texture`: the same, holes filled with the background's own texture beside them
  (mirrored into the hole), as learned inpainting (3d-photo-inpainting, diffusion) fills them;
- `backward_smooth`: a backward warp with a smoothed disparity: texture stretched across the
  depth edges, no occluded band;
- `simple_cues`: a depth from simple cues (lower in the frame is nearer, brighter is nearer),
  backward warped (YouTube's 2011 kind);
- `half_way`: both eyes warped half-way with a smoothed disparity (iw3's default): neither view
  is the original.

The real converters' outputs (`real_converted`) are the genji, iw3 and spatial_maker files.
A module that makes data for the tests, the accuracy figures and the cue weights' training.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from fixtures import SHARED

from wsvdcurate.stages.origin.band import fill_rows

WIDTH = 640  # the stereo checks' working width
SOURCE_WIDTH = 1280  # the widest a pair is kept at for converting (converters work at source size)
WAYS = ("forward_stretch", "forward_inpaint", "forward_texture", "backward_smooth", "simple_cues",
        "half_way")


@dataclass
class Labelled:
    name: str
    left: np.ndarray  # uint8 RGB, WIDTH wide
    right: np.ndarray
    converted: bool
    way: str  # "native", a way of `WAYS`, or the real converter's name
    truth: np.ndarray | None = None  # float32 ground-truth disparity (NaN unknown), natives


def _rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"{path}: missing or unreadable test image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _at_width(image: np.ndarray, width: int = WIDTH) -> tuple[np.ndarray, float]:
    """The image at the working width (never upscaled) and the scale applied."""
    scale = min(1.0, width / image.shape[1])
    if scale == 1.0:
        return image, 1.0
    size = (width, max(2, 2 * round(image.shape[0] * scale / 2)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


def _pfm(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        f.readline()
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.fromfile(f, "<f4" if scale < 0 else ">f4").reshape(h, w)
    return np.flipud(data).astype(np.float32)


def _truth_at(truth: np.ndarray, scale: float, size: tuple[int, int]) -> np.ndarray:
    truth = np.where(np.isfinite(truth) & (truth > 0), truth, np.nan).astype(np.float32)
    return cv2.resize(truth, size, interpolation=cv2.INTER_NEAREST) * scale


def _pair(name: str, left: np.ndarray, right: np.ndarray,
          truth: np.ndarray | None = None) -> Labelled:
    """A native pair at up to SOURCE_WIDTH (`working` takes it to the checks' width)."""
    left_w, scale = _at_width(left, SOURCE_WIDTH)
    right_w, _ = _at_width(right, SOURCE_WIDTH)
    size = (left_w.shape[1], left_w.shape[0])
    gt = _truth_at(truth, scale, size) if truth is not None else None
    return Labelled(name, left_w, right_w, False, "native", gt)


def working(pair: Labelled) -> Labelled:
    """The pair at the checks' working width, as the pipeline sees it."""
    left, scale = _at_width(pair.left)
    right, _ = _at_width(pair.right)
    truth = None
    if pair.truth is not None:
        truth = _truth_at(pair.truth, scale, (left.shape[1], left.shape[0]))
    return Labelled(pair.name, left, right, pair.converted, pair.way, truth)


def _ground_truth_pairs() -> Iterator[Labelled]:
    gt = SHARED / "stereo_gt"
    mb = gt / "MIDDLEBURY_2014/trainingQ/Motorcycle"
    yield _pair("middlebury", _rgb(mb / "im0.png"), _rgb(mb / "im1.png"),
                _pfm(mb / "disp0GT.pfm"))
    kitti = gt / "KITTI_2015/training"
    sparse = cv2.imread(str(kitti / "disp_occ_0/000046_10.png"), cv2.IMREAD_UNCHANGED) / 256.0
    yield _pair("kitti", _rgb(kitti / "image_2/000046_10.png"),
                _rgb(kitti / "image_3/000046_10.png"), sparse.astype(np.float32))
    sf = gt / "SCENE_FLOW"
    yield _pair("flyingthings", _rgb(sf / "RGB_cleanpass/left/A-0032-0006.png"),
                _rgb(sf / "RGB_cleanpass/right/A-0032-0006.png"),
                _pfm(sf / "disparity/left/A-0032-0006.pfm"))
    sk = SHARED / "scikit_image"
    yield _pair("motorcycle", _rgb(sk / "motorcycle_left.png"), _rgb(sk / "motorcycle_right.png"),
                np.load(sk / "motorcycle_disp.npz")["arr_0"])
    seq = SHARED / "flyingthings_seq"
    yield _pair("flyingthings_seq", _rgb(seq / "0000004-imgL.png"), _rgb(seq / "0000004-imgR.png"))


def _photo_pairs() -> Iterator[Labelled]:
    from PIL import Image

    aloe = SHARED / "opencv_aloe_via_xytong"
    yield _pair("aloe", _rgb(aloe / "aloeL.jpg"), _rgb(aloe / "aloeR.jpg"))
    for name in ("sugarshack", "frozenpond"):
        with Image.open(SHARED / "pillow" / f"{name}.mpo") as mpo:
            views = []
            for index in range(2):
                mpo.seek(index)
                views.append(np.asarray(mpo.convert("RGB")))
        yield _pair(name, *views)
    for name in ("photo", "scene_640x240_1"):
        sbs = _rgb(SHARED / "stereopi_tutorial" / f"{name}.png")
        half = sbs.shape[1] // 2
        yield _pair(f"stereopi_{name}", sbs[:, :half], sbs[:, half:2 * half])
    for path in sorted((SHARED / "converted/genji/native").glob("*.jpg")):
        if path.stem == "Meme":  # near-identical halves: maybe not a stereo pair (SOURCES.md)
            continue
        cross = _rgb(path)
        half = cross.shape[1] // 2
        # cross-view order: the left half is the right eye
        yield _pair(f"genji_{path.stem}", cross[:, half:2 * half], cross[:, :half])


# The real clips: file, layout ("sbs" or "tb"), whether each eye is equirectangular (a central
# crop stands for the pipeline's perspective view here). The eye order is the one of the two
# whose left-right check passes more pixels.
CLIPS = (
    ("stereopix_viewer_examples/fox.mp4", "sbs", False),
    ("aframe_stereo_component/MaryOculus.mp4", "sbs", True),
    ("gvr_android_sdk/testRoom1_1080Stereo.mp4", "tb", True),
    ("gvr_android_sdk/congo.mp4", "tb", True),
    ("gvr_android_sdk/iceland0.ts", "tb", True),
    ("stereo4d_website/input_equirect_compressed.mp4", "sbs", True),
)


def clip_frame(path: Path, position: float = 0.5) -> np.ndarray:
    capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or 1
    wanted, frame = int(position * (count - 1)), None
    for _ in range(wanted + 1):  # decode from the start: seeking into some of them fails
        ok, image = capture.read()
        if not ok:
            break
        frame = image
    capture.release()
    if frame is None:
        raise FileNotFoundError(f"{path}: no frame decoded")
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


def clip_views(frame: np.ndarray, layout: str, equirect: bool) -> tuple[np.ndarray, np.ndarray]:
    h, w = frame.shape[:2]
    if layout == "sbs":
        first, second = frame[:, : w // 2], frame[:, w // 2 : 2 * (w // 2)]
    else:
        first, second = frame[: h // 2], frame[h // 2 : 2 * (h // 2)]
    if equirect:  # the middle of the eye: about the 90 degrees around the view direction
        vh, vw = first.shape[:2]
        crop_w = vw // 4 if vw >= 2 * vh else vw // 2
        crop_h = min(vh // 2, crop_w * 9 // 16)
        x0, y0 = (vw - crop_w) // 2, (vh - crop_h) // 2
        first = first[y0:y0 + crop_h, x0:x0 + crop_w]
        second = second[y0:y0 + crop_h, x0:x0 + crop_w]
    return first, second


CLIP_POSITIONS = (0.2, 0.5, 0.8)  # the frames of each clip taken, as a share of its length


def _clip_pairs() -> Iterator[Labelled]:
    for rel, layout, equirect in CLIPS:
        for position in CLIP_POSITIONS:
            first, second = clip_views(clip_frame(SHARED / rel, position), layout, equirect)
            yield _ordered(_pair(f"{Path(rel).stem}@{position:.1f}", first, second))


def _ordered(pair: Labelled) -> Labelled:
    """The pair with its eyes in the order whose left-right check passes more pixels."""
    from wsvdcurate.stages.stereo_checks import compute_disparity

    backend = default_backend()
    small = working(pair)
    forward = compute_disparity(small.left, small.right, backend, 1.0).valid.mean()
    swapped = compute_disparity(small.right, small.left, backend, 1.0).valid.mean()
    if swapped > forward:
        pair.left, pair.right = pair.right, pair.left
    return pair


_BACKEND = {}


def default_backend():
    from wsvdcurate.flow import create_backend
    from wsvdcurate.recipe import Recipe

    if "default" not in _BACKEND:
        _BACKEND["default"] = create_backend(Recipe().flow.backend)
    return _BACKEND["default"]


def native_pairs(clips: bool = True) -> list[Labelled]:
    """Every native pair of the shared data, at up to SOURCE_WIDTH (`working` for the checks')."""
    pairs = [*_ground_truth_pairs(), *_photo_pairs()]
    return [*pairs, *_clip_pairs()] if clips else pairs


# ---- the ways converters make a view ------------------------------------------------------

def dense_disparity(pair: Labelled) -> np.ndarray:
    """The pair's disparity where every pixel has one: its ground truth where dense enough,
    else the default backend's; unknown pixels filled from their row's neighbours."""
    from wsvdcurate.stages.stereo_checks import compute_disparity

    truth = pair.truth
    if truth is None or np.isfinite(truth).mean() < 0.5:
        small = working(pair)
        disp = compute_disparity(small.left, small.right, default_backend(), 1.0)
        measured = np.where(disp.valid, disp.disparity, np.nan).astype(np.float32)
        h, w = pair.left.shape[:2]
        upscaled = cv2.resize(measured, (w, h), interpolation=cv2.INTER_NEAREST)
        truth = upscaled * np.float32(w / small.left.shape[1])
    return _fill_rows(truth)


def _fill_rows(disparity: np.ndarray) -> np.ndarray:
    """NaNs filled as the origin judgement fills an occlusion (`band.fill_rows`)."""
    return fill_rows(disparity.astype(np.float32))


def scaled(disparity: np.ndarray, share_of_width: float) -> np.ndarray:
    """The disparity normalised as converters do: shifted to start at 0 and scaled so that its
    2-98 % range is `share_of_width` of the width."""
    low, high = np.percentile(disparity, (2, 98))
    span = max(high - low, 1e-3)
    d = np.clip((disparity - low) / span, 0, 1.2)
    return (d * share_of_width * disparity.shape[1]).astype(np.float32)


def smoothed(disparity: np.ndarray, sigma_px: float) -> np.ndarray:
    return cv2.GaussianBlur(disparity, (0, 0), sigma_px)


def forward_warp(left: np.ndarray, disparity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The right view by splatting each left pixel to x - d (the nearer, larger d, wins), and
    the mask of the holes (disoccluded, or off the edge)."""
    h, w = disparity.shape
    xs = np.round(np.arange(w)[None, :] - disparity).astype(np.int64)
    order = np.argsort(disparity, axis=None, kind="stable")  # far first: near overwrites
    ys_all = np.repeat(np.arange(h), w)
    xs_src = np.tile(np.arange(w), h)
    ys_o, xs_o = ys_all[order], xs_src[order]
    xt = xs[ys_o, xs_o]
    inside = (xt >= 0) & (xt < w)
    right = np.zeros_like(left)
    hit = np.zeros((h, w), bool)
    right[ys_o[inside], xt[inside]] = left[ys_o[inside], xs_o[inside]]
    hit[ys_o[inside], xt[inside]] = True
    return right, ~hit


def fill_stretch(view: np.ndarray, holes: np.ndarray) -> np.ndarray:
    """Holes filled with the pixel to their right (the background beside a disocclusion in the
    right view), stretched along the row."""
    h, w = holes.shape
    idx = np.where(~holes, np.arange(w)[None, :], w)
    nearest = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]
    idx_l = np.where(~holes, np.arange(w)[None, :], -1)
    before = np.maximum.accumulate(idx_l, axis=1)
    nearest = np.where(nearest < w, nearest, np.clip(before, 0, w - 1))
    rows = np.arange(h)[:, None]
    return view[rows, nearest]


def fill_texture(view: np.ndarray, holes: np.ndarray) -> np.ndarray:
    """Holes filled with the texture to their right mirrored into them: each hole pixel takes
    the pixel as far beyond the hole's right end as it is before it."""
    h, w = holes.shape
    cols = np.arange(w)[None, :]
    idx = np.where(~holes, cols, w)
    end = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]  # first non-hole at or after x
    source = np.where(holes, 2 * end - cols - 1, cols)
    source = np.where((end < w) & (source < w), source, fill_index(holes))
    return view[np.arange(h)[:, None], np.clip(source, 0, w - 1)]


def fill_index(holes: np.ndarray) -> np.ndarray:
    """The column each pixel takes in `fill_stretch` (for holes with nothing to mirror)."""
    w = holes.shape[1]
    idx = np.where(~holes, np.arange(w)[None, :], w)
    nearest = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]
    before = np.maximum.accumulate(np.where(~holes, np.arange(w)[None, :], -1), axis=1)
    return np.where(nearest < w, nearest, np.clip(before, 0, w - 1))


def backward_warp(view: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """view sampled at x + shift (a smooth shift: no holes)."""
    h, w = shift.shape
    xs = np.arange(w, dtype=np.float32)[None, :] + shift
    ys = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    return cv2.remap(view, xs.astype(np.float32), ys, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def simple_cue_depth(left: np.ndarray) -> np.ndarray:
    """Nearness from simple cues: lower in the frame and brighter (blurred luma) is nearer."""
    h, w = left.shape[:2]
    ramp = np.repeat(np.linspace(0, 1, h, dtype=np.float32)[:, None], w, axis=1)
    luma = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255
    return 0.7 * ramp + 0.3 * cv2.GaussianBlur(luma, (0, 0), 3)


def convert(left: np.ndarray, disparity: np.ndarray, way: str, share: float = 0.03,
            rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A converted pair (left, right) made from `left` and a dense disparity, `way` of WAYS;
    the disparity scaled to `share` of the width."""
    if way == "simple_cues":
        disparity = simple_cue_depth(left)
    d = scaled(disparity, share)
    if way in ("forward_stretch", "forward_inpaint", "forward_texture"):
        right, holes = forward_warp(left, d)
        if way == "forward_stretch":
            return left, fill_stretch(right, holes)
        if way == "forward_texture":
            return left, fill_texture(right, holes)
        bgr = cv2.cvtColor(right, cv2.COLOR_RGB2BGR)
        filled = cv2.inpaint(bgr, holes.astype(np.uint8), 3, cv2.INPAINT_TELEA)
        return left, cv2.cvtColor(filled, cv2.COLOR_BGR2RGB)
    smooth = smoothed(d, max(2.0, 0.01 * left.shape[1]))
    if way in ("backward_smooth", "simple_cues"):
        return left, backward_warp(left, smooth)
    if way == "half_way":
        return backward_warp(left, -smooth / 2), backward_warp(left, smooth / 2)
    raise ValueError(f"unknown way {way!r}: one of {', '.join(WAYS)}")


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """An image through JPEG (the converted file is encoded again, as a video would be)."""
    _, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def conversions(natives: list[Labelled], seed: int = 0) -> list[Labelled]:
    """Every native pair converted every way, at a random JPEG quality (75-95) and a random
    share of the width: 1-4 % (converters' range) or about the pair's own range (so that the
    range alone cannot tell a conversion from its native); the disparity the ground truth or
    the default backend's."""
    rng = np.random.default_rng(seed)
    out = []
    for pair in natives:
        disparity = dense_disparity(pair)
        low, high = np.percentile(disparity, (2, 98))
        own = float(np.clip((high - low) / disparity.shape[1], 0.005, 0.08))
        for way in WAYS:
            share = (float(rng.uniform(0.01, 0.04)) if rng.random() < 0.5
                     else own * float(rng.uniform(0.7, 1.3)))
            quality = int(rng.integers(75, 96))
            left, right = convert(pair.left, disparity, way, share, rng)
            made = Labelled(f"{pair.name}/{way}", jpeg(left, quality), jpeg(right, quality),
                            True, way)
            out.append(working(made))
    return out


# ---- the real converters' outputs -----------------------------------------------------------

def real_converted() -> list[Labelled]:
    """The genji (3d-photo-inpainting), spatial_maker (Depth Anything V2) and iw3 outputs."""
    base = SHARED / "converted"
    out = []
    for path in sorted((base / "genji/converted").glob("*.png")):
        cross = _rgb(path)
        half = cross.shape[1] // 2
        left, _ = _at_width(cross[:, half:2 * half])
        right, _ = _at_width(cross[:, :half])
        out.append(Labelled(f"genji_{path.stem}", left, right, True, "3d-photo-inpainting"))
    for path in sorted((base / "spatial_maker").glob("*.jpg")):
        sbs = _rgb(path)
        half = sbs.shape[1] // 2
        left, _ = _at_width(sbs[:, :half])
        right, _ = _at_width(sbs[:, half:2 * half])
        out.append(Labelled(f"spatial_maker_{path.stem}", left, right, True, "depth-anything"))
    for stem in ("easy", "normal"):
        out.append(Labelled(f"iw3_{stem}", _rgb(base / f"iw3_poc/{stem}_L.png"),
                            _rgb(base / f"iw3_poc/{stem}_R.png"), True, "iw3"))
    return out
