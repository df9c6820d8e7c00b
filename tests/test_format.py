"""Stereo-format detection through `wsvdcurate run`, on real content."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import skimage.data as skdata
from conftest import manifests, run_cli
from fixtures import (
    brick_wall,
    middlebury_anaglyph,
    middlebury_sbs,
    middlebury_top_bottom,
    mono_video,
)

# One shot a video and no text check: the format is what these tests read. A stride past the
# clips' length keeps a shot's first frame alone (its disparity and EXR are most of a frame's
# cost, and no test here reads them).
RECIPE_FORMAT_ONLY = """
[shots]
min_scene_len = 1000
[text]
enabled = false
[frames]
stride = 1000
"""


@pytest.fixture(scope="module")
def format_run(tmp_path_factory: pytest.TempPathFactory, shared: Path) -> dict[str, dict]:
    videos = tmp_path_factory.mktemp("videos")
    middlebury_sbs(videos / "half_sbs.mp4", frames=16, offset_px=-25.0)
    middlebury_sbs(videos / "full_sbs.mp4", frames=16, half=False)
    middlebury_top_bottom(videos / "top_bottom.mp4", frames=16)
    middlebury_anaglyph(videos / "anaglyph.mp4", frames=16)
    mono_video(videos / "mono_astronaut.mp4", skdata.astronaut())
    mono_video(videos / "mono_coffee.mp4", skdata.coffee())
    brick_wall(videos / "mono_brick.mp4")
    for name in ("stereopix_viewer_examples/fox.mp4", "gvr_android_sdk/congo.mp4",
                 "pyscenedetect_resources/testvideo.mp4"):
        shutil.copy(shared / name, videos / Path(name).name)
    recipe = videos.parent / "format_only.toml"
    recipe.write_text(RECIPE_FORMAT_ONLY)
    out = tmp_path_factory.mktemp("out")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe), "--log-level", "warning")
    assert code == 0, output
    return manifests(out)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "label", "half"), [
    ("half_sbs.mp4", "sbs", True),
    ("full_sbs.mp4", "sbs", False),
    ("top_bottom.mp4", "top_bottom", False),
    ("fox.mp4", "sbs", False),
    ("congo.mp4", "top_bottom", True),
])
def test_stereo_videos_are_labelled_with_their_layout(format_run, name, label, half):
    fmt = format_run[name]["format"]
    assert fmt["label"] == label, fmt
    assert fmt["layout"]["half"] is half
    assert fmt["confidence"] > 0.5
    assert format_run[name]["status"] == "ok"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mono_astronaut.mp4", "mono_coffee.mp4", "mono_brick.mp4",
                                  "testvideo.mp4"])
def test_mono_videos_are_rejected_not_stereo(format_run, name):
    m = format_run[name]
    assert m["format"]["label"] == "mono", m["format"]
    assert m["status"] == "rejected"
    assert [r["code"] for r in m["reasons"]] == ["not_stereo"]
    assert m["reasons"][0]["value"] < m["reasons"][0]["threshold"]


@pytest.mark.slow
def test_anaglyph_is_rejected_unsupported(format_run):
    m = format_run["anaglyph.mp4"]
    assert m["format"]["label"] == "anaglyph", m["format"]
    assert m["status"] == "rejected"
    assert [r["code"] for r in m["reasons"]] == ["unsupported_format"]


@pytest.mark.slow
def test_only_a_video_that_no_packed_layout_makes_stereo_is_searched_for_an_anaglyph(
        format_run, shared):
    # A packed layout that passes is the label whatever the anaglyph score says, so a stereo
    # video's pass goes without its search (a third of what the format samples cost).
    for name in ("half_sbs.mp4", "full_sbs.mp4", "top_bottom.mp4", "fox.mp4", "congo.mp4"):
        assert set(format_run[name]["format"]["scores"]) == {"sbs", "top_bottom", "mono"}, name
    for name in ("anaglyph.mp4", "mono_astronaut.mp4", "mono_brick.mp4", "testvideo.mp4"):
        assert "anaglyph" in format_run[name]["format"]["scores"], name

    from wsvdcurate.recipe import StereoFormatConfig
    from wsvdcurate.stages.stereo_format import anaglyph_score, detect_format, sample_scores
    from wsvdcurate.video import decode_frames, probe, scaled_size

    cfg = StereoFormatConfig()
    for clip in (shared / "stereopix_viewer_examples/fox.mp4",
                 shared / "pyscenedetect_resources/testvideo.mp4"):
        info = probe(clip)
        size = scaled_size(info.width, info.height, cfg.analysis_width)
        samples = []
        for i, rgb in decode_frames(clip, size):
            samples += [rgb] if i % 20 == 0 else []
            if len(samples) == 3:
                break
        every = [{**sample_scores(f, cfg), "anaglyph": anaglyph_score(f, cfg)} for f in samples]
        lazy = detect_format(samples, info.width, info.height, cfg)
        full = detect_format(samples, info.width, info.height, cfg, scored=every)
        assert (lazy.label, lazy.confidence, lazy.layout) == (full.label, full.confidence,
                                                              full.layout), clip.name
        assert lazy.scores == {k: v for k, v in full.scores.items() if k in lazy.scores}


@pytest.mark.slow
def test_probe_fields_are_recorded(format_run):
    video = format_run["fox.mp4"]["video"]
    assert (video["width"], video["height"], video["frame_count"]) == (3840, 1080, 61)
    assert video["fps"] == pytest.approx(25.0)
    assert video["codec"] == "h264"
    assert len(video["sha256"]) == 64 and video["id"] == video["sha256"][:16]


def _analyses(path: Path, **stereo_format) -> tuple:
    """analyse_video with the decode-everything pass and with seeking first."""
    from wsvdcurate.recipe import Recipe
    from wsvdcurate.units.analysis import analyse_video
    from wsvdcurate.video import probe

    info = probe(path)
    whole = Recipe.model_validate({"stereo_format": {"seek_min_frames": 10**9}})
    seek = Recipe.model_validate({"stereo_format": {"seek_min_frames": 1}})
    return info, analyse_video(path, info, whole), analyse_video(path, info, seek)


def test_long_mono_video_is_rejected_without_decoding_it_whole(tmp_path):
    clip = mono_video(tmp_path / "mono.mp4", skdata.astronaut(), frames=240, size=(320, 180))
    info, whole, seek = _analyses(clip)
    assert whole.format.label == seek.format.label == "mono"
    assert seek.format == whole.format  # the same sampled frames, so the same scores
    assert whole.frames_decoded == info.frame_count
    # 8 samples, each decoded from the key frame before it (every 12th frame here)
    assert seek.frames_decoded <= 8 * 12 < info.frame_count / 2


def test_long_stereo_video_analysis_is_the_same_when_seeking_first(cuts_clip):
    clip, cuts = cuts_clip
    _, whole, seek = _analyses(clip)
    assert seek.format == whole.format and seek.format.label == "sbs"
    assert seek.shots == whole.shots and [s for s, _ in seek.shots][1:] == cuts
    assert seek.bars == whole.bars and seek.shot_scores == whole.shot_scores


def test_container_metadata_decides_the_layout_and_each_view_s_aspect(shared):
    """Real 360° clips whose MP4 declares top-bottom and an equirectangular projection: the
    declaration decides, and each eye is un-squeezed to 2:1 (congo stores 1920x540 per eye, so
    1.78, not the 2 a half top-bottom would get; testRoom1 stores 1080x540, already 2:1)."""
    from wsvdcurate.recipe import Recipe
    from wsvdcurate.units.analysis import analyse_video
    from wsvdcurate.video import probe

    fmt_only = {"shots": {"min_scene_len": 1000}}
    for name, squeeze_y in (("congo.mp4", 1.7778), ("testRoom1_1080Stereo.mp4", 1.0)):
        path = shared / "gvr_android_sdk" / name
        fmt = analyse_video(path, probe(path), Recipe.model_validate(fmt_only)).format
        assert (fmt.label, fmt.source, fmt.confidence) == ("top_bottom", "container", 1.0)
        assert fmt.container is not None and fmt.container.projection == "equirectangular"
        assert fmt.layout.squeeze_y == pytest.approx(squeeze_y, abs=1e-3), name
        assert fmt.layout.squeeze_x == 1.0 and not fmt.layout.right_first
    # Not trusted (the recipe says so): the frames decide, and the aspect heuristic guesses.
    untrusted = Recipe.model_validate({**fmt_only, "stereo_format": {"use_container": False}})
    path = shared / "gvr_android_sdk" / "congo.mp4"
    fmt = analyse_video(path, probe(path), untrusted).format
    assert (fmt.label, fmt.source) == ("top_bottom", "content")
    assert fmt.layout.squeeze_y == 2.0 and fmt.container is not None


@pytest.mark.slow
def test_declared_right_first_packing_gives_true_disparity(tmp_path):
    """The Middlebury pair stored right view first, in Matroska tagged right_left (StereoMode),
    and the same clip untagged. Tagged, the views are swapped back: disparity has the ground
    truth's sign and value. Untagged, the content's occlusion strips find the eyes swapped
    (it came out negated before the content could tell)."""
    from fixtures import VIEW

    from wsvdcurate.outputs import read_exr
    from wsvdcurate.sample import Pair, encode, render_views, side_by_side

    views = list(render_views(Pair.middlebury(), VIEW, 16))
    stored = [side_by_side(v.right, v.left, half=False) for v in views]
    encode(tmp_path / "videos" / "tagged.mkv", stored, stereo_mode="right_left")
    encode(tmp_path / "videos" / "untagged.mkv", stored)
    (tmp_path / "r.toml").write_text("[text]\nenabled = false\n[frames]\nstride = 5\n")
    out = tmp_path / "out"
    code, output = run_cli("run", str(tmp_path / "videos"), "--out", str(out), "--workers", "1",
                           "--recipe", str(tmp_path / "r.toml"))
    assert code == 0, output
    found = manifests(out)
    tagged, untagged = found["tagged.mkv"], found["untagged.mkv"]
    assert tagged["format"]["source"] == "container"
    assert tagged["format"]["container"] == {"packing": "sbs", "right_first": True,
                                             "projection": None, "baseline_mm": None,
                                             "hfov_deg": None}
    assert tagged["format"]["layout"]["right_first"] is True
    assert tagged["format"]["eye_order"]["source"] == "container"
    assert untagged["format"]["source"] == "content" and untagged["format"]["container"] is None
    assert untagged["format"]["eye_order"]["source"] == "content"
    assert untagged["format"]["layout"]["right_first"] is True
    (shot,) = tagged["shots"]
    assert shot["status"] == "accepted" and shot["metrics"]["disparity_min"] > 0, shot
    assert untagged["shots"][0]["metrics"]["disparity_min"] > 0
    for frame in shot["frames"]:
        channels, _ = read_exr(out / frame["disparity"])
        truth = views[frame["frame"]].disparity
        scored = np.isfinite(truth) & (channels["valid"] > 0)
        error = float(np.abs(channels["disparity"] - truth)[scored].mean())
        assert error <= 2.0, (frame["frame"], error)


@pytest.mark.slow
def test_declared_packing_without_left_right_halves_is_unsupported(tmp_path):
    """A Matroska file that declares row-interleaved stereo: its frames have no halves to match,
    so the frames alone would call it mono (not_stereo). The declaration says why it cannot be
    used."""
    from fixtures import pan

    from wsvdcurate.sample import encode

    frames = pan(skdata.astronaut(), 6, size=(320, 180))
    encode(tmp_path / "v" / "rows.mkv", frames, stereo_mode="row_interleaved_lr")
    encode(tmp_path / "v" / "plain.mkv", frames)
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "1")
    assert code == 0, output
    found = manifests(tmp_path / "o")
    rows = found["rows.mkv"]
    assert rows["format"]["container"]["packing"] == "lines"
    assert rows["status"] == "rejected"
    (reason,) = rows["reasons"]
    assert reason["code"] == "unsupported_format" and "lines" in reason["message"]
    assert [r["code"] for r in found["plain.mkv"]["reasons"]] == ["not_stereo"]


@pytest.mark.slow
def test_a_mono_clip_tagged_stereo_is_taken_at_its_word_with_a_warning(tmp_path):
    """The declaration decides, but a run says when the frames disagree with it."""
    from fixtures import pan

    from wsvdcurate.sample import encode

    encode(tmp_path / "v" / "mistagged.mkv", pan(skdata.astronaut(), 6, size=(320, 180)),
           stereo_mode="left_right")
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "1", "--log-level", "warning")
    assert code == 0, output
    (m,) = manifests(tmp_path / "o").values()
    assert (m["format"]["label"], m["format"]["source"]) == ("sbs", "container")
    assert "declares sbs, but its halves do not match" in output
    assert "use_container = false" in output


@pytest.mark.parametrize("layout", ["sbs", "top_bottom"])
def test_large_disparities_score_well_over_the_stereo_threshold(shared, tmp_path, layout):
    """FlyingThings3D's 9-frame sequence (disparities up to ~100 px at 960 px) as half SBS and
    half top-bottom: the halves, un-squeezed before matching, score at least twice
    min_stereo_score (half SBS scored 0.066 with squeezed halves, just over the 0.06 line)."""
    from fixtures import flyingthings_seq_clip

    from wsvdcurate.recipe import Recipe
    from wsvdcurate.units.analysis import analyse_video
    from wsvdcurate.video import probe

    clip = flyingthings_seq_clip(tmp_path / f"ft_{layout}.mp4", layout)
    recipe = Recipe()
    fmt = analyse_video(clip, probe(clip), recipe).format
    assert fmt.label == layout, fmt
    assert fmt.layout.half
    assert fmt.scores[layout] >= 2 * recipe.stereo_format.min_stereo_score, fmt.scores


def _future(scores: dict[str, float]):
    from concurrent.futures import Future

    future: Future = Future()
    future.set_result(scores)
    return future


def test_the_pass_stops_splitting_the_layouts_its_samples_rule_out():
    from wsvdcurate.recipe import StereoFormatConfig
    from wsvdcurate.units.analysis import _LayoutNarrowing

    cfg = StereoFormatConfig()
    yes, no = 2 * cfg.min_stereo_score, cfg.min_stereo_score / 2
    sbs = {"sbs": yes, "top_bottom": no, "anaglyph": 0.0}
    neither = {"sbs": no, "top_bottom": no, "anaglyph": 0.0}

    stereo = _LayoutNarrowing(("sbs", "top_bottom"), cfg)
    for index, (scores, live) in enumerate([
            (neither, ("sbs", "top_bottom")),  # a black frame decides nothing
            (sbs, ("sbs", "top_bottom")), (sbs, ("sbs",)), (neither, ("sbs",))]):
        stereo.scored(index, _future(scores))
        assert stereo.labels == live
    mono = _LayoutNarrowing(("sbs", "top_bottom"), cfg)
    for index, live in enumerate([("sbs", "top_bottom")] * 2 + [()]):
        mono.scored(index, _future(neither))
        assert mono.labels == live
    # Scored out of order (a thread per core), weighed in sample order: sample 1 and 2 win
    # for side by side, but sample 0 is not in yet.
    late = _LayoutNarrowing(("sbs", "top_bottom"), cfg)
    late.scored(2, _future(sbs))
    late.scored(1, _future(sbs))
    assert late.labels == ("sbs", "top_bottom")
    late.scored(0, _future(neither))
    assert late.labels == ("sbs",) and len(late.seen) == 3
    declared = _LayoutNarrowing(("top_bottom",), cfg, settled=True)  # the container's word
    for index in range(4):
        declared.scored(index, _future(sbs))
    assert declared.labels == ("top_bottom",)


def test_a_layout_dropped_too_early_gets_its_shots_from_a_second_pass(cuts_clip, monkeypatch):
    """The samples decide the format and the shots whatever the narrowing did: here the pass
    splits only the layout that loses, and the analysis is still the one that splits both to
    the end, at the cost of decoding the video twice."""
    from wsvdcurate.recipe import Recipe
    from wsvdcurate.units import analysis as pipeline
    from wsvdcurate.video import probe

    clip, cuts = cuts_clip
    info, recipe = probe(clip), Recipe()
    monkeypatch.setattr(pipeline._LayoutNarrowing, "CLEAR_WINS", 10**6)  # never narrows
    monkeypatch.setattr(pipeline._LayoutNarrowing, "MONO_SAMPLES", 10**6)
    both = pipeline.analyse_video(clip, info, recipe)

    monkeypatch.setattr(pipeline, "_candidate_layouts", lambda *_: ("top_bottom",))
    again = pipeline.analyse_video(clip, info, recipe)
    assert both.format.label == again.format.label == "sbs"
    assert again.format == both.format and again.bars == both.bars
    assert again.shots == both.shots and [s for s, _ in again.shots][1:] == cuts
    assert again.shot_scores == both.shot_scores
    assert (both.frames_decoded, again.frames_decoded) == (info.frame_count, 2 * info.frame_count)
