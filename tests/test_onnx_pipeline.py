"""`[flow] backend = "onnx:PATH"` end to end: a real ONNX matcher drives the stereo checks."""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import pytest
from conftest import manifests, run_cli
from fixtures import middlebury_sbs

try:
    from tests import onnx_models
except ImportError:  # tests/ is not a package under pytest's default rootdir import
    import onnx_models

from wsvdcurate.outputs import read_exr
from wsvdcurate.units import worker as pipeline


@pytest.mark.slow
def test_onnx_backend_runs_the_pipeline_and_is_recorded(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = onnx_models.export_torch_matcher(tmp_path / "matcher.onnx", max_dx=40)
    middlebury_sbs(tmp_path / "videos" / "pan.mp4", frames=10, half=False)
    recipe = tmp_path / "onnx.toml"
    recipe.write_text(f'[flow]\nbackend = "onnx:{model}"\n[flow.options]\ninput_range = "0-1"\n'
                      "[text]\nenabled = false\n[frames]\nstride = 4\n"
                      # a toy integer-ish matcher: looser checks, as a user would set them
                      "[stereo_checks]\nmax_vertical_fraction = 0.3\nmin_lr_fraction = 0.5\n")
    out = tmp_path / "out"
    code, output = run_cli("run", str(tmp_path / "videos"), "--out", str(out), "--workers", "2",
                           "--recipe", str(recipe), "--log-level", "warning")
    assert code == 0, output
    m = manifests(out)["pan.mp4"]
    # The provenance comes back from the worker that ran the model; this process only built it
    # once, to check it before the run, and keeps none (of this model: tests run before this one
    # in the same process may have kept theirs).
    assert not any(str(model) in key for key in pipeline._BACKENDS)
    assert m["flow"]["backend"] == "onnx"
    assert m["flow"]["options"]["inputs"]  # read from the model's signature, in the worker
    assert m["flow"]["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert m["flow"]["options"]["input_range"] == "0-1"
    (shot,) = m["shots"]
    assert shot["status"] == "accepted", (shot["reasons"], shot["metrics"])
    assert shot["metrics"]["disparity_min"] > 0  # the pair without offset: all disparities > 0
    assert 35 < shot["metrics"]["disparity_range"] < 60  # ground truth spans ~47 px here
    channels, attributes = read_exr(out / shot["frames"][0]["disparity"])
    assert attributes["wsvd:flow_backend"] == f"onnx:{model}"
    assert np.nanmedian(channels["disparity"][channels["valid"] > 0]) > 10


def test_an_unavailable_provider_stops_the_run_before_any_video(tmp_path):
    """On the CLI: exit 2 naming the providers there are, and nothing written."""
    model = onnx_models.build_sad_matcher(tmp_path / "sad.onnx", height=120, width=160,
                                          max_disp=16)
    middlebury_sbs(tmp_path / "videos" / "pan.mp4", frames=4)
    recipe = tmp_path / "gpu.toml"
    recipe.write_text(f'[flow]\nbackend = "onnx:{model}"\n[flow.options]\n'
                      'providers = ["TensorrtExecutionProvider", "CUDAExecutionProvider"]\n')
    out = tmp_path / "out"
    code, output = run_cli("run", str(tmp_path / "videos"), "--out", str(out), "--recipe",
                           str(recipe))
    assert code == 2, output
    assert "[flow] cannot be used" in output and "are not available" in output
    assert "CPUExecutionProvider" in output  # among those this onnxruntime has
    assert not (out / "manifests").exists()


def test_units_ask_for_a_gpu_only_where_a_flow_runs_on_one():
    from wsvdcurate.recipe import Recipe

    def recipe(backend: str, providers: list[str] | None) -> Recipe:
        options = {"providers": providers} if providers else {}
        return Recipe.model_validate({"flow": {"backend": backend, "options": options}})

    assert pipeline.flow_uses_gpu(recipe("onnx:m.onnx", ["CUDAExecutionProvider",
                                                        "CPUExecutionProvider"]))
    assert not pipeline.flow_uses_gpu(recipe("onnx:m.onnx", ["CPUExecutionProvider"]))
    assert not pipeline.flow_uses_gpu(recipe("onnx:m.onnx", None))
    assert not pipeline.flow_uses_gpu(recipe("sgbm", None))
