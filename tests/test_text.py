"""Large-text-title filter: detection-only rapidocr and the coverage threshold.

The threshold proper lives in the recipe; TITLE_COVERAGE is the value recommended from the
measurements these fixtures reproduce (title cards >= 0.128, ordinary frames <= 0.073).
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fixtures import SHARED, require_test_data
from title_cards import NON_TITLES, TITLE_CARDS, black, photo, title_black_one_line

from wsvdcurate.stages.text import TextDetector, _union_fraction, is_title, text_coverage

TITLE_COVERAGE = 0.10
# Two threads: the test budget assumes a 2-core runner.
THREADS = 2

TESTVIDEO = SHARED / "pyscenedetect_resources" / "testvideo.mp4"
# Dark stretches of testvideo.mp4 that show only its small white copyright line (the line is
# burnt into the whole clip; frames 0-4 are pure black and carry no text at all).
COPYRIGHT_FRAMES = (10, 29, 180, 200, 219, 351, 380, 400)


@pytest.fixture(scope="module")
def detector() -> TextDetector:
    return TextDetector(threads=THREADS)


@pytest.fixture(scope="module")
def copyright_frames() -> dict[int, np.ndarray]:
    require_test_data(TESTVIDEO)
    av = pytest.importorskip("av")
    wanted, frames = set(COPYRIGHT_FRAMES), {}
    with av.open(str(TESTVIDEO)) as container:
        for index, frame in enumerate(container.decode(video=0)):
            if index in wanted:
                frames[index] = frame.to_ndarray(format="rgb24")
            if index >= max(wanted):
                break
    return frames


@pytest.mark.parametrize("name", list(TITLE_CARDS))
def test_title_cards_exceed_threshold(detector: TextDetector, name: str) -> None:
    frame = TITLE_CARDS[name]()
    assert text_coverage(frame, detector) > TITLE_COVERAGE
    assert is_title(frame, detector, TITLE_COVERAGE)


@pytest.mark.parametrize("name", list(NON_TITLES))
def test_ordinary_frames_stay_below_threshold(detector: TextDetector, name: str) -> None:
    make: Callable[[], np.ndarray] = NON_TITLES[name]
    assert text_coverage(make(), detector) < TITLE_COVERAGE


@pytest.mark.parametrize("index", COPYRIGHT_FRAMES)
def test_real_copyright_line_is_seen_but_not_a_title(
    detector: TextDetector, copyright_frames: dict[int, np.ndarray], index: int
) -> None:
    coverage = detector.coverage(copyright_frames[index])
    # The line is detected (so the check is not vacuous) yet stays well under the threshold.
    assert 0.0 < coverage < TITLE_COVERAGE


def test_boxes_are_quads_in_image_coordinates(detector: TextDetector) -> None:
    frame = title_black_one_line()
    height, width = frame.shape[:2]
    boxes = detector.boxes(frame)
    assert boxes
    for quad in boxes:
        assert quad.shape == (4, 2)
        assert (quad >= 0).all()
        assert (quad[:, 0] <= width).all()
        assert (quad[:, 1] <= height).all()


def test_black_frame_has_no_text(detector: TextDetector) -> None:
    assert detector.boxes(black()) == []
    assert detector.coverage(black()) == 0.0


def test_squat_blob_false_positive_is_dropped(detector: TextDetector) -> None:
    # Without the filters the network calls the coffee cup one big "text" region.
    unfiltered = TextDetector(threads=THREADS, min_aspect=0.0, max_line_height=float("inf"))
    cup = photo("coffee")
    assert unfiltered.coverage(cup) > TITLE_COVERAGE
    assert detector.coverage(cup) == 0.0


def test_coverage_counts_overlaps_once() -> None:
    square = np.array([[0, 0], [50, 0], [50, 50], [0, 50]], np.float32)
    shifted = square + np.float32([25, 0])
    union = _union_fraction([square, shifted], height=100, width=100)
    # fillPoly paints both edge pixels: the union is 76x51 px, where a sum of areas gives 2x51x51.
    assert union == pytest.approx(76 * 51 / 10_000)


def test_detector_pickles_without_its_session(detector: TextDetector) -> None:
    detector.coverage(black())  # make sure a session exists before pickling
    clone = pickle.loads(pickle.dumps(detector))
    assert clone.threads == detector.threads
    assert clone.coverage(title_black_one_line()) > TITLE_COVERAGE


def test_rejects_non_rgb_input(detector: TextDetector) -> None:
    with pytest.raises(ValueError, match="RGB"):
        detector.boxes(np.zeros((8, 8), np.uint8))


def test_dense_foliage_in_real_360_footage_is_not_text(detector: TextDetector, shared: Path):
    """The DB network once took the jungle of congo.mp4 (a real top-bottom 360-degree clip,
    no text in it) for one 507x209 px text line: 46 % of the frame, a false `text` reject."""
    av = pytest.importorskip("av")
    with av.open(str(shared / "gvr_android_sdk" / "congo.mp4")) as container:
        for index, frame in enumerate(container.decode(video=0)):
            if index == 149:  # the middle frame of its one shot
                # the top view, un-squeezed to display aspect at the working width
                top = frame.to_ndarray(format="rgb24", width=640, height=720)[:360]
                break
    assert text_coverage(np.ascontiguousarray(top), detector) < TITLE_COVERAGE
    unfiltered = TextDetector(threads=THREADS, max_line_height=float("inf"))
    assert text_coverage(np.ascontiguousarray(top), unfiltered) > 0.3  # what it did before
