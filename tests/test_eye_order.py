"""Eye order from the content: swapped halves are found swapped and every EXR keeps the normal
convention; real clips whose order is documented come out in it; the recipe can force it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import manifests, run_cli
from fixtures import VIEW, stereo_gt_pair

from wsvdcurate.outputs import read_exr
from wsvdcurate.recipe import Recipe, StereoFormatConfig
from wsvdcurate.sample import ViewFrame, encode, render_views, side_by_side
from wsvdcurate.units.analysis import analyse_video
from wsvdcurate.video import probe

OFFSET = 20.0  # a convergence shift: disparities of both signs, so the sign cannot tell


def _clip(path: Path, name: str, swapped: bool) -> tuple[Path, list[ViewFrame]]:
    """A stereo_gt pair panned as half SBS, its halves swapped (right eye first) or not."""
    pair, _ = stereo_gt_pair(name)
    views = list(render_views(pair, VIEW, 24, offset_px=OFFSET))
    frames = [side_by_side(v.right, v.left) if swapped else side_by_side(v.left, v.right)
              for v in views]
    return encode(path, frames), views


@pytest.mark.parametrize("swapped", [False, True])
@pytest.mark.parametrize("name", ["middlebury", "kitti", "flyingthings"])
def test_swapped_halves_are_found_from_the_content(shared, tmp_path, name, swapped):
    clip, _ = _clip(tmp_path / "clip.mp4", name, swapped)
    fmt = analyse_video(clip, probe(clip), Recipe()).format
    assert fmt.eye_order is not None
    assert fmt.layout.right_first is swapped, fmt.eye_order
    assert fmt.eye_order.source == "content" and fmt.eye_order.matcher == "sgbm"
    assert fmt.eye_order.votes >= 100
    assert (fmt.eye_order.score < 0) is swapped


@pytest.mark.slow
def test_swapped_clip_gives_the_same_true_disparity(shared, tmp_path):
    """Through the whole run: the swapped copy's EXRs hold the ground truth's disparity (not its
    negative), as the normal copy's do."""
    views = {}
    for swapped in (False, True):
        _, views[swapped] = _clip(tmp_path / "v" / f"swapped_{swapped}.mp4", "middlebury",
                                  swapped)
    (tmp_path / "r.toml").write_text("[text]\nenabled = false\n[frames]\nstride = 6\n")
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "1", "--recipe", str(tmp_path / "r.toml"))
    assert code == 0, output
    for swapped in (False, True):
        m = manifests(tmp_path / "o")[f"swapped_{swapped}.mp4"]
        assert m["format"]["layout"]["right_first"] is swapped
        (shot,) = m["shots"]
        assert shot["status"] == "accepted", shot["reasons"]
        for frame in shot["frames"]:
            channels, _ = read_exr(tmp_path / "o" / frame["disparity"])
            truth = views[swapped][frame["frame"]].disparity
            scored = np.isfinite(truth) & (channels["valid"] > 0)
            assert np.abs(channels["disparity"] - truth)[scored].mean() < 2.5


@pytest.mark.parametrize(("name", "source"), [
    ("aframe_stereo_component/MaryOculus.mp4", "content"),  # its README: left half is left
    ("gvr_android_sdk/congo.mp4", "container"),  # declares top-bottom, top = left
])
def test_real_clips_come_out_in_their_documented_order(shared, name, source):
    """MaryOculus's views vote clearly for left first (155 strips, score +0.97); congo's vote is
    even and its container decides. Both stay left first, as SOURCES.md documents."""
    path = shared / name
    fmt = analyse_video(path, probe(path), Recipe()).format
    assert fmt.layout.right_first is False, fmt.eye_order
    assert fmt.eye_order is not None and fmt.eye_order.source == source


def test_the_recipe_forces_the_order(shared, tmp_path):
    clip, _ = _clip(tmp_path / "clip.mp4", "kitti", swapped=False)
    recipe = Recipe(stereo_format=StereoFormatConfig(eye_order="right_first"))
    fmt = analyse_video(clip, probe(clip), recipe).format
    assert fmt.layout.right_first is True
    assert fmt.eye_order is not None and fmt.eye_order.source == "recipe"
    assert fmt.eye_order.matcher is None  # no vote was taken


def test_the_vote_is_the_same_matched_on_one_thread_or_one_per_core(shared, tmp_path,
                                                                     monkeypatch):
    """The decode pass scores its samples' format beside the decoding, and the eye-order vote
    matches them on a thread per core: the same scores and the same vote as one after the
    other, on one thread."""
    from wsvdcurate.flow.sgbm import SgbmStereo

    clip, _ = _clip(tmp_path / "clip.mp4", "kitti", swapped=True)
    together = analyse_video(clip, probe(clip), Recipe()).format
    monkeypatch.setattr(SgbmStereo, "THREAD_SAFE", False)
    alone = analyse_video(clip, probe(clip), Recipe()).format
    assert together.eye_order == alone.eye_order and together.eye_order.votes >= 100
    assert together.scores == alone.scores and together.label == "sbs"
