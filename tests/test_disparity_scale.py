"""The disparity scale: an EXR's disparity, converted with its attributes, is the known disparity
of the source video, in stored (squeezed) and in display (un-squeezed) pixels.

The clips are the Middlebury pair panned, with views of 960x540 (so a working pixel at the
default 640 px is 1.5 display pixels), packed four ways. `render_views` gives the ground truth at
the views' display size; a half SBS stores each view half as wide, so its stored disparity is
half that.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import manifests, run_cli
from fixtures import middlebury_sbs, middlebury_top_bottom

from wsvdcurate.outputs import read_exr
from wsvdcurate.sample import Pair, render_views

SIZE, FRAMES = (960, 540), 14
pytestmark = pytest.mark.slow

CLIPS = {  # name: (builder, label, display px per stored px horizontally)
    "half_sbs.mp4": (lambda p: middlebury_sbs(p, FRAMES, half=True, size=SIZE), "sbs", 2.0),
    "full_sbs.mp4": (lambda p: middlebury_sbs(p, FRAMES, half=False, size=SIZE), "sbs", 1.0),
    "top_bottom.mp4": (lambda p: middlebury_top_bottom(p, FRAMES, size=SIZE), "top_bottom", 1.0),
    "half_top_bottom.mp4": (lambda p: middlebury_top_bottom(p, FRAMES, half=True, size=SIZE),
                            "top_bottom", 1.0),
}


@pytest.fixture(scope="module")
def scale_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    videos = tmp_path_factory.mktemp("packed")
    for name, (build, _, _) in CLIPS.items():
        build(videos / name)
    out = tmp_path_factory.mktemp("out")
    recipe = out.parent / "scale.toml"
    recipe.write_text("[text]\nenabled = false\n[frames]\nstride = 5\n")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "2",
                           "--recipe", str(recipe), "--log-level", "warning")
    assert code == 0, output
    return manifests(out), out


def _at_view_size(channel: np.ndarray) -> np.ndarray:
    """A working-resolution channel on the ground truth's pixel grid (the display-size view)."""
    return cv2.resize(channel, SIZE, interpolation=cv2.INTER_NEAREST)


def _ratio_and_error(converted: np.ndarray, truth: np.ndarray, valid: np.ndarray
                     ) -> tuple[float, float]:
    """Median of converted / truth and mean |converted - truth| where both are known."""
    known = valid & np.isfinite(truth) & (truth > 0)
    assert known.mean() > 0.5
    ratio = float(np.median(converted[known] / truth[known]))
    return ratio, float(np.abs(converted - truth)[known].mean())


@pytest.mark.parametrize("name", list(CLIPS))
def test_exr_disparity_converts_to_known_source_disparity(scale_run, name):
    found, out = scale_run
    _, label, squeeze = CLIPS[name]
    m = found[name]
    assert m["format"]["label"] == label and m["format"]["layout"]["squeeze_x"] == squeeze
    (shot,) = m["shots"]
    assert shot["status"] == "accepted" and shot["frames"], shot["reasons"]
    views = list(render_views(Pair.middlebury(), SIZE, FRAMES))
    for frame in shot["frames"]:
        channels, attributes = read_exr(out / frame["disparity"])
        stored = attributes["wsvd:disparity_stored_px_per_px"]
        display = attributes["wsvd:disparity_display_px_per_px"]
        assert m["disparity_scale"]["stored_px_per_px"] == stored
        assert m["disparity_scale"]["display_px_per_px"] == display
        truth = views[frame["frame"]].disparity
        disparity = _at_view_size(channels["disparity"])
        valid = _at_view_size(channels["valid"]) > 0
        # DIS is within about 2 px at the working width (test_disparity); a scale off by the
        # squeeze would put the median ratio at 0.5 or 2.
        ratio, error = _ratio_and_error(disparity * display, truth, valid)
        assert abs(ratio - 1) < 0.03 and error < 2.5 * display, (frame["frame"], ratio, error)
        ratio, error = _ratio_and_error(disparity * stored, truth / squeeze, valid)
        assert abs(ratio - 1) < 0.03 and error < 2.5 * stored, (frame["frame"], ratio, error)
