"""OpenCV's DIS optical flow, the default backend: nothing to download, fast on a CPU."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class DisFlow:
    """DIS on grey images, with every tunable setting recorded in the provenance.

    The preset's settings are kept unless an option overrides them; OpenCV picks the coarsest
    pyramid level from the image size. Middlebury disparities up to 8 % of the width are found
    (tests/test_disparity.py).
    """

    BACKEND_NAME = "dis"

    def __init__(
        self,
        preset: str = "medium",
        patch_size: int | None = None,
        patch_stride: int | None = None,
        refinement_iterations: int | None = None,
        finest_scale: int | None = None,
    ) -> None:
        if preset not in _PRESETS:
            raise ValueError(f"unknown DIS preset {preset!r}: use one of {sorted(_PRESETS)}")
        self._dis = cv2.DISOpticalFlow.create(_PRESETS[preset])
        self._dis.setUseSpatialPropagation(True)
        if patch_size is not None:
            self._dis.setPatchSize(patch_size)
        if patch_stride is not None:
            self._dis.setPatchStride(patch_stride)
        if refinement_iterations is not None:
            self._dis.setVariationalRefinementIterations(refinement_iterations)
        if finest_scale is not None:
            self._dis.setFinestScale(finest_scale)
        self._options = {
            "preset": preset,
            "patch_size": self._dis.getPatchSize(),
            "patch_stride": self._dis.getPatchStride(),
            "refinement_iterations": self._dis.getVariationalRefinementIterations(),
            "finest_scale": self._dis.getFinestScale(),
        }

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if a.shape != b.shape:
            raise ValueError(f"flow needs two images of one size, got {a.shape} and {b.shape}")
        gray_a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) if a.ndim == 3 else a
        gray_b = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY) if b.ndim == 3 else b
        return self._dis.calc(gray_a, gray_b, None)

    def flow_many(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        return [self.flow(a, b) for a, b in pairs]

    def provenance(self) -> dict[str, Any]:
        return {"backend": self.BACKEND_NAME, "opencv": cv2.__version__, "options": self._options}
