"""Stereo-format detection: side-by-side, top-bottom, red-cyan anaglyph or mono.

Comparing the two halves by MSE (the paper's first test) is not enough: the halves of real stereo
with a large disparity and a convergence shift can differ more than the halves of a mono frame.
What does hold is that the two views of a stereo frame match *point to point* with a common
vertical offset and a locally smooth horizontal disparity. We test exactly that with feature
matches; Lowe's ratio test discards the ambiguous matches that repetitive mono texture (brick,
tiles, text) produces, and the smoothness test discards the chance matches that survive it.
An anaglyph is a stereo pair hidden in the colour channels: the red channel's edges sit at a
horizontal offset from the cyan channels' edges, where in natural images they coincide.

A file that declares its packing (MP4 st3d, Matroska StereoMode, a frame-packing SEI) is taken
at its word for side-by-side and top-bottom, eye order included; its frames are still scored,
so a mis-tagged file shows in the scores, and its shots still face the stereo checks. A declared
spherical projection fixes each view's display aspect (2:1 for equirectangular, 1:1 for VR180's
half-equirectangular) where the aspect heuristic would guess.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..manifest import ContainerStereo, Format, Layout
from ..recipe import StereoFormatConfig
from ..video import SIDE_BY_SIDE, split_views
from .rectify import level_matches

PACKED_LABELS = ("sbs", "top_bottom")  # the layouts that the frames' content can tell
# A multiview stream (MV-HEVC) codes both eyes; decoded, they are packed side by side at full
# width (video.py), so it is stereo by construction and never a content guess.
STEREO_LABELS = (*PACKED_LABELS, "multiview")
_ORB_FEATURES = 1500
_MIN_MATCHES = 8
_NEIGHBOURS = 5
_ANAGLYPH_WIDTH = 480  # anaglyph_max_shift_px is stated at this width
_ANAGLYPH_WINDOW = 15
# Display aspect (w/h) of one view in a declared projection.
_PROJECTION_ASPECT = {"equirectangular": 2.0, "half_equirectangular": 1.0}


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def coherent_match_fraction(a: np.ndarray, b: np.ndarray, cfg: StereoFormatConfig) -> float:
    """Fraction of keypoints matching unambiguously across a/b as a stereo pair would."""
    matches = coherent_matches(a, b, cfg)
    return float(len(matches.dx) / matches.keypoints) if matches.keypoints else 0.0


@dataclass(frozen=True)
class SparseMatches:
    """The keypoint matches of a view pair that behave as stereo matches do: level (a common
    vertical offset) and locally coherent in x. `dx` = x_b - x_a (px), `points` their x, y in a;
    `keypoints` the smaller of the two views' keypoint counts (0: too few to match)."""

    points: np.ndarray
    dx: np.ndarray
    keypoints: int


def coherent_matches(a: np.ndarray, b: np.ndarray, cfg: StereoFormatConfig) -> SparseMatches:
    """ORB matches of a and b that pass Lowe's ratio test, lie level with the others (as one
    rig, rolled or scaled a little, levels them: `rectify.level_matches`) and agree with their
    neighbours' horizontal offset (the format test; also how far apart a pair's
    views are, for a matcher that needs its range beforehand)."""
    none = SparseMatches(np.empty((0, 2), np.float32), np.empty(0, np.float32), 0)
    orb = cv2.ORB_create(nfeatures=_ORB_FEATURES, fastThreshold=10)
    keys_a, desc_a = orb.detectAndCompute(_gray(a), None)
    keys_b, desc_b = orb.detectAndCompute(_gray(b), None)
    if desc_a is None or desc_b is None or min(len(keys_a), len(keys_b)) < _MIN_MATCHES:
        return none
    keypoints = min(len(keys_a), len(keys_b))
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(desc_a, desc_b, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < cfg.ratio_test * p[1].distance]
    if len(good) < _MIN_MATCHES:
        return SparseMatches(none.points, none.dx, keypoints)
    pa = np.array([keys_a[m.queryIdx].pt for m in good], np.float32)
    pb = np.array([keys_b[m.trainIdx].pt for m in good], np.float32)
    dx = pb[:, 0] - pa[:, 0]
    size = (a.shape[1], a.shape[0])
    level = level_matches(pa, pb, size, cfg.vertical_tolerance_px, cfg.level_max_roll_deg,
                          cfg.level_max_scale)
    if level.sum() < _MIN_MATCHES:
        return SparseMatches(none.points, none.dx, keypoints)
    pa, dx = pa[level], dx[level]
    _, neighbours = cKDTree(pa).query(pa, k=min(_NEIGHBOURS + 1, len(pa)))
    local_dx = np.median(dx[neighbours[:, 1:]], axis=1)
    coherent = np.abs(local_dx - dx) <= cfg.coherence_px
    return SparseMatches(pa[coherent], dx[coherent], keypoints)


def display_views(frame: np.ndarray, label: str,
                  cfg: StereoFormatConfig) -> tuple[np.ndarray, np.ndarray]:
    """The two halves of a frame for `label`, un-squeezed to display aspect where the aspect says
    they are squeezed (as `layout_for` decides): ORB's descriptors are not invariant to a 2x
    squeeze, and on large disparities the squeezed halves of half SBS matched a third fewer
    keypoints (FlyingThings as half SBS: 0.085 against 0.138)."""
    a, b = split_views(frame, label)
    layout = _aspect_layout(label, frame.shape[1], frame.shape[0], cfg)
    if not layout.half:
        return a, b
    h, w = a.shape[:2]
    size = (round(w * layout.squeeze_x), round(h * layout.squeeze_y))
    return (cv2.resize(a, size, interpolation=cv2.INTER_LINEAR),
            cv2.resize(b, size, interpolation=cv2.INTER_LINEAR))


def anaglyph_score(image: np.ndarray, cfg: StereoFormatConfig) -> float:
    """Share of textured pixels whose red edges match the cyan edges only at a horizontal shift."""
    h, w = image.shape[:2]
    scale = _ANAGLYPH_WIDTH / w
    small = cv2.resize(image, (_ANAGLYPH_WIDTH, max(8, round(h * scale))), cv2.INTER_AREA)
    small = small.astype(np.float32)
    red = cv2.Sobel(small[..., 0], cv2.CV_32F, 1, 0)
    cyan = cv2.Sobel((small[..., 1] + small[..., 2]) / 2, cv2.CV_32F, 1, 0)

    def box(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, -1, (_ANAGLYPH_WINDOW, _ANAGLYPH_WINDOW))

    energy = box(red * red)
    best = np.full(red.shape, -1.0, np.float32)
    best_shift = np.zeros(red.shape, np.int32)
    at_zero = best
    for shift in range(-cfg.anaglyph_max_shift_px, cfg.anaglyph_max_shift_px + 1):
        shifted = np.roll(cyan, shift, axis=1)
        ncc = box(red * shifted) / np.sqrt(energy * box(shifted * shifted) + 1e-6)
        if shift == 0:
            at_zero = ncc
        # Keep the first shift of the highest score, as best[ncc > best] = ncc[...] would:
        # numpy's boolean indexing took a third of what each shift costs here.
        better = ncc > best
        cv2.copyTo(np.full_like(best_shift, shift), better.view(np.uint8), best_shift)
        best = np.fmax(best, ncc)  # fmax: a NaN score never wins
    margin = cfg.anaglyph_max_shift_px
    textured = energy > max(100.0, float(np.median(energy)))
    textured[:, :margin] = textured[:, -margin:] = False
    offset = textured & (np.abs(best_shift) >= 2) & (best > 0.5) & (best - at_zero > 0.2)
    aligned = textured & (np.abs(best_shift) < 2) & (at_zero > 0.5)
    decided = offset.sum() + aligned.sum()
    return float(offset.sum() / decided) if decided else 0.0


def layout_for(
    label: str, width: int, height: int, cfg: StereoFormatConfig,
    container: ContainerStereo | None = None,
) -> Layout:
    """Half or full: a side-by-side view much narrower than wide screens is squeezed 2x, unless
    the container's projection says what each view's aspect is."""
    aspect = _PROJECTION_ASPECT.get(container.projection or "") if container else None
    right_first = bool(container and container.packing == label and container.right_first)
    if label in STEREO_LABELS and aspect is not None:
        view_w, view_h = (width // 2, height) if label in SIDE_BY_SIDE else (width, height // 2)
        stored = view_w / view_h
        squeeze_x, squeeze_y = max(1.0, aspect / stored), max(1.0, stored / aspect)
        return Layout(half=max(squeeze_x, squeeze_y) > 1.01, squeeze_x=round(squeeze_x, 4),
                      squeeze_y=round(squeeze_y, 4), view_width=view_w, view_height=view_h,
                      right_first=right_first)
    layout = _aspect_layout(label, width, height, cfg)
    layout.right_first = right_first
    return layout


def _aspect_layout(label: str, width: int, height: int, cfg: StereoFormatConfig) -> Layout:
    if label == "sbs":
        view_w, view_h = width // 2, height
        half = view_w / view_h < cfg.half_max_view_aspect
        return Layout(half=half, squeeze_x=2.0 if half else 1.0, view_width=view_w,
                      view_height=view_h)
    if label == "top_bottom":
        view_w, view_h = width, height // 2
        half = view_w / view_h > cfg.half_min_view_aspect_tb
        return Layout(half=half, squeeze_y=2.0 if half else 1.0, view_width=view_w,
                      view_height=view_h)
    if label == "multiview":  # two coded views, each whole
        return Layout(half=False, view_width=width // 2, view_height=height)
    return Layout(view_width=width, view_height=height)


def declared_label(container: ContainerStereo | None, cfg: StereoFormatConfig) -> str | None:
    """The stereo label the container declares, if the recipe trusts it; two coded views are
    stereo whatever the recipe says of containers (only their eye order is metadata)."""
    if container is not None and container.packing == "multiview":
        return "multiview"
    if cfg.use_container and container is not None and container.packing in PACKED_LABELS:
        return container.packing
    return None


def sample_scores(frame: np.ndarray, cfg: StereoFormatConfig) -> dict[str, float]:
    """One sampled frame's score for each packed layout (RGB, whole frame, at analysis size):
    its halves' coherent match fraction each way. Its anaglyph score is `anaglyph_score`,
    needed only where no packed layout is stereo (`packed_stereo`)."""
    return {label: coherent_match_fraction(*display_views(frame, label, cfg), cfg)
            for label in PACKED_LABELS}


def packed_stereo(scored: Sequence[dict[str, float]], cfg: StereoFormatConfig) -> bool:
    """Whether the samples' scores make the video a packed layout (`detect_format`): then no
    anaglyph score could change its label, and none is computed."""
    return bool(scored) and max(float(np.median([s[k] for s in scored]))
                                for k in PACKED_LABELS) >= cfg.min_stereo_score


def detect_format(
    samples: Sequence[np.ndarray], width: int, height: int, cfg: StereoFormatConfig,
    container: ContainerStereo | None = None,
    scored: Sequence[dict[str, float]] | None = None,
    score_anaglyph: Callable[[Sequence[np.ndarray]], list[float]] | None = None,
) -> Format:
    """Label a video from frames sampled across it (RGB, whole frame, at analysis size), or
    from what its container declares; `scored`: the samples' `sample_scores`, where the caller
    has them already.

    The samples' anaglyph scores are computed only where no packed layout is stereo
    (`packed_stereo`): a packed layout that passes is the label whatever they say, so the
    result has none then. `score_anaglyph`: how a list of samples gets them (by default one
    after another; the pipeline's runs on a thread per core)."""
    if scored is None:
        scored = [sample_scores(frame, cfg) for frame in samples]
    packed = packed_stereo(scored, cfg)
    if not packed and not all("anaglyph" in s for s in scored):
        anaglyph = (score_anaglyph or (lambda frames: [anaglyph_score(f, cfg) for f in frames])
                    )(samples)
        scored = [{**s, "anaglyph": a} for s, a in zip(scored, anaglyph, strict=True)]
    keys = PACKED_LABELS if packed else (*PACKED_LABELS, "anaglyph")
    scores = {k: float(np.median([s[k] for s in scored])) if scored else 0.0 for k in keys}
    stereo = max(PACKED_LABELS, key=lambda k: scores[k])
    if scores[stereo] >= cfg.min_stereo_score:
        label = stereo
        confidence = _confidence(scores[stereo], cfg.min_stereo_score)
    elif scores["anaglyph"] >= cfg.min_anaglyph_score:
        label = "anaglyph"
        confidence = _confidence(scores["anaglyph"], cfg.min_anaglyph_score)
    else:
        label, confidence = "mono", 0.0
    # How close the best non-mono label came to its threshold, 1 = at it.
    nearest = min(1.0, max(scores[stereo] / cfg.min_stereo_score,
                           scores.get("anaglyph", 0.0) / cfg.min_anaglyph_score))
    if label == "mono":
        confidence = 1.0 - nearest
    scores["mono"] = 1.0 - nearest
    declared = declared_label(container, cfg)
    if declared is not None:
        label, confidence = declared, 1.0
    elif container is not None and container.packing == "h264_mvc":
        label, confidence = "mono", 1.0  # only its base view decodes: one view, whatever it shows
    return Format(
        label=label, confidence=round(confidence, 4),
        scores={k: round(v, 4) for k, v in scores.items()},
        layout=layout_for(label, width, height, cfg, container if cfg.use_container else None),
        frames_sampled=len(samples),
        source="container" if declared is not None else "content", container=container,
    )


def _confidence(score: float, threshold: float) -> float:
    """0 at the threshold, 1 at twice the threshold or more."""
    return float(np.clip((score - threshold) / threshold, 0.0, 1.0))
