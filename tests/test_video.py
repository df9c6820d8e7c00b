"""Seeking: a frame reached by seeking is the frame a decode from the start gives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fixtures import middlebury_sbs

from wsvdcurate.video import decode_frames, probe, seek_frame


def _from_start(path: Path, frame_number: int) -> np.ndarray:
    for index, rgb in decode_frames(path, (320, 320)):
        if index == frame_number:
            return rgb
    raise AssertionError(f"no frame {frame_number}")


def _by_seeking(path: Path, frame_number: int) -> np.ndarray:
    fps = probe(path).fps
    for index, rgb in decode_frames(path, (320, 320), frame_number, fps):
        assert index == frame_number  # the first frame yielded is the one asked for
        return rgb
    raise AssertionError(f"seeking to {frame_number} gave no frame")


@pytest.mark.parametrize("frame_number", [0, 13, 44, 89])
def test_seek_in_mpeg_ts_without_index(shared: Path, frame_number: int):
    """iceland0.ts (a real top-bottom 360-degree clip): FFmpeg's seek lands on no decodable
    frame there, so decoding falls back to the start; the frame is the same either way."""
    path = shared / "gvr_android_sdk" / "iceland0.ts"
    assert np.array_equal(_by_seeking(path, frame_number), _from_start(path, frame_number))
    frame, index, decoded = seek_frame(path, frame_number, probe(path).fps)
    assert frame is not None and index == frame_number and decoded == frame_number + 1


@pytest.mark.parametrize("frame_number", [5, 12, 29])
def test_seek_in_mp4_decodes_from_the_key_frame_before(tmp_path: Path, frame_number: int):
    path = middlebury_sbs(tmp_path / "pan.mp4", frames=30)  # a key frame every 12 frames
    assert np.array_equal(_by_seeking(path, frame_number), _from_start(path, frame_number))
    _, index, decoded = seek_frame(path, frame_number, probe(path).fps)
    assert index == frame_number and decoded == frame_number % 12 + 1
