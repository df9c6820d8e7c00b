"""Tests for the ONNX flow adapter, run on real flow models built offline (tests/onnx_models.py).

Flow convention under test: flow(a, b) = (u, v) with a(x, y) ~ b(x + u, y + v). For a
rectified stereo pair left(x, y) ~ right(x - d, y), so flow(left, right) has u ~ -d.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import skimage.data
from onnx import TensorProto

from wsvdcurate.flow.onnx import FlowModelError, OnnxFlow

try:  # works whether or not tests/ is a package and whichever way pytest is started
    from tests import onnx_models
except ImportError:
    import onnx_models

SAD_SIZE = (120, 160)  # fixed (H, W) of the stacked NHWC SAD matcher
FIXED_TORCH_SIZE = (96, 128)  # fixed (H, W) of the frozen torch matcher
MARGIN = 16  # border excluded from error statistics: shifted-in content has no match


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("onnx_flow_models")


@pytest.fixture(scope="session")
def torch_matcher(model_dir: Path) -> Path:
    with warnings.catch_warnings():  # tracer/constant-folding chatter from the exporter
        warnings.simplefilter("ignore")
        return onnx_models.export_torch_matcher(model_dir / "torch_matcher.onnx")


@pytest.fixture(scope="session")
def fixed_torch_matcher(model_dir: Path) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return onnx_models.export_torch_matcher(
            model_dir / "torch_matcher_fixed.onnx", fixed_size=FIXED_TORCH_SIZE, max_dx=8, max_dy=4
        )


@pytest.fixture(scope="session")
def sad_matcher(model_dir: Path) -> Path:
    return onnx_models.build_sad_matcher(
        model_dir / "sad_matcher.onnx", height=SAD_SIZE[0], width=SAD_SIZE[1], max_disp=16
    )


@pytest.fixture(scope="session")
def torch_flow(torch_matcher: Path) -> OnnxFlow:
    return OnnxFlow(torch_matcher, input_range="0-1")


@pytest.fixture(scope="session")
def sad_flow(sad_matcher: Path) -> OnnxFlow:
    return OnnxFlow(sad_matcher)


@pytest.fixture(scope="session")
def stereo() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Middlebury motorcycle at 320x213 (not a multiple of 8): left, right, disparity, valid."""
    left, right, disp = skimage.data.stereo_motorcycle()
    width, height = 320, 213
    size = (width, height)
    left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
    right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
    disp = cv2.resize(disp, size, interpolation=cv2.INTER_NEAREST) * (width / disp.shape[1])
    valid = np.isfinite(disp)
    valid[:, :30] = False  # left strip: not visible in the right view at these disparities
    valid[:8], valid[-8:], valid[:, -8:] = False, False, False
    return left, right, disp, valid


def translated_pair(u: float, v: float, height: int = 240, width: int = 320):
    """Two crops of the astronaut photo with b(x, y) = a(x - u, y - v), i.e. flow = (u, v)."""
    src = skimage.data.astronaut()
    x0, y0 = 100, 120

    def crop(du: float, dv: float) -> np.ndarray:
        m = np.float32([[1, 0, x0 - du], [0, 1, y0 - dv]])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        return cv2.warpAffine(src, m, (width, height), flags=flags)

    return crop(0.0, 0.0), crop(u, v)


def endpoint_error(flow: np.ndarray, u: float, v: float) -> np.ndarray:
    err = np.hypot(flow[..., 0] - u, flow[..., 1] - v)
    return err[MARGIN:-MARGIN, MARGIN:-MARGIN]


# --------------------------------------------------------------------------- torch matcher


@pytest.mark.parametrize("shift", [(6.0, -3.0), (-10.25, 0.75), (3.5, 1.5)])
@pytest.mark.parametrize("size", [(240, 320), (187, 250)])  # 187x250 exercises the padding
def test_torch_matcher_recovers_translation(torch_flow, shift, size):
    a, b = translated_pair(*shift, *size)
    flow = torch_flow.flow(a, b)
    assert flow.shape == (*size, 2) and flow.dtype == np.float32
    err = endpoint_error(flow, *shift)
    # Measured: median 0.35-0.63 px, mean 0.8-1.1 px (1/2-res matching, sub-pixel fit bias).
    assert np.median(err) < 0.9
    assert err.mean() < 1.6


def test_low_res_output_is_upsampled_and_scaled(torch_matcher, torch_flow):
    a, b = translated_pair(8.0, -4.0)  # 240x320: a multiple of 8, so no padding is involved
    session = ort.InferenceSession(str(torch_matcher), providers=["CPUExecutionProvider"])
    feed = {
        name: (img.astype(np.float32) / 255).transpose(2, 0, 1)[None]
        for name, img in zip(("image_a", "image_b"), (a, b), strict=True)
    }
    raw = session.run(["flow_lowres"], feed)[0][0].transpose(1, 2, 0)
    assert raw.shape == (120, 160, 2)
    assert np.median(raw[..., 0]) == pytest.approx(4.0, abs=0.1)  # half-res head, half-res px
    flow = torch_flow.flow(a, b)
    expected = cv2.resize(raw, (320, 240), interpolation=cv2.INTER_LINEAR) * 2
    np.testing.assert_allclose(flow, expected, atol=1e-4)
    assert np.median(flow[..., 0]) == pytest.approx(8.0, abs=0.2)
    assert np.median(flow[..., 1]) == pytest.approx(-4.0, abs=0.2)


def test_torch_matcher_stereo_disparity(torch_flow, stereo):
    left, right, disp, valid = stereo
    flow = torch_flow.flow(left, right)
    err = np.abs(flow[..., 0] + disp)[valid]
    # Measured: median 0.41 px, 14 % of pixels off by > 3 px (occlusions, low texture).
    assert np.median(err) < 0.8
    assert np.mean(err > 3) < 0.25
    assert np.median(np.abs(flow[..., 1][valid])) < 0.5


def test_fixed_size_model_rescales_u_and_v(fixed_torch_matcher):
    flow_model = OnnxFlow(fixed_torch_matcher, input_range="0-1")
    assert flow_model.signature.size == FIXED_TORCH_SIZE
    # 168x256 -> 96x128: v is scaled by 1.75 and u by 2.0, so swapped factors would show.
    a, b = translated_pair(8.0, -3.5, 168, 256)
    flow = flow_model.flow(a, b)
    assert flow.shape == (168, 256, 2)
    inner = flow[12:-12, 12:-12]
    assert np.median(inner[..., 0]) == pytest.approx(8.0, abs=0.2)
    assert np.median(inner[..., 1]) == pytest.approx(-3.5, abs=0.2)
    assert np.median(np.hypot(inner[..., 0] - 8.0, inner[..., 1] + 3.5)) < 0.5


# --------------------------------------------------------------------------- SAD matcher


@pytest.mark.parametrize("size", [(240, 320), SAD_SIZE, (187, 250)])
@pytest.mark.parametrize("u", [-8.0, 3.3])
def test_sad_matcher_fixed_size_maps_flow_back(sad_flow, size, u):
    a, b = translated_pair(u, 0.0, *size)
    flow = sad_flow.flow(a, b)
    assert flow.shape == (*size, 2)
    assert np.all(flow[..., 1] == 0)  # horizontal-only matcher
    err = endpoint_error(flow, u, 0.0)
    # Measured: median 0.05-0.11 px, mean 0.10-0.29 px.
    assert np.median(err) < 0.3
    assert err.mean() < 0.6


def test_sad_matcher_raw_output_is_in_model_pixels(sad_matcher, sad_flow):
    a, b = translated_pair(-8.0, 0.0, 187, 250)
    session = ort.InferenceSession(str(sad_matcher), providers=["CPUExecutionProvider"])
    small = [cv2.resize(img, SAD_SIZE[::-1], interpolation=cv2.INTER_AREA) for img in (a, b)]
    raw = session.run(None, {"pair": np.concatenate(small, axis=2)[None].astype(np.float32)})[0]
    assert np.median(raw[0, ..., 0]) == pytest.approx(-8.0 * 160 / 250, abs=0.1)
    assert np.median(sad_flow.flow(a, b)[..., 0]) == pytest.approx(-8.0, abs=0.15)


def test_sad_matcher_stereo_disparity(sad_flow, stereo):
    left, right, disp, valid = stereo
    flow = sad_flow.flow(left, right)
    err = np.abs(flow[..., 0] + disp)[valid]
    # Measured: median 0.50 px, 19 % of pixels off by > 3 px (runs at 160x120 internally).
    assert np.median(err) < 1.0
    assert np.mean(err > 3) < 0.3


# --------------------------------------------------------------------------- batching


def _count_runs(monkeypatch: pytest.MonkeyPatch, flow_model: OnnxFlow) -> list[int]:
    batches: list[int] = []
    real_run = flow_model._session.run

    def run(names, feeds):
        batches.append(next(iter(feeds.values())).shape[0])
        return real_run(names, feeds)

    monkeypatch.setattr(flow_model, "_session", type("S", (), {"run": staticmethod(run)})())
    return batches


def test_flow_many_batches_dynamic_model(torch_matcher, monkeypatch):
    flow_model = OnnxFlow(torch_matcher, input_range="0-1", batch_size=2)
    pairs = [translated_pair(u, v) for u, v in [(6, -3), (3.5, 1.5), (-10.25, 0.75)]]
    pairs += [translated_pair(2.0, 1.0, 187, 250)] * 2  # a second size: its own batch
    singles = [flow_model.flow(a, b) for a, b in pairs]
    batches = _count_runs(monkeypatch, flow_model)
    many = flow_model.flow_many(pairs)
    assert batches == [2, 1, 2]
    assert len(many) == len(pairs)
    for got, want in zip(many, singles, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-4)


def test_flow_many_runs_fixed_batch_one_by_one(sad_flow, monkeypatch):
    pairs = [translated_pair(u, 0.0) for u in (-8.0, -5.0, 3.3)]
    singles = [sad_flow.flow(a, b) for a, b in pairs]
    batches = _count_runs(monkeypatch, sad_flow)
    many = sad_flow.flow_many(pairs)
    assert batches == [1, 1, 1]
    for got, want in zip(many, singles, strict=True):
        np.testing.assert_array_equal(got, want)
    assert sad_flow.flow_many([]) == []


# --------------------------------------------------------------------------- provenance


def test_provenance(torch_matcher, torch_flow, sad_matcher, sad_flow):
    for path, model in ((torch_matcher, torch_flow), (sad_matcher, sad_flow)):
        prov = model.provenance()
        json.dumps(prov)  # goes into dataset manifests
        assert prov["backend"] == OnnxFlow.BACKEND_NAME == "onnx"
        assert prov["model"] == str(path)
        assert prov["model_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    torch_opts = torch_flow.provenance()["options"]
    assert torch_opts["input_layout"] == "nchw" and not torch_opts["stacked_input"]
    assert torch_opts["output"] == "flow_lowres"  # chosen by shape over 'confidence'
    assert torch_opts["model_size"] is None and torch_opts["input_range"] == "0-1"
    assert torch_opts["batch_size"] == 4 and torch_opts["threads"] == 1
    sad_opts = sad_flow.provenance()["options"]
    assert sad_opts["input_layout"] == "nhwc" and sad_opts["stacked_input"]
    assert sad_opts["model_size"] == list(SAD_SIZE) and sad_opts["batch_size"] == 1


# --------------------------------------------------------------------------- preprocessing


@pytest.fixture(scope="session")
def probe(model_dir: Path) -> Path:
    return onnx_models.build_probe(model_dir / "probe.onnx")


def _expected_channels(img: np.ndarray, options: dict) -> np.ndarray:
    x = img[..., ::-1] if options.get("channel_order", "rgb").lower() == "bgr" else img
    x = x.astype(np.float64)
    x = {"0-1": x / 255, "-1-1": x / 127.5 - 1}.get(options.get("input_range"), x)
    return (x - options.get("mean", 0.0)) / options.get("std", 1.0)


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"input_range": "0-1", "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225]},
        {"input_range": "-1-1", "channel_order": "bgr"},
        {"input_range": "0-255", "mean": 127.5, "channel_order": "BGR", "flow_scale": -2.0},
    ],
)
def test_preprocessing_options(probe, options):
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 256, (2, 29, 43, 3), dtype=np.uint8)  # odd size: pad + crop
    flow = OnnxFlow(probe, **options).flow(a, b)
    scale = options.get("flow_scale", 1.0)
    # The probe returns (a channel 0, b channel 2) exactly as the model received them.
    want_u = scale * _expected_channels(a, options)[..., 0]
    want_v = scale * _expected_channels(b, options)[..., 2]
    np.testing.assert_allclose(flow[..., 0], want_u, rtol=1e-5, atol=1e-6)  # float32 rounding
    np.testing.assert_allclose(flow[..., 1], want_v, rtol=1e-5, atol=1e-6)


def test_float16_inputs(model_dir):
    path = onnx_models.build_probe(model_dir / "probe16.onnx", elem_type=TensorProto.FLOAT16)
    flow_model = OnnxFlow(path, input_range="0-1")
    assert flow_model.provenance()["options"]["input_dtype"] == "float16"
    a, b = np.random.default_rng(1).integers(0, 256, (2, 24, 40, 3), dtype=np.uint8)
    flow = flow_model.flow(a, b)
    assert flow.dtype == np.float32
    np.testing.assert_allclose(flow[..., 0], a[..., 0] / 255, atol=1e-3)


def test_symbolic_channel_axis_needs_input_layout(model_dir):
    path = onnx_models.build_probe(model_dir / "probe_sym.onnx", symbolic_channels=True)
    with pytest.raises(FlowModelError, match="input_layout"):
        OnnxFlow(path)
    a, b = np.random.default_rng(2).integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)
    flow = OnnxFlow(path, input_layout="NCHW").flow(a, b)
    np.testing.assert_array_equal(flow[..., 1], b[..., 2].astype(np.float32))


# --------------------------------------------------------------------------- errors


def test_missing_model_file(tmp_path):
    with pytest.raises(FlowModelError, match=r"not found: .*nope\.onnx; check the path"):
        OnnxFlow(tmp_path / "nope.onnx")


def test_corrupt_model_file(tmp_path):
    path = tmp_path / "broken.onnx"
    path.write_bytes(b"this is not a protobuf")
    with pytest.raises(FlowModelError, match=r"could not load .*re-export"):
        OnnxFlow(path)


def test_unrecognised_signature(model_dir):
    path = onnx_models.build_single_channel_model(model_dir / "gray.onnx")
    with pytest.raises(FlowModelError) as info:
        OnnxFlow(path)
    message = str(info.value)
    assert "gray" in message and "expected two image inputs" in message
    assert "input_layout=" in message and "output=" in message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("options", "pattern"),
    [
        ({"input_rnage": "0-1"}, "unknown ONNX flow option.*valid options"),
        ({"input_range": "0-2"}, "input_range must be one of"),
        ({"input_layout": "chw"}, "input_layout must be one of"),
        ({"mean": [1, 2]}, "1 or 3 values"),
        ({"std": 0}, "std must be positive"),
        ({"batch_size": 0}, "batch_size must be a positive integer"),
        ({"output": "nope"}, r"no output 'nope'.*confidence.*flow_lowres"),
        ({"output": 5}, "out of range"),
    ],
)
def test_bad_options(torch_matcher, options, pattern):
    with pytest.raises(FlowModelError, match=pattern):
        OnnxFlow(torch_matcher, **options)


@pytest.mark.parametrize(("model", "layout"), [("sad_matcher", "nchw"), ("torch_matcher", "nhwc")])
def test_contradictory_input_layout(request, model, layout):
    with pytest.raises(FlowModelError, match=f"input_layout='{layout}' expects .* drop input_lay"):
        OnnxFlow(request.getfixturevalue(model), input_layout=layout)


def test_wrong_output_choice_is_reported_at_run_time(torch_matcher):
    # 'confidence' has one channel: chosen, it reads as a stereo model's disparity unless the
    # kind is forced, and as flow it fails when it runs.
    chosen = OnnxFlow(torch_matcher, output=0).provenance()["options"]
    assert chosen["kind"] == "stereo" and "'confidence' is (N,1,H,W" in chosen["kind_reason"]
    flow_model = OnnxFlow(torch_matcher, output=0, kind="flow")
    a, b = translated_pair(1.0, 0.0, 64, 64)
    with pytest.raises(FlowModelError, match=r"expected \(N,2,H,W\).*output="):
        flow_model.flow(a, b)
    assert OnnxFlow(torch_matcher, output=1).signature.output_name == "flow_lowres"


def test_run_time_failure_says_what_to_check(model_dir):
    path = onnx_models.build_size_locked_probe(model_dir / "locked.onnx", height=16, width=24)
    flow_model = OnnxFlow(path)
    a, b = np.random.default_rng(3).integers(0, 256, (2, 16, 24, 3), dtype=np.uint8)
    assert flow_model.flow(a, b).shape == (16, 24, 2)  # the size it was "traced" at
    big = np.zeros((20, 30, 3), np.uint8)  # padded to 24x32, which the model cannot take
    with pytest.raises(FlowModelError, match=r"failed to run .*check input_layout"):
        flow_model.flow(big, big)


def test_bad_images(torch_flow):
    a, b = translated_pair(1.0, 0.0, 32, 32)
    with pytest.raises(ValueError, match="same size"):
        torch_flow.flow(a, b[:16])
    with pytest.raises(ValueError, match=r"uint8 RGB \(H, W, 3\)"):
        torch_flow.flow(a.astype(np.float32), b)


def test_extra_inputs_feed_a_raft_style_iters_input(model_dir, sad_matcher, sad_flow, stereo):
    """A third input that is not an image (RAFT's `iters`): named in extra_inputs it is fed a
    constant and the flow is the model's; not named, the error says how to feed it."""
    path = onnx_models.add_iters_input(sad_matcher, model_dir / "sad_iters.onnx")
    feed_it = r"\[iters .*not images.*extra_inputs=\{.iters.: ...\}"
    with pytest.raises(FlowModelError, match=feed_it):
        OnnxFlow(path)
    with pytest.raises(FlowModelError, match=r"\['steps'\].*does not have"):
        OnnxFlow(path, extra_inputs={"steps": 12})
    flow_model = OnnxFlow(path, extra_inputs={"iters": 12})
    left, right = stereo[0], stereo[1]
    assert np.array_equal(flow_model.flow(left, right), sad_flow.flow(left, right))
    options = flow_model.provenance()["options"]
    assert options["extra_inputs"] == {"iters": [12]} and options["inputs"] == ["pair"]


# --------------------------------------------------------------------------- outputs, providers


def test_of_several_flow_outputs_the_last_is_taken_and_said(model_dir, sad_matcher, sad_flow,
                                                            stereo, caplog):
    """flow_iter0..2, all (1,H,W,2), as a RAFT export lists its refinements: the refined last
    one is the flow (the first is all zero), the log and the provenance say which and why, and
    output= still chooses."""
    path = onnx_models.add_refinement_outputs(sad_matcher, model_dir / "sad_refinements.onnx")
    left, right = stereo[0], stereo[1]
    with caplog.at_level("INFO", logger="wsvdcurate"):
        flow_model = OnnxFlow(path)
    assert flow_model.signature.output_name == "flow_iter2"
    assert np.array_equal(flow_model.flow(left, right), sad_flow.flow(left, right))
    assert "using output 'flow_iter2', the last of 3 flow-shaped outputs" in caplog.text
    options = flow_model.provenance()["options"]
    assert options["output"] == "flow_iter2"
    assert options["output_reason"].startswith("the last of 3 flow-shaped outputs ['flow_iter0'")
    first = OnnxFlow(path, output="flow_iter0")
    assert not first.flow(left, right).any()  # what taking the first would have given
    assert first.provenance()["options"]["output_reason"] == "given: output='flow_iter0'"
    assert sad_flow.provenance()["options"]["output_reason"].startswith("the only flow-shaped")


def test_providers_go_to_onnxruntime(sad_matcher, sad_flow, stereo):
    flow_model = OnnxFlow(sad_matcher, providers=["CPUExecutionProvider"])
    assert flow_model.provenance()["options"]["providers"] == ["CPUExecutionProvider"]
    left, right = stereo[0], stereo[1]
    assert np.array_equal(flow_model.flow(left, right), sad_flow.flow(left, right))


def test_an_unavailable_provider_is_refused_naming_those_there_are(sad_matcher):
    import onnxruntime as ort

    with pytest.raises(FlowModelError) as raised:
        OnnxFlow(sad_matcher, providers=["CUDAExecutionProvider", "CPUExecutionProvider"])
    message = str(raised.value)
    assert "['CUDAExecutionProvider'] are not available" in message
    assert str(ort.get_available_providers()) in message and "onnxruntime-gpu" in message
    with pytest.raises(FlowModelError, match="providers must be a list"):
        OnnxFlow(sad_matcher, providers="CPUExecutionProvider")
