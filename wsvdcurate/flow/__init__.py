"""Optical-flow backends behind one protocol, looked up by name.

`flow(a, b)` takes two RGB uint8 images of one size and returns float32 (H, W, 2) = (u, v) in
pixels with a(x, y) ≈ b(x + u, y + v). Backends import their heavy dependencies lazily, in their
constructor, so that listing or naming one costs nothing.
"""

from __future__ import annotations

from typing import Any

from .base import FlowBackend, StereoMatch, pixel_grid, stereo_flows, stereo_match

__all__ = ["FlowBackend", "StereoMatch", "UnknownBackendError", "create_backend", "pixel_grid",
           "stereo_flows", "stereo_match"]


class UnknownBackendError(ValueError):
    pass


def create_backend(spec: str, *, threads: int = 1, **options: Any) -> FlowBackend:
    """A backend from its name: `sgbm` (OpenCV semi-global stereo matching, for rectified view
    pairs), `dis` (OpenCV DIS optical flow) or `onnx:PATH` (any ONNX flow or stereo model)."""
    name, _, argument = spec.partition(":")
    if name == "sgbm":
        from .sgbm import SgbmStereo

        return SgbmStereo(**options)
    if name == "dis":
        from .dis import DisFlow

        return DisFlow(**options)
    if name == "onnx":
        if not argument:
            raise UnknownBackendError("the onnx backend needs a model file: use onnx:PATH")
        from .onnx import OnnxFlow

        return OnnxFlow(argument, threads=threads, **options)
    raise UnknownBackendError(
        f"unknown flow backend {spec!r}: use 'sgbm', 'dis' or 'onnx:PATH' (a .onnx flow or "
        "stereo model)"
    )
