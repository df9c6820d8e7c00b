"""The disparity EXR's writer (OpenEXR's bindings) writes the file OpenImageIO wrote: the same
channels, attributes, compression and pixels, read back with OpenImageIO, and no larger but for
the header's `type` attribute, which OpenEXR's writer always adds (OpenImageIO reads it as no
attribute: a single-part scanline file)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from wsvdcurate import outputs

TYPE_ATTRIBUTE = len(b"type\0string\0") + 4 + len(b"scanlineimage")  # name, type, size, value
ATTRIBUTES = {
    "wsvd:video": "a3d3f4cd4ac72682", "wsvd:frame": 17, "wsvd:time": 0.7083333,
    "wsvd:flow_backend": "sgbm", "wsvd:convention": outputs.DISPARITY_CONVENTION,
    "wsvd:disparity_stored_px_per_px": 0.5, "wsvd:disparity_display_px_per_px": 1.0,
    "wsvd:focal_px": np.float64(554.2562584220408),
}


def frame_channels(seed: int = 0) -> dict[str, np.ndarray]:
    """A kept frame's four channels at 640x360: disparity over the default range with every
    float32 fraction bit set somewhere (so every rounding to half is exercised), and NaN,
    infinities, values beyond half's range, subnormals and signed zeros; a vertical part
    around zero; the valid and matched masks as the chunk hands them (float 0/1 and bool)."""
    rng = np.random.default_rng(seed)
    disparity = rng.uniform(-48, 96, (360, 640)).astype(np.float32)
    disparity.flat[:12] = [np.nan, np.inf, -np.inf, 70000.0, -65520.0, 65519.0, 1e-6, -3e-8,
                           0.0, -0.0, 2049.0, 6.1e-5]
    vertical = rng.normal(0, 0.3, (360, 640)).astype(np.float32)
    valid = rng.random((360, 640)) > 0.3
    return {"disparity": disparity, "vertical": vertical, "valid": valid.astype(np.float32),
            "matched": valid & (rng.random((360, 640)) > 0.2)}


def read_back(path: Path) -> tuple[oiio.ImageSpec, np.ndarray]:
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    spec = image.spec()
    pixels = image.read_image(spec.format)  # as stored: no conversion on the way back
    image.close()
    return spec, pixels


def attributes_of(spec: oiio.ImageSpec) -> dict[str, tuple[str, object]]:
    """Every attribute with its type; the time of writing only as present."""
    return {a.name: (str(a.type), "a time" if a.name == "DateTime" else a.value)
            for a in spec.extra_attribs}


@pytest.mark.parametrize("pixel_type", ["half", "float"])
@pytest.mark.parametrize("compression", ["zip", "none", "piz"])
def test_writer_writes_the_file_openimageio_wrote(tmp_path: Path, pixel_type: str,
                                                  compression: str) -> None:
    channels = frame_channels()
    new, old = tmp_path / "new.exr", tmp_path / "old.exr"
    outputs.write_exr(new, channels, ATTRIBUTES, compression, pixel_type)
    outputs._write_exr_oiio(old, channels, ATTRIBUTES, compression, pixel_type, None)

    (new_spec, new_pixels), (old_spec, old_pixels) = read_back(new), read_back(old)
    assert new_spec.channelnames == old_spec.channelnames
    assert (new_spec.width, new_spec.height, new_spec.format) == (
        old_spec.width, old_spec.height, old_spec.format)
    assert attributes_of(new_spec) == attributes_of(old_spec)
    assert new_spec.get_string_attribute("compression") == compression
    # bit for bit, NaN and the sign of zero included
    bits = {"half": np.uint16, "float": np.uint32}[pixel_type]
    np.testing.assert_array_equal(new_pixels.view(bits), old_pixels.view(bits))
    assert new.stat().st_size <= old.stat().st_size + TYPE_ATTRIBUTE


def test_a_compression_level_goes_through_openimageio(tmp_path: Path) -> None:
    path = tmp_path / "level.exr"
    outputs.write_exr(path, frame_channels(), ATTRIBUTES, "zip:6", "half")
    spec, _ = read_back(path)
    assert spec.get_string_attribute("compression") == "zip"
    assert spec.get_int_attribute("wsvd:frame") == 17


def test_a_failed_write_names_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "no such folder" / "frame.exr"
    with pytest.raises(OSError, match=r"shot_0000/frame\.exr"):
        outputs.write_exr(missing, frame_channels(), ATTRIBUTES, "zip", "half",
                          name=Path("frames/v/shot_0000/frame.exr"))
