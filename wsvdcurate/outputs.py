"""Writers for the per-frame payloads. Every write goes to a temporary name and is renamed."""

from __future__ import annotations

import errno
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

DISPARITY_CHANNELS = ("disparity", "vertical", "valid")
DISPARITY_CONVENTION = (
    "d = x_left - x_right = -u of flow(left, right); px at working resolution: x "
    "wsvd:disparity_stored_px_per_px for stored (squeezed) source px, x "
    "wsvd:disparity_display_px_per_px for display (un-squeezed) source px"
)
_JPEG_QUALITY = 95
_OIIO = {"threads": 0, "applied": False}  # 0: OpenImageIO's default (one per core)


def set_threads(threads: int) -> None:
    """Threads OpenImageIO and OpenEXR may use in this process (for conversion, compression)."""
    _OIIO["threads"], _OIIO["applied"] = max(0, threads), False


def _oiio() -> Any:
    """OpenImageIO, with this process's thread settings applied."""
    import OpenImageIO as oiio  # heavy; only workers that write frames need it

    if not _OIIO["applied"]:
        oiio.attribute("threads", _OIIO["threads"])
        oiio.attribute("exr_threads", _OIIO["threads"])
        _OIIO["applied"] = True
    return oiio


def _temporary(path: Path) -> Path:
    # Keep the extension last: OpenImageIO and OpenCV pick the format from it.
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def write_exr(
    path: Path, channels: Mapping[str, np.ndarray], attributes: Mapping[str, str | float | int],
    compression: str = "zip", pixel_type: str = "float",
) -> None:
    """An EXR of `pixel_type` ("float" or "half") with the named channels (each (H, W)) and
    string/number attributes."""
    oiio = _oiio()

    names = tuple(channels)
    pixels = np.ascontiguousarray(np.stack([channels[n] for n in names], axis=-1), np.float32)
    height, width = pixels.shape[:2]
    stored = {"float": oiio.FLOAT, "half": oiio.HALF}[pixel_type]
    spec = oiio.ImageSpec(width, height, len(names), stored)  # OpenImageIO converts on write
    spec.channelnames = names
    spec.attribute("compression", compression)
    for key, value in attributes.items():
        spec.attribute(key, value)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    out = oiio.ImageOutput.create(str(tmp))
    if out is None or not out.open(str(tmp), spec) or not out.write_image(pixels):
        message = oiio.geterror() if out is None else out.geterror()
        tmp.unlink(missing_ok=True)
        raise OSError(errno.EIO, f"OpenImageIO: {message}", str(path))
    out.close()
    os.replace(tmp, path)


def read_exr(path: Path) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Channels by name and the attributes of an EXR written by write_exr."""
    oiio = _oiio()

    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise OSError(f"cannot read {path}: {oiio.geterror()}")
    spec = image.spec()
    pixels = image.read_image(oiio.FLOAT)
    image.close()
    channels = {name: pixels[..., i] for i, name in enumerate(spec.channelnames)}
    attributes = {a.name: a.value for a in spec.extra_attribs}
    return channels, attributes


def write_image(path: Path, rgb: np.ndarray) -> None:
    """The view as JPEG (q95) or PNG, by the path's extension."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    params = [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY] if path.suffix == ".jpg" else []
    if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
        raise OSError(errno.EIO, "OpenCV could not write the image", str(path))
    os.replace(tmp, path)
