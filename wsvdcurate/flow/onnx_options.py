"""The ONNX backend's options: their defaults and their checks.

`check_options` takes the options given to the backend (`OnnxFlow(path, **options)`, a recipe's
flow options) and returns all of them, the defaults filled in and the values normalised
(choices in lower case, per-channel values as lists of 3, floats), or raises `FlowModelError`
naming the option and what it accepts.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .onnx_signature import CPU_PROVIDER, KINDS, FlowModelError

_RANGES = ("0-1", "0-255", "-1-1")
_LAYOUTS = ("nchw", "nhwc")
_DEFAULTS: dict[str, Any] = {
    "input_layout": None,
    "output": None,
    "output_layout": None,
    "input_range": "0-255",
    "mean": None,
    "std": None,
    "channel_order": "rgb",
    "pad_multiple": 8,
    "flow_scale": 1.0,
    "batch_size": 4,
    "extra_inputs": None,  # {input name: constant}, for inputs that are not images
    "providers": None,  # onnxruntime execution providers, in order of preference [CPU]
    # stereo models
    "kind": None,  # "flow" | "stereo"; read from the output's shape when not given
    "max_disparity_px": None,  # the model's range at its input size [metadata, else 192]
    "sign": 1,  # -1 for a model that returns x_right - x_left
    "disparity_margin_px": 8.0,  # kept either side of the pair's measured range, model px
    "vertical_search_px": 3,  # the rig-misalignment search (as the sgbm backend's); 0: none
    "vertical_window": 7,
    "vertical_scale": 0.625,  # of the view, where it is measured (the sgbm backend's scale)
}


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(_DEFAULTS))
    if unknown:
        raise FlowModelError(
            f"unknown ONNX flow option(s) {unknown}; valid options are {sorted(_DEFAULTS)}"
        )
    opts = {**_DEFAULTS, **options}
    _check_choice(opts, "input_layout", (None, *_LAYOUTS))
    _check_choice(opts, "output_layout", (None, *_LAYOUTS))
    _check_choice(opts, "input_range", _RANGES)
    _check_choice(opts, "channel_order", ("rgb", "bgr"))
    for key in ("mean", "std"):
        opts[key] = _per_channel(key, opts[key])
    if opts["std"] is not None and min(opts["std"]) <= 0:
        raise FlowModelError(f"std must be positive, got {opts['std']}")
    for key in ("pad_multiple", "batch_size"):
        if isinstance(opts[key], bool) or not isinstance(opts[key], int) or opts[key] < 1:
            raise FlowModelError(f"{key} must be a positive integer, got {opts[key]!r}")
    opts["flow_scale"] = float(opts["flow_scale"])
    _check_stereo_options(opts)
    extra = opts["extra_inputs"] or {}
    if not isinstance(extra, dict) or not all(isinstance(k, str) for k in extra):
        raise FlowModelError(f"extra_inputs must map input names to values, got {extra!r}")
    opts["extra_inputs"] = dict(extra) or None
    providers = opts["providers"]
    if providers is not None and (isinstance(providers, str) or not providers or not all(
            isinstance(p, str) for p in providers)):
        raise FlowModelError(f"providers must be a list of onnxruntime execution provider names "
                             f"(e.g. ['CUDAExecutionProvider', '{CPU_PROVIDER}']), got "
                             f"{providers!r}")
    opts["providers"] = list(providers) if providers else None
    return opts


def _check_stereo_options(opts: dict[str, Any]) -> None:
    _check_choice(opts, "kind", (None, *KINDS))
    if opts["sign"] not in (1, -1) or isinstance(opts["sign"], bool):
        raise FlowModelError(f"sign must be 1 (the model returns x_left - x_right) or -1 "
                             f"(x_right - x_left), got {opts['sign']!r}")
    for key in ("max_disparity_px", "disparity_margin_px"):
        value = opts[key]
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or value < 0 or (
                key == "max_disparity_px" and value == 0):
            raise FlowModelError(f"{key} is in pixels at the model's input size and must be "
                                 f"positive, got {value!r}")
        opts[key] = float(value)
    for key in ("vertical_search_px", "vertical_window"):
        value = opts[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0 or (
                key == "vertical_window" and value % 2 == 0):
            raise FlowModelError(f"{key} must be a non-negative integer (the window odd), got "
                                 f"{value!r}")
    scale = opts["vertical_scale"]
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0.1 <= scale <= 1:
        raise FlowModelError(f"vertical_scale must lie in [0.1, 1] (of the view), got {scale!r}")
    opts["vertical_scale"] = float(scale)


def _check_choice(opts: dict[str, Any], key: str, allowed: tuple) -> None:
    if isinstance(opts[key], str):
        opts[key] = opts[key].lower()
    if opts[key] not in allowed:
        shown = [a for a in allowed if a is not None]
        raise FlowModelError(f"{key} must be one of {shown}, got {opts[key]!r}")


def _per_channel(key: str, value: Any) -> list[float] | None:
    # Accept a scalar or one value per RGB channel; keep a JSON-friendly list.
    if value is None:
        return None
    values = np.atleast_1d(np.asarray(value, dtype=np.float64)).ravel()
    if values.size == 1:
        values = np.repeat(values, 3)
    if values.size != 3:
        raise FlowModelError(f"{key} needs 1 or 3 values (per channel), got {value!r}")
    return [float(v) for v in values]

