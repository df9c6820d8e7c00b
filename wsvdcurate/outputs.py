"""The per-frame payloads' codecs: EXR through OpenEXR's own bindings (read through OpenImageIO),
the view as JPEG or PNG through OpenCV.

They write to the path they are given; `out.OutStore` gives them a temporary one and puts it in
place (`put_exr`, `put_image`).

The EXR is written with OpenEXR's bindings rather than OpenImageIO: the same file (channels,
attributes, compression and pixels; tests/test_exr_writer.py reads both back), for about 15
CPU ms a 640x360 four-channel half frame where OpenImageIO took 25-30: the channels go in as
planes already converted to half (numpy rounds as OpenImageIO does), where OpenImageIO
converted and de-interleaved them scanline by scanline. A compression name OpenEXR's
bindings do not take (a level, "zip:6") is written through OpenImageIO as before.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

DISPARITY_CHANNELS = ("disparity", "vertical", "valid", "matched")
DISPARITY_CONVENTION = (
    "d = x_left - x_right = -u of flow(left, right); px at working resolution: x "
    "wsvd:disparity_stored_px_per_px for stored (squeezed) source px, x "
    "wsvd:disparity_display_px_per_px for display (un-squeezed) source px"
)
_JPEG_QUALITY = 95
_OIIO = {"threads": 0, "applied": False}  # 0: OpenImageIO's default (one per core)
_OPENEXR = {"threads": 0, "applied": False}  # 0: OpenEXR's bindings' default
# OpenImageIO's compression names that OpenEXR's bindings write the same way, and theirs
_OPENEXR_COMPRESSIONS = {"none": "NO_COMPRESSION"} | {
    name: f"{name.upper()}_COMPRESSION"
    for name in ("rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab")}
_HALF_ONE = np.uint16(0x3C00)  # 1.0 as a half's bits


def set_threads(threads: int) -> None:
    """Threads OpenImageIO and OpenEXR may use in this process (for conversion, compression)."""
    _OIIO["threads"], _OIIO["applied"] = max(0, threads), False
    _OPENEXR["threads"], _OPENEXR["applied"] = max(0, threads), False


def _oiio() -> Any:
    """OpenImageIO, with this process's thread settings applied."""
    import OpenImageIO as oiio  # heavy; only workers that write frames need it

    if not _OIIO["applied"]:
        oiio.attribute("threads", _OIIO["threads"])
        oiio.attribute("exr_threads", _OIIO["threads"])
        _OIIO["applied"] = True
    return oiio


def _openexr() -> Any:
    """OpenEXR's bindings, with this process's thread settings applied."""
    import OpenEXR

    if not _OPENEXR["applied"]:
        # one thread: compress on the calling one (a pool of one only hands the work over)
        threads = _OPENEXR["threads"]
        if threads:  # else the bindings' default
            OpenEXR.set_global_thread_count(0 if threads == 1 else threads)
        _OPENEXR["applied"] = True
    return OpenEXR


def write_exr(
    path: Path, channels: Mapping[str, np.ndarray], attributes: Mapping[str, str | float | int],
    compression: str = "zip", pixel_type: str = "float", name: Path | None = None,
) -> None:
    """An EXR of `pixel_type` ("float" or "half") with the named channels (each (H, W), float
    or bool) and string/number attributes, at path (a temporary file of `name`'s: errors name
    that)."""
    if compression not in _OPENEXR_COMPRESSIONS:
        _write_exr_oiio(path, channels, attributes, compression, pixel_type, name)
        return
    exr = _openexr()
    planes = {key: _plane(channel, pixel_type) for key, channel in channels.items()}
    header: dict[str, Any] = {
        "compression": getattr(exr, _OPENEXR_COMPRESSIONS[compression]),
        "capDate": time.strftime("%Y:%m:%d %H:%M:%S"),  # as OpenImageIO stamps it
        # numpy scalars as the Python numbers the bindings take
        **{key: value.item() if isinstance(value, np.generic) else value
           for key, value in attributes.items()},
    }
    try:
        with exr.File(header, planes) as out:
            out.write(str(path))
    except Exception as exc:  # the bindings raise RuntimeError and others on a failed write
        raise OSError(errno.EIO, f"OpenEXR: {exc}", str(name or path)) from exc


def _plane(channel: np.ndarray, pixel_type: str) -> np.ndarray:
    """A channel as the contiguous plane of `pixel_type` the file stores."""
    if pixel_type == "half" and channel.dtype == np.bool_:
        return (channel.view(np.uint8) * _HALF_ONE).view(np.float16)  # 20 times astype's speed
    if pixel_type == "half" and channel.dtype == np.float32 and channel.flags.c_contiguous:
        # OpenCV's conversion rounds as numpy's (NaN, infinities and signed zeros alike: the
        # test checks it against OpenImageIO's) at a tenth of its CPU: 0.07 against 0.8 ms
        return cv2.multiply(channel, 1.0, dtype=cv2.CV_16F)
    dtype = {"float": np.float32, "half": np.float16}[pixel_type]
    with np.errstate(over="ignore"):  # beyond half's range is infinity, as OpenImageIO has it
        return np.ascontiguousarray(channel, dtype)


def _write_exr_oiio(
    path: Path, channels: Mapping[str, np.ndarray], attributes: Mapping[str, str | float | int],
    compression: str, pixel_type: str, name: Path | None,
) -> None:
    """`write_exr` through OpenImageIO: any compression name it takes (with a level)."""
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
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec) or not out.write_image(pixels):
        message = oiio.geterror() if out is None else out.geterror()
        raise OSError(errno.EIO, f"OpenImageIO: {message}", str(name or path))
    out.close()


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


def write_image(path: Path, rgb: np.ndarray, name: Path | None = None) -> None:
    """The view as JPEG (q95) or PNG, by the path's extension."""
    params = [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY] if path.suffix == ".jpg" else []
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
        raise OSError(errno.EIO, "OpenCV could not write the image", str(name or path))


def read_image(path: Path) -> np.ndarray | None:
    """An image as OpenCV reads it (BGR), or None where it is missing or unreadable."""
    return cv2.imread(str(path), cv2.IMREAD_COLOR)
