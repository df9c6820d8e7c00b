"""`[flow] backend = "onnx:PATH"` with a stereo network: one-channel disparity in three export
layouts, against ground truth (`stereo_gt/`, rendered at 320x176 by `render_views`), against
onnxruntime run on the pair directly, with disparities of both signs (a convergence shift) and
wider than the model's range, and through the pipeline (eye order, checks, EXRs, a failing model).

The networks are tests/onnx_stereo_models.py's cost volume with a soft argmin (R = 48 px unless
said), which, like a real stereo network, returns only d = x_left - x_right in [0, R).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
from conftest import manifests, run_cli
from fixtures import middlebury_sbs, stereo_gt_pair

from wsvdcurate.flow.onnx import FlowModelError, OnnxFlow
from wsvdcurate.flow.onnx_stereo import disparity_window, plan_shifts, shift_columns
from wsvdcurate.manifest import EyeOrder
from wsvdcurate.outputs import read_exr
from wsvdcurate.recipe import Recipe
from wsvdcurate.sample import Pair, ViewFrame, encode, render_views, side_by_side
from wsvdcurate.stages.stereo_checks import compute_disparity, stereo_metrics, texture_strength
from wsvdcurate.units.analysis import analyse_video
from wsvdcurate.video import probe

try:
    from tests import onnx_stereo_models
except ImportError:  # tests/ is not a package under pytest's default rootdir import
    import onnx_stereo_models

SIZE = (320, 176)  # a multiple of 8: the adapter pads nothing, so it can match the bare model
RANGE = 48
OPTIONS = {  # what a user sets for each export (the stacked one returns x_right - x_left)
    "two_nchw": {"input_range": "0-1"},
    "stacked_nhwc": {"input_range": "0-1", "sign": -1},
    "quarter": {"input_range": "0-1"},
}


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("onnx_stereo_models")
    return {layout: onnx_stereo_models.export_stereo_net(folder / f"{layout}.onnx", layout,
                                                         max_disparity=RANGE)
            for layout in onnx_stereo_models.LAYOUTS}


def _view(name: str, offset: float = 0.0) -> ViewFrame:
    pair, _ = stereo_gt_pair(name)
    return list(render_views(pair, SIZE, 2, offset_px=offset))[1]


def _errors(net: OnnxFlow, view: ViewFrame) -> dict[str, float]:
    disp = compute_disparity(view.left, view.right, net, 1.0)
    known = np.isfinite(view.disparity)
    error = np.abs(disp.disparity - view.disparity)
    return {"valid_mean": float(error[known & disp.valid].mean()),
            "median": float(np.median(error[known])), "valid": float(disp.valid.mean()),
            "disparity": disp.disparity}


def _bare_session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _bare_disparity(path: Path, layout: str, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The model run by hand on one pair: normalised to 0-1, in its own layout, and its output
    brought to the image's size and pixels as any user would (a quarter-size map: bilinear,
    times 4)."""
    a, b = (x.astype(np.float32)[None] / 255 for x in (left, right))
    if layout == "stacked_nhwc":
        raw = -_bare_session(path).run(None, {"pair": np.concatenate([a, b], -1)})[0][0, ..., 0]
    else:
        feeds = {"left": a.transpose(0, 3, 1, 2), "right": b.transpose(0, 3, 1, 2)}
        raw = _bare_session(path).run(None, feeds)[0]
        raw = raw[0, 0] if layout == "two_nchw" else raw[0]
    if raw.shape != left.shape[:2]:
        raw = cv2.resize(raw, SIZE, interpolation=cv2.INTER_LINEAR) * (SIZE[0] / raw.shape[1])
    return raw


# Measured (mean error over valid pixels, median over all known; valid fraction): full size
# 1.24 / 0.41 px Middlebury (0.74), 0.44 / 0.33 KITTI (0.61); the quarter-size head 2.43 / 1.23
# (0.81) and 1.23 / 1.10 (0.75).
BOUNDS = {"two_nchw": {"middlebury": 1.6, "kitti": 0.7},
          "stacked_nhwc": {"middlebury": 1.6, "kitti": 0.7},
          "quarter": {"middlebury": 3.0, "kitti": 1.4}}


@pytest.mark.parametrize("layout", onnx_stereo_models.LAYOUTS)
@pytest.mark.parametrize("name", ["middlebury", "kitti"])
def test_each_layout_matches_ground_truth_and_the_bare_model(shared, models, layout, name):
    """Read from the output alone (one channel), each export gives the ground truth's disparity
    within its measured error, and exactly what onnxruntime gives on the pair (the right view
    shifted by the adapter's whole-pixel shift where the pair's low end, less the 8 px margin,
    is below zero; the shift added back): the adapter loses nothing."""
    net = OnnxFlow(models[layout], **OPTIONS[layout])
    options = net.provenance()["options"]
    assert options["kind"] == "stereo" and "as a stereo model's is" in options["kind_reason"]
    assert options["max_disparity_px"] == RANGE
    assert options["max_disparity_reason"] == f"the model's metadata: max_disparity_px={RANGE}"
    view = _view(name)
    found = _errors(net, view)
    assert found["valid_mean"] < BOUNDS[layout][name], found
    assert found["median"] < BOUNDS[layout][name], found
    assert found["valid"] > 0.5, found
    (shift,) = plan_shifts(disparity_window(view.left, view.right), RANGE, 8.0)
    bare = _bare_disparity(models[layout], layout, view.left,
                           shift_columns(view.right, shift)) + shift
    np.testing.assert_allclose(found["disparity"], bare, atol=1e-3)  # float rounding


def test_negative_disparities_come_back_through_the_shift(shared, models):
    """A convergence shift puts a third of Middlebury's disparities below zero (-10.5..16.7 px),
    which a 0..R model cannot return: the right view is shifted by the pair's minimum and the
    shift taken back out. The result is the bare model's on the shifted pair plus the shift,
    and as right below zero as above (measured: 1.25 px over valid pixels, 1.24 unshifted; a
    median of 0.65 px where the truth is below -2 px)."""
    net = OnnxFlow(models["two_nchw"], **OPTIONS["two_nchw"])
    view = _view("middlebury", offset=30.0)
    truth = view.disparity
    negative = np.isfinite(truth) & (truth < -2)
    assert negative.mean() > 0.2
    found = _errors(net, view)
    assert found["valid_mean"] < 1.6, found
    assert np.median(np.abs(found["disparity"] - truth)[negative]) < 1.0
    (shift,) = plan_shifts(disparity_window(view.left, view.right), RANGE, 8.0)
    assert shift < -10  # the window's low end, less the margin
    bare = _bare_disparity(models["two_nchw"], "two_nchw", view.left,
                           shift_columns(view.right, shift)) + shift
    np.testing.assert_allclose(found["disparity"], bare, atol=1e-3)  # float rounding
    unshifted = _bare_disparity(models["two_nchw"], "two_nchw", view.left, view.right)
    assert np.median(np.abs(unshifted - truth)[negative]) > 5  # what the model alone returns


def test_a_pair_wider_than_the_range_takes_two_passes_or_is_refused(shared, tmp_path):
    """Middlebury spans 4.8..31.9 px: with a model of range 24 it takes two shifted passes and
    comes out within 0.3 px of the range-48 model's single pass (measured: 1.90 against 2.43 px
    over valid pixels, medians 1.25 and 1.23); with a range of 8 it would need more than two,
    and is refused with the numbers, not clipped."""
    view = _view("middlebury")
    wide = onnx_stereo_models.export_stereo_net(tmp_path / "r48.onnx", "quarter", max_disparity=48)
    narrow = onnx_stereo_models.export_stereo_net(tmp_path / "r24.onnx", "quarter",
                                                  max_disparity=24)
    one_pass = _errors(OnnxFlow(wide, input_range="0-1"), view)
    two_passes = _errors(OnnxFlow(narrow, input_range="0-1"), view)
    assert two_passes["valid_mean"] < one_pass["valid_mean"] + 0.3, (two_passes, one_pass)
    assert two_passes["median"] < one_pass["median"] + 0.3, (two_passes, one_pass)
    tiny = onnx_stereo_models.export_stereo_net(tmp_path / "r8.onnx", "quarter", max_disparity=8)
    with pytest.raises(FlowModelError, match=r"disparities span .* more than two passes"):
        compute_disparity(view.left, view.right, OnnxFlow(tiny, input_range="0-1"), 1.0)


def test_sign_and_kind_options(shared, models):
    """A model that returns x_right - x_left is wrong without sign = -1; kind forces the kind
    and is recorded as given; a flow-only kind on a stereo model is refused at once."""
    view = _view("kitti")
    unsigned = OnnxFlow(models["stacked_nhwc"], input_range="0-1")
    assert np.median(np.abs(unsigned.disparities([(view.left, view.right)])[0])) > 3
    signed = OnnxFlow(models["stacked_nhwc"], input_range="0-1", sign=-1, kind="stereo")
    options = signed.provenance()["options"]
    assert options["sign"] == -1 and options["kind_reason"] == "given: kind='stereo'"
    with pytest.raises(FlowModelError, match="cannot tell which output is a flow output"):
        OnnxFlow(models["two_nchw"], kind="flow")
    with pytest.raises(FlowModelError, match="sign must be 1"):
        OnnxFlow(models["two_nchw"], sign=2)
    with pytest.raises(FlowModelError, match="max_disparity_px is in pixels"):
        OnnxFlow(models["two_nchw"], max_disparity_px=0)
    given = OnnxFlow(models["two_nchw"], max_disparity_px=64).provenance()["options"]
    assert given["max_disparity_reason"] == "given: max_disparity_px=64"


def test_the_vertical_channel_is_the_rigs_misalignment(shared, models):
    """A stereo network has no vertical channel: v is the sgbm backend's misalignment fit, so
    a rectified pair passes the vertical check and the same pair 2.5 px lower fails it."""
    net = OnnxFlow(models["quarter"], input_range="0-1")
    view = _view("kitti")
    lowered = cv2.warpAffine(view.right, np.float32([[1, 0, 0], [0, 1, 2.5]]), SIZE,
                             borderMode=cv2.BORDER_REFLECT)
    cfg = Recipe().stereo_checks
    for right, fails in ((view.right, False), (lowered, True)):
        metrics = stereo_metrics(compute_disparity(view.left, right, net, 1.0), cfg,
                                 texture_strength(view.left))
        assert (metrics["vertical_fraction"] > cfg.max_vertical_fraction) is fails, metrics


# --------------------------------------------------------------------------- pipeline

STEREO_RECIPE = ("[text]\nenabled = false\n"
                 # the pan moves 10 px a frame at 640 px: 5 px at these 320 px views
                 "[frames]\nstride = 4\nstatic_max_flow_px = 4.0\n"
                 "[stereo_checks]\nworking_width = 320\n"
                 # a toy matcher at 320 px: looser left-right check, as a user would set it
                 "min_lr_fraction = 0.5\n")


CONVERGED = 20.0  # px of the right window's shift in middlebury_sbs: d from -6.4 to +20.3


def _recipe(path: Path, model: Path, extra: str = "") -> Path:
    path.write_text(f'[flow]\nbackend = "onnx:{model}"\n[flow.options]\ninput_range = "0-1"\n'
                    + STEREO_RECIPE + extra)
    return path


def _converged_clip(path: Path, swapped: bool) -> Path:
    """Middlebury with a convergence shift (disparities of both signs), 12 frames of full SBS
    at SIZE a view, its halves swapped (right eye first) or not."""
    pair, _ = stereo_gt_pair("middlebury")
    views = render_views(pair, SIZE, 12, offset_px=20.0)
    return encode(path, [side_by_side(v.right, v.left, half=False) if swapped
                         else side_by_side(v.left, v.right, half=False) for v in views])


def _eye_order(clip: Path, model: Path, matcher: str) -> EyeOrder:
    recipe = Recipe.model_validate({
        "flow": {"backend": f"onnx:{model}", "options": {"input_range": "0-1"}},
        "stereo_checks": {"working_width": SIZE[0]},
        "stereo_format": {"sample_frames": 3, "eye_order_matcher": matcher}})
    order = analyse_video(clip, probe(clip), recipe).format.eye_order
    assert order is not None
    return order


@pytest.mark.parametrize("swapped", [False, True])
def test_a_swapped_clip_is_still_found_swapped(shared, models, tmp_path, swapped):
    """Asked to vote with the stereo model (`eye_order_matcher = "flow"`), the occlusion vote on
    its disparities finds the order (measured with 3 samples: +0.22 over 406 strips, -0.50
    over 549 swapped), and the manifest names the model as the matcher."""
    clip = _converged_clip(tmp_path / "clip.mp4", swapped)
    order = _eye_order(clip, models["two_nchw"], "flow")
    assert order.source == "content", order
    assert order.right_first is swapped and (order.score < 0) is swapped, order
    assert order.matcher == f"onnx:{models['two_nchw']}"


@pytest.mark.parametrize("swapped", [False, True])
def test_the_eye_order_is_voted_by_the_builtin_matcher_whatever_the_flow(shared, models,
                                                                         tmp_path, swapped):
    """The quarter-size head blurs the outlines the vote reads: voting with it, the clip as shot
    scores +0.06 over 156 strips, too little to decide (it is taken as stored for want of
    evidence: `default`). By default the vote is the built-in matcher's whatever `[flow]` is
    (+0.41 over 348 strips, -0.53 over 554 swapped), and the manifest says so."""
    clip = _converged_clip(tmp_path / "clip.mp4", swapped)
    order = _eye_order(clip, models["quarter"], Recipe().stereo_format.eye_order_matcher)
    assert order.matcher == "sgbm"
    assert order.source == "content", order
    assert order.right_first is swapped and (order.score < 0) is swapped, order
    if not swapped:
        weak = _eye_order(clip, models["quarter"], "flow")
        assert weak.source == "default" and abs(weak.score) < abs(order.score), weak


@pytest.mark.slow
def test_a_stereo_model_runs_the_pipeline_and_fails_only_the_shot_it_fails_on(shared, models,
                                                                               tmp_path):
    """Two clips in one run, with the stereo model exported so that it runs at the first clip's
    view size only (a reshape traced at that size). The first clip is converged (disparities of
    both signs): its shot passes the checks and its EXRs hold the ground truth's disparity,
    below zero as above, and the manifest records the kind and why; the second clip's shot is
    rejected `flow_error` with the model's error, and the run goes on."""
    videos = tmp_path / "videos"
    middlebury_sbs(videos / "wide.mp4", frames=6, half=False, size=SIZE, offset_px=CONVERGED)
    middlebury_sbs(videos / "tall.mp4", frames=6, half=False, size=(SIZE[0], 240))
    truth = list(render_views(Pair.middlebury(), SIZE, 6, offset_px=CONVERGED))
    locked = onnx_stereo_models.lock_output_size(models["two_nchw"], tmp_path / "locked.onnx",
                                                 height=SIZE[1], width=SIZE[0])
    recipe = _recipe(tmp_path / "stereo.toml", locked,
                     '[stereo_format]\neye_order = "left_first"\n')
    out = tmp_path / "out"
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe), "--log-level", "warning")
    assert code == 0, output
    found = manifests(out)
    wide, tall = found["wide.mp4"], found["tall.mp4"]
    assert wide["status"] == tall["status"] == "ok"
    (shot,) = wide["shots"]
    assert shot["status"] == "accepted", (shot["reasons"], shot["metrics"])
    assert wide["flow"]["options"]["kind"] == "stereo"
    assert "as a stereo model's is" in wide["flow"]["options"]["kind_reason"]
    frame = shot["frames"][0]
    channels, _ = read_exr(out / frame["disparity"])
    expected = truth[frame["frame"]].disparity
    scored = (channels["valid"] > 0) & np.isfinite(expected)
    assert scored.mean() > 0.5
    assert np.mean(np.abs(channels["disparity"] - expected)[scored]) < 2.0
    negative = scored & (expected < -2)
    assert negative.mean() > 0.1
    assert np.median(np.abs(channels["disparity"] - expected)[negative]) < 1.5
    (failed,) = tall["shots"]
    assert failed["status"] == "rejected"
    (reason,) = failed["reasons"]
    assert reason["code"] == "flow_error"
    assert "onnxruntime failed to run locked.onnx" in reason["message"]


def test_a_stereo_model_cannot_be_the_temporal_flow(shared, models, tmp_path):
    """Motion between frames is two-dimensional: the run refuses a stereo model there before
    any video, saying what to use."""
    middlebury_sbs(tmp_path / "videos" / "pan.mp4", frames=4, size=SIZE)
    recipe = tmp_path / "temporal.toml"
    recipe.write_text(f'[frames.temporal_flow]\nbackend = "onnx:{models["quarter"]}"\n')
    out = tmp_path / "out"
    code, output = run_cli("run", str(tmp_path / "videos"), "--out", str(out), "--recipe",
                           str(recipe))
    assert code == 2, output
    assert "[frames.temporal_flow] cannot be used" in output and "is a stereo model" in output
    assert not (out / "manifests").exists()
