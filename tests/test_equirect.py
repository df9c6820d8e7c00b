"""360° and VR180: equirectangular eyes are reprojected to perspective views before the checks.

Ground truth: the Middlebury pair, panned as perspective views (90° wide at 640 px), is drawn
into equirectangular eyes (a VR180 side-by-side clip, a 360° top-bottom clip); the run must take
the forward view back out and find the pair's disparity in it.
"""

from __future__ import annotations

import numpy as np
import pytest
import skimage.data as skdata
from conftest import manifests, run_cli
from fixtures import VIEW, equirect_eye, rgb

from wsvdcurate.outputs import read_exr
from wsvdcurate.sample import Pair, encode, render_views

pytestmark = pytest.mark.slow

FOV = 90.0
FRAMES = 18


@pytest.fixture(scope="module")
def equirect_run(tmp_path_factory):
    """vr180_street.mp4: SBS, each eye 1024x1024 over 180 degrees; pano360.mp4: top-bottom, each
    eye 2048x1024 over 360 degrees. Neither declares a projection: the recipe says it, per file
    for the VR180 clip (`projection_of`), for the rest in `projection`."""
    videos = tmp_path_factory.mktemp("videos")
    views = list(render_views(Pair.middlebury(), VIEW, FRAMES, offset_px=15.0))
    filler = rgb(skdata.coffee())
    frames_180, frames_360 = [], []
    for v in views:
        eyes = [equirect_eye(x, FOV, (1024, 1024), 180.0, filler) for x in (v.left, v.right)]
        frames_180.append(np.hstack(eyes))
        eyes = [equirect_eye(x, FOV, (2048, 1024), 360.0, filler) for x in (v.left, v.right)]
        frames_360.append(np.vstack(eyes))
    encode(videos / "vr180_street.mp4", frames_180)
    encode(videos / "pano360.mp4", frames_360)
    recipe = videos.parent / "equirect.toml"
    recipe.write_text('[text]\nenabled = false\n[frames]\nstride = 4\n[stereo_format]\n'
                      'projection = "equirect_360"\n'
                      '[stereo_format.projection_of]\n"vr180_*" = "equirect_180"\n')
    out = tmp_path_factory.mktemp("out")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "2",
                           "--recipe", str(recipe), "--log-level", "warning")
    assert code == 0, output
    return manifests(out), out, views


@pytest.mark.parametrize(("name", "projection", "source", "yaws"), [
    ("vr180_street.mp4", "equirect_180", "file", [0.0]),
    ("pano360.mp4", "equirect_360", "recipe", [0.0, 90.0, 180.0, 270.0]),
])
def test_projection_and_views_are_recorded(equirect_run, name, projection, source, yaws):
    found, _, _ = equirect_run
    m = found[name]
    assert m["format"]["projection"] == projection
    assert m["format"]["projection_source"] == source
    assert [s["view"]["yaw_deg"] for s in m["shots"]] == yaws
    for shot in m["shots"]:
        assert shot["source_shot"] == 0
        assert shot["view"]["fov_deg"] == FOV
        assert shot["view"]["width"] == VIEW[0]
        assert shot["view"]["focal_px"] == pytest.approx(VIEW[0] / 2, rel=1e-6)


@pytest.mark.parametrize("name", ["vr180_street.mp4", "pano360.mp4"])
def test_forward_view_recovers_the_pair_and_its_disparity(equirect_run, name):
    """The forward view is accepted and its EXRs hold the perspective pair's disparity, the EXR
    attributes naming the view."""
    found, out, views = equirect_run
    forward = found[name]["shots"][0]
    assert forward["status"] == "accepted", forward["reasons"]
    assert forward["frames"]
    for frame in forward["frames"]:
        channels, attributes = read_exr(out / frame["disparity"])
        assert attributes["wsvd:view_yaw_deg"] == 0.0
        assert attributes["wsvd:focal_px"] == pytest.approx(VIEW[0] / 2, rel=1e-4)
        truth = views[frame["frame"]].disparity
        scored = np.isfinite(truth) & (channels["valid"] > 0)
        assert scored.sum() / np.isfinite(truth).sum() >= 0.6
        assert np.abs(channels["disparity"] - truth)[scored].mean() <= 2.5
