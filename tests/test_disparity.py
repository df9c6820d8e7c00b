"""DIS disparity: accuracy against Middlebury ground truth, stereo-check verdicts, EXRs."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data as skdata
from conftest import manifests, run_cli
from fixtures import VIEW, middlebury_sbs, pan, rgb

from wsvdcurate.flow import create_backend
from wsvdcurate.outputs import DISPARITY_CHANNELS, read_exr
from wsvdcurate.recipe import Recipe
from wsvdcurate.sample import Pair, encode, render_views, side_by_side
from wsvdcurate.stages.stereo_checks import compute_disparity, stereo_metrics, stereo_reasons
from wsvdcurate.video import decode_frames


def _decoded_views(path: Path, frame: int) -> tuple[np.ndarray, np.ndarray]:
    for _, rgb_frame in decode_frames(path, (2 * VIEW[0], VIEW[1]), frame):
        return rgb_frame[:, : VIEW[0]], rgb_frame[:, VIEW[0]:]
    raise AssertionError("no frame")


@pytest.mark.parametrize("offset_px", [0.0, 30.0, -20.0])
def test_dis_disparity_matches_middlebury_ground_truth(tmp_path, offset_px):
    """Full SBS at 640x360 per view, H.264; mean |d - d_gt| over GT-valid pixels marked valid."""
    views = list(render_views(Pair.middlebury(), VIEW, 12, offset_px=offset_px))
    path = encode(tmp_path / "pair.mp4", [side_by_side(v.left, v.right, half=False)
                                          for v in views])
    cfg = Recipe().stereo_checks
    backend = create_backend("dis", preset="medium")
    for frame in (3, 8):
        left, right = _decoded_views(path, frame)
        disp = compute_disparity(left, right, backend, cfg.lr_tolerance_px)
        truth = views[frame].disparity
        known = np.isfinite(truth)
        scored = known & disp.valid
        error = float(np.abs(disp.disparity - truth)[scored].mean())
        assert error <= 2.0, error
        assert scored.sum() / known.sum() >= 0.70
        assert stereo_reasons(stereo_metrics(disp, cfg), cfg) == []


@pytest.fixture(scope="module")
def bad_stereo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    videos = tmp_path_factory.mktemp("stereo")
    middlebury_sbs(videos / "good.mp4", frames=14)
    middlebury_sbs(videos / "good_offset.mp4", frames=14, offset_px=-25.0)
    middlebury_sbs(videos / "vertical_shift.mp4", frames=14, vertical_px=2.5)
    astronaut = pan(skdata.astronaut(), 14)
    encode(videos / "zero_baseline.mp4", [side_by_side(f, f) for f in astronaut])
    # Mostly good stereo (so the video is side by side), then a shot with unrelated halves.
    good = [side_by_side(v.left, v.right) for v in render_views(Pair.middlebury(), VIEW, 30)]
    others = pan(rgb(skdata.chelsea()), 16)
    lefts = pan(rgb(skdata.coffee()), 16)
    encode(videos / "unrelated.mp4", good + [side_by_side(a, b) for a, b in zip(lefts, others,
                                                                             strict=True)])
    out = tmp_path_factory.mktemp("out")
    (out.parent / "no_text.toml").write_text("[text]\nenabled = false\n[frames]\nstride = 3\n")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "2",
                           "--recipe", str(out.parent / "no_text.toml"), "--log-level", "warning")
    assert code == 0, output
    return manifests(out), out


@pytest.mark.slow
@pytest.mark.parametrize(("name", "codes"), [
    ("good.mp4", []),
    ("good_offset.mp4", []),
    ("vertical_shift.mp4", []),  # corrected ([rectify]); test_rectify.py has it uncorrected
    ("zero_baseline.mp4", ["disparity_range"]),
    ("unrelated.mp4", ["lr_consistency"]),
])
def test_stereo_checks_verdicts(bad_stereo_run, name, codes):
    found, _ = bad_stereo_run
    m = found[name]
    assert m["format"]["label"] == "sbs", m["format"]
    shot = m["shots"][-1]
    assert len(m["shots"]) == (2 if name == "unrelated.mp4" else 1)
    got = [r["code"] for r in shot["reasons"]]
    if codes:
        assert codes[0] in got, (got, shot["metrics"])
        assert shot["status"] == "rejected"
    else:
        assert shot["status"] == "accepted", (shot["reasons"], shot["metrics"])
    corrected = shot["rectification"]["applied"]
    assert corrected == (name == "vertical_shift.mp4"), shot["rectification"]
    for reason in shot["reasons"]:
        assert reason["value"] is not None and reason["threshold"] is not None


@pytest.mark.slow
def test_kept_frames_are_exrs_with_channels_and_attributes(bad_stereo_run):
    found, out = bad_stereo_run
    m = found["good.mp4"]
    (shot,) = m["shots"]
    assert shot["frames"], shot
    for frame in shot["frames"]:
        assert (out / frame["image"]).is_file()
        channels, attributes = read_exr(out / frame["disparity"])
        assert set(channels) == set(DISPARITY_CHANNELS)  # EXR stores channels sorted by name
        assert _pixel_type(out / frame["disparity"]) == "half"  # the recipe's default
        assert channels["disparity"].shape == (VIEW[1], VIEW[0])
        assert set(np.unique(channels["valid"])) <= {0.0, 1.0}
        assert set(np.unique(channels["matched"])) <= {0.0, 1.0}
        assert channels["valid"].mean() > 0.7
        assert frame["valid_fraction"] == round(float(channels["valid"].mean()), 4)
        assert frame["matched_fraction"] == round(float(channels["matched"].mean()), 4)
        assert 0.3 < frame["matched_fraction"] < frame["valid_fraction"], frame
        assert attributes["wsvd:video"] == m["video"]["id"]
        assert attributes["wsvd:frame"] == frame["frame"]
        assert attributes["wsvd:flow_backend"] == "sgbm"
        assert "x_left - x_right" in attributes["wsvd:convention"]
        assert frame["max_flow"] >= m["recipe"]["frames"]["static_max_flow_px"]
    assert m["flow"]["backend"] == "sgbm"


def _misaligned_run(tmp_path: Path, per: str, search: str = "coarse") -> tuple[dict, Path]:
    """A run over a 10-frame full-SBS Middlebury pan whose right view is 0.6 px low, left
    uncorrected (`[rectify] enabled = false`), with the rig's misalignment measured `per` shot
    or frame, and its frames searched over the `search`
    range (the span a quarter-size match of each finds, or the full one)."""
    videos, out = tmp_path / f"videos_{per}_{search}", tmp_path / f"out_{per}_{search}"
    videos.mkdir()
    middlebury_sbs(videos / "low_right.mp4", frames=10, half=False, vertical_px=0.6)
    recipe = tmp_path / f"{per}_{search}.toml"
    # The right view as decoded: what sgbm's own misalignment field measures (rectify would
    # correct it first: tests/test_rectify.py)
    recipe.write_text(f'[text]\nenabled = false\n[rectify]\nenabled = false\n'
                      f'[flow.options]\nmisalignment = "{per}"\nsearch_range = "{search}"\n')
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe), "--log-level", "warning")
    assert code == 0, output
    return manifests(out)["low_right.mp4"], out


def _scored_frames(manifest: dict, out: Path) -> list[tuple[float, float, float]]:
    """Per kept frame: mean |d - truth| and mean |v - 0.6| over the truth's pixels marked valid,
    and their coverage."""
    truth = [v.disparity for v in render_views(Pair.middlebury(), VIEW, 10)]
    scores = []
    for frame in manifest["shots"][0]["frames"]:
        channels, _ = read_exr(out / frame["disparity"])
        known = np.isfinite(truth[frame["frame"]])
        scored = known & (channels["valid"] > 0.5)
        scores.append((float(np.abs(channels["disparity"] - truth[frame["frame"]])[scored].mean()),
                       float(np.abs(channels["vertical"] - 0.6)[scored].mean()),
                       float(scored.sum() / known.sum())))
    return scores


@pytest.mark.slow
def test_a_shots_frames_are_matched_on_the_misalignment_its_check_measured(tmp_path):
    """The rig's vertical misalignment belongs to the shot: measured once, on its middle frame
    (`misalignment = "shot"`, the default), every kept frame's EXR carries it, and against
    ground truth the frames come out as when each measures its own (`"frame"`): disparity
    within 0.05 px, coverage within 0.01, and the 0.6 px the right view was lowered by no
    further off (0.22-0.23 px on average here, against 0.22-0.26 frame by frame: the fitted
    quadratic is not quite flat). The manifest's flow provenance says which."""
    shot_manifest, shot_out = _misaligned_run(tmp_path, "shot")
    frame_manifest, frame_out = _misaligned_run(tmp_path, "frame")
    assert shot_manifest["flow"]["options"]["misalignment"] == "shot"
    assert frame_manifest["flow"]["options"]["misalignment"] == "frame"
    assert shot_manifest["shots"][0]["metrics"]["misalignment_px"] < 1.0
    per_shot, per_frame = _scored_frames(shot_manifest, shot_out), _scored_frames(
        frame_manifest, frame_out)
    assert len(per_shot) == len(per_frame) >= 5
    for (error, vertical, coverage), (error_f, vertical_f, coverage_f) in zip(
            per_shot, per_frame, strict=True):
        assert error <= 2.0 and coverage >= 0.7, (error, coverage)
        assert abs(error - error_f) <= 0.05 and abs(coverage - coverage_f) <= 0.01
        assert vertical <= min(0.3, vertical_f + 0.02), (vertical, vertical_f)


@pytest.mark.slow
def test_a_shots_frames_are_searched_over_the_span_they_cover(tmp_path):
    """SGBM's cost is proportional to the disparities it searches: a shot's frames are matched
    over the span a quarter-size match of each finds, and a margin (`search_range = "coarse"`,
    the default), not over +-16 % of the width. Against ground truth they come out as when each
    frame searches the full range: over the shot, mean error within 0.05 px and coverage within
    0.01, each frame's error within 0.15 px (a narrower search is a different cost volume, and
    which hard pixels pass the left-right check moves). The manifest's flow provenance says
    which was used."""
    shot_manifest, shot_out = _misaligned_run(tmp_path, "shot")
    full_manifest, full_out = _misaligned_run(tmp_path, "shot", search="full")
    assert shot_manifest["flow"]["options"]["search_range"] == "coarse"
    assert full_manifest["flow"]["options"]["search_range"] == "full"
    narrow, full = _scored_frames(shot_manifest, shot_out), _scored_frames(full_manifest, full_out)
    assert len(narrow) == len(full) >= 5
    errors, coverages = (np.array([[f[k] for f in frames] for frames in (narrow, full)])
                         for k in (0, 2))
    assert np.all(errors[0] <= 2.0) and np.all(coverages[0] >= 0.7), (errors, coverages)
    assert abs(errors[0].mean() - errors[1].mean()) <= 0.05, errors
    assert abs(coverages[0].mean() - coverages[1].mean()) <= 0.01, coverages
    assert np.all(np.abs(errors[0] - errors[1]) <= 0.15), errors


def test_a_frame_whose_matches_leave_the_searched_span_is_searched_over_the_full_range(
        monkeypatch):
    """What the quarter-size match misses (a thin object nearer than the rest) would be cut off
    by the narrow search: where a frame's agreed matches crowd the margin, it is matched again
    over the full range, and comes out exactly as a full search."""
    from wsvdcurate.flow.sgbm import SgbmStereo

    view = next(render_views(Pair.middlebury(), VIEW, 1))
    backend = SgbmStereo()
    full_lr, full_rl, rig = backend.stereo_flows_on_rig(view.left, view.right)
    # a shot's frame: searched over its own span, so not bit-identical, as good against the truth
    flow_lr, _, _ = backend.stereo_flows_on_rig(view.left, view.right, rig)
    assert not np.array_equal(flow_lr, full_lr)
    known = np.isfinite(view.disparity)
    errors = [float(np.abs(-f[..., 0] - view.disparity)[known].mean()) for f in (flow_lr, full_lr)]
    assert abs(errors[0] - errors[1]) <= 0.1, errors
    # the coarse match seeing only the far half of the scene (matching px: about 6 to 38)
    span = backend.coarse_span(*(cv2.resize(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY), (400, 225),
                                            interpolation=cv2.INTER_AREA)
                                 for v in (view.left, view.right)), 64)
    assert span[1] - span[0] > 20, span
    far_half = (span[0], (span[0] + span[1]) / 2 - 6)
    monkeypatch.setattr(SgbmStereo, "coarse_span", lambda self, left, right, reach: far_half)
    flow_lr, flow_rl, _ = backend.stereo_flows_on_rig(view.left, view.right, rig)
    assert np.array_equal(flow_lr, full_lr) and np.array_equal(flow_rl, full_rl)


def test_a_shot_whose_middle_frame_crowds_its_span_searches_the_full_range(monkeypatch):
    """Where the shot's middle frame, searched over its own span, crowds the margin (as 71 of
    the 75 frames of the real VR180 clip did theirs), every frame of the shot searches the full
    range at once, and comes out exactly as a full search, without first paying for the narrow
    one; where it does not, the frames search their own span."""
    from wsvdcurate.flow.sgbm import SgbmStereo

    view = next(render_views(Pair.middlebury(), VIEW, 1))
    backend = SgbmStereo()
    full_lr, full_rl, rig = backend.stereo_flows_on_rig(view.left, view.right)
    assert len(rig) == 6
    spanned = backend.rig_for_shot(view.left, view.right, rig)
    assert spanned == (*rig, 1.0)
    flow_lr, _, _ = backend.stereo_flows_on_rig(view.left, view.right, spanned)
    assert not np.array_equal(flow_lr, full_lr)

    real_span = SgbmStereo.coarse_span
    calls = []

    def far_half(self, left, right, reach):  # the coarse match sees only the far half
        calls.append(left.shape)
        low, high = real_span(self, left, right, reach)
        return low, (low + high) / 2 - 6

    monkeypatch.setattr(SgbmStereo, "coarse_span", far_half)
    crowded = backend.rig_for_shot(view.left, view.right, rig)
    assert crowded == (*rig, 0.0) and len(calls) == 1
    flow_lr, flow_rl, _ = backend.stereo_flows_on_rig(view.left, view.right, crowded)
    assert np.array_equal(flow_lr, full_lr) and np.array_equal(flow_rl, full_rl)
    assert len(calls) == 1  # no span measured, nothing searched twice


def _pixel_type(path: Path) -> str:
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(path))
    try:
        return str(image.spec().format)
    finally:
        image.close()


def test_half_exr_disparity_is_within_rounding_of_float(tmp_path):
    """What the half-float default costs: at most half a unit in the last place."""
    from wsvdcurate.outputs import write_exr

    views = next(render_views(Pair.middlebury(), VIEW, 1))
    disp = compute_disparity(views.left, views.right, create_backend("dis"), 1.0)
    for pixel_type in ("half", "float"):
        write_exr(tmp_path / f"{pixel_type}.exr", {"disparity": disp.disparity}, {}, "zip",
                  pixel_type)
        assert _pixel_type(tmp_path / f"{pixel_type}.exr") == pixel_type
    half = read_exr(tmp_path / "half.exr")[0]["disparity"]
    full = read_exr(tmp_path / "float.exr")[0]["disparity"]
    assert np.array_equal(full, disp.disparity)
    assert np.array_equal(half, disp.disparity.astype(np.float16).astype(np.float32))
    step = np.spacing(np.abs(disp.disparity).astype(np.float16)).astype(np.float32)
    assert np.all(np.abs(half - full) <= step / 2)
    assert (tmp_path / "half.exr").stat().st_size < 0.5 * (tmp_path / "float.exr").stat().st_size


@pytest.mark.slow
def test_static_shot_is_rejected_static(tmp_path):
    """A still stereo frame held for a second: no frame moves 8 px."""
    view = next(render_views(Pair.middlebury(), VIEW, 1))
    encode(tmp_path / "v" / "still.mp4", [side_by_side(view.left, view.right)] * 20)
    (tmp_path / "r.toml").write_text("[text]\nenabled = false\n")
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "1", "--recipe", str(tmp_path / "r.toml"))
    assert code == 0, output
    (shot,) = manifests(tmp_path / "o")["still.mp4"]["shots"]
    assert [r["code"] for r in shot["reasons"]] == ["static"]
    assert shot["frames"] == []


@pytest.mark.slow
def test_vertical_check_ignores_flat_areas_of_real_footage(shared, tmp_path):
    """With the DIS backend (its v is the flow's own, per pixel): fox.mp4, a real full-SBS
    render with a depth-of-field-blurred background: in the blur the
    two flows agree and still drift vertically, 11.7 % of consistent pixels over 1 px. Measured
    where the view has texture both ways, it is under the 10 % limit; the shot is rejected for
    its left-right consistency alone. (A real vertical misalignment still fails: see the 2.5 px
    shift in test_stereo_checks_verdicts.)"""
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "fox.mp4").symlink_to(shared / "stereopix_viewer_examples" / "fox.mp4")
    found = {}
    for texture in ("0.0001", "0"):
        recipe = tmp_path / f"r{texture}.toml"
        recipe.write_text(f"[text]\nenabled = false\n[flow]\nbackend = \"dis\"\n"
                          f"[stereo_checks]\nvertical_min_texture = {texture}\n")
        out = tmp_path / f"out{texture}"
        code, output = run_cli("run", str(tmp_path / "v"), "--out", str(out), "--workers", "1",
                               "--recipe", str(recipe))
        assert code == 0, output
        (shot,) = manifests(out)["fox.mp4"]["shots"]
        found[texture] = shot
    textured, everywhere = found["0.0001"]["metrics"], found["0"]["metrics"]
    assert [r["code"] for r in found["0.0001"]["reasons"]] == ["lr_consistency"]
    assert textured["vertical_fraction"] < 0.10 < everywhere["vertical_fraction"]
    assert "vertical_disparity" in [r["code"] for r in found["0"]["reasons"]]
    assert 0.2 < textured["vertical_support"] < everywhere["vertical_support"]
