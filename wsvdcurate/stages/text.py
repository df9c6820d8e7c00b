"""Text detection for rejecting shots that show large titles or credits.

WSVD drops shots whose middle frame carries a large text title. We only need *where* text is,
not what it says, so only rapidocr's DB text-detection network runs (no angle classifier, no
recogniser), and the shot is judged by the fraction of the frame that detected text covers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

if TYPE_CHECKING:
    from rapidocr import RapidOCR

# rapidocr's own logger is chatty at INFO (model paths, "detection result is empty" warnings
# for every frame without text); only its errors are worth showing in a batch job. RapidOCR
# applies this to its own "RapidOCR" logger only; the root logger is left alone.
_RAPIDOCR_LOG_LEVEL = "error"
# Each worker process runs one inference at a time, so inter-op parallelism buys nothing.
_INTER_OP_THREADS = 1
# The DB network sometimes marks a large smooth object (a cup, a cat's face, a flat-coloured
# frame) as one squat "text" blob covering up to the whole frame; measured blobs were at most
# 1.8:1 (a whole 16:9 frame). Lines of four or more characters measure >= 2.2:1 (a vertical CJK
# column is as elongated the other way), so squat boxes are dropped. The cost: lines of one or
# two characters (<= 1.6:1) are dropped too, and three-character lines sit at 1.96-2.24:1.
MIN_TEXT_LINE_ASPECT = 2.0
# It also marks dense natural texture as one huge "line": over the jungle of the real 360-degree
# clip gvr_android_sdk/congo.mp4 a single 507x209 px box (aspect 2.4) covered 46 % of a 640x360
# view. Title lines measure 0.07-0.10 of the frame's width in height (tests/title_cards.py),
# subtitles and signs less; a line taller than a quarter of the width is no line of text.
MAX_TEXT_LINE_HEIGHT = 0.25  # fraction of the image width


def _rapidocr_params(threads: int, max_side: int) -> dict[str, Any]:
    """Parameters for a detection-only RapidOCR pipeline on CPU onnxruntime."""
    return {
        "Global.use_det": True,
        "Global.use_cls": False,
        "Global.use_rec": False,
        "Global.log_level": _RAPIDOCR_LOG_LEVEL,
        # Downscale large frames once, up front; titles are big, so 960 px is plenty.
        "Global.max_side_len": max_side,
        # rapidocr's default ("min", 736) *upscales* the short side of a 640x360 frame to 736,
        # quadrupling the work; "max" only ever shrinks, like PaddleOCR's own det default.
        "Det.limit_type": "max",
        "Det.limit_side_len": max_side,
        "EngineConfig.onnxruntime.intra_op_num_threads": threads,
        "EngineConfig.onnxruntime.inter_op_num_threads": _INTER_OP_THREADS,
    }


class TextDetector:
    """rapidocr's text *detection* model only (no recognition), loaded once per worker.

    The onnxruntime session is created on first use and dropped when pickled, so a detector can
    be built in a parent process and shipped to workers, each of which loads its own copy.
    """

    def __init__(
        self, *, threads: int = 1, max_side: int = 960, min_aspect: float = MIN_TEXT_LINE_ASPECT,
        max_line_height: float = MAX_TEXT_LINE_HEIGHT,
    ) -> None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        if max_side < 32:  # the DB network works on multiples of 32 px
            raise ValueError(f"max_side must be >= 32, got {max_side}")
        self.threads = threads
        self.max_side = max_side
        self.min_aspect = min_aspect
        self.max_line_height = max_line_height
        self._engine: RapidOCR | None = None

    def __getstate__(self) -> dict[str, Any]:
        # onnxruntime sessions cannot be pickled; the receiving process reloads lazily.
        return {**self.__dict__, "_engine": None}

    def load(self) -> None:
        """Load the model now rather than at the first detection."""
        self._get_engine()

    def _get_engine(self) -> RapidOCR:
        if self._engine is None:
            # Heavy import (onnxruntime, shapely, omegaconf ...) only where detection runs.
            from rapidocr import RapidOCR

            self._engine = RapidOCR(params=_rapidocr_params(self.threads, self.max_side))
        return self._engine

    def boxes(self, image_rgb: np.ndarray) -> list[np.ndarray]:
        """Text-line quadrilaterals, each (4, 2) float32 in `image_rgb` pixel coordinates.

        Boxes squatter than `min_aspect` (long side / short side), or taller than
        `max_line_height` of the image width, are dropped as blob false positives; pass
        min_aspect=0 and max_line_height=inf to get everything the network found.
        """
        _check_rgb(image_rgb)
        # rapidocr passes ndarrays straight to the model, which was trained on BGR (cv2) input.
        image_bgr = np.ascontiguousarray(image_rgb[..., ::-1])
        result = self._get_engine()(image_bgr)
        # With no text, rapidocr returns an empty output object whose boxes are None.
        found = getattr(result, "boxes", None)
        if found is None:
            return []
        quads = [np.asarray(box, dtype=np.float32).reshape(4, 2) for box in found]
        tallest = self.max_line_height * image_rgb.shape[1]
        return [quad for quad, (height, length) in zip(quads, map(_sides, quads), strict=True)
                if _aspect(height, length) >= self.min_aspect and height <= tallest]

    def coverage(self, image_rgb: np.ndarray) -> float:
        """Fraction of the image area covered by the union of detected text boxes."""
        height, width = image_rgb.shape[:2]
        return _union_fraction(self.boxes(image_rgb), height, width)


def text_coverage(image_rgb: np.ndarray, detector: TextDetector) -> float:
    """Fraction of `image_rgb` covered by detected text (0 = none, 1 = all)."""
    return detector.coverage(image_rgb)


def is_title(image_rgb: np.ndarray, detector: TextDetector, threshold: float) -> bool:
    """True when text covers more than `threshold` of the frame (a large title / credits card)."""
    return text_coverage(image_rgb, detector) > threshold


def _sides(quad: np.ndarray) -> tuple[float, float]:
    """(short, long) sides of the quad's minimum-area rectangle: a text line's height and
    length, whatever its rotation."""
    _, (w, h), _ = cv2.minAreaRect(quad)
    short, long = sorted((float(w), float(h)))
    return short, long


def _aspect(short: float, long: float) -> float:
    return float("inf") if short <= 0 else long / short


def _union_fraction(quads: list[np.ndarray], height: int, width: int) -> float:
    """Rasterise the polygons into one mask so that overlapping boxes are counted once."""
    if not quads or height == 0 or width == 0:
        return 0.0
    mask = np.zeros((height, width), dtype=np.uint8)
    for quad in quads:
        # One polygon per call: fillPoly with several polygons fills by crossing parity, which
        # would leave the overlap of two boxes empty.
        cv2.fillPoly(mask, [np.round(quad).astype(np.int32)], color=1)
    return float(np.count_nonzero(mask)) / float(height * width)


def _check_rgb(image: np.ndarray) -> None:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an HxWx3 uint8 RGB image, got {image.shape} {image.dtype}")
