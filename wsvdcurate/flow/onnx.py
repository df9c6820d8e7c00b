"""Flow backend that runs any ONNX flow or stereo network through onnxruntime on the CPU.

The adapter reads the model signature instead of assuming one architecture, so exported
RAFT / NeuFlow / PWC-style models (two image inputs or one stacked 6-channel input, NCHW
or NHWC, fixed or dynamic size, full- or low-resolution flow output) all work with at most
a few options. Inputs that are not images (RAFT's refinement count `iters`, say) are fed the
constants given in ``extra_inputs``. Of several flow-shaped outputs (a RAFT export lists every
refinement's) the last is taken, and said so. ``providers`` hands onnxruntime its execution
providers (CUDA, TensorRT, CPU), checked against those this onnxruntime has.
Flow convention: ``flow(a, b)`` gives (u, v) with a(x, y) ~ b(x + u, y + v).

A stereo network returns one channel, a disparity d = x_left - x_right >= 0 up to its range
(``max_disparity_px`` at its input size; ``sign = -1`` for one that returns x_right - x_left).
The adapter tells the kind from the output (two channels: flow, one: stereo; ``kind`` forces
it) and records why; a stereo model's pairs are shifted into its range and its right-view
disparity comes from the mirrored pair (see ``onnx_stereo``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from ..video import sha256_file

if TYPE_CHECKING:  # onnxruntime itself is imported lazily in _open_session
    import onnxruntime as ort

    from .onnx_stereo import StereoSettings

__all__ = ["CPU_PROVIDER", "DEFAULT_MAX_DISPARITY_PX", "FlowModelError", "OnnxFlow"]

log = logging.getLogger("wsvdcurate")
CPU_PROVIDER = "CPUExecutionProvider"

_RANGES = ("0-1", "0-255", "-1-1")
_LAYOUTS = ("nchw", "nhwc")
_KINDS = ("flow", "stereo")
DEFAULT_MAX_DISPARITY_PX = 192  # the range most stereo networks are trained with
# Model metadata keys (onnx metadata_props) an export may state its disparity range under.
_RANGE_METADATA = ("max_disparity_px", "max_disparity", "max_disp")
_DTYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16}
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
_EXTRA_DTYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16,
                 "tensor(double)": np.float64, "tensor(int64)": np.int64,
                 "tensor(int32)": np.int32, "tensor(bool)": np.bool_}
_SIGNATURE_HINT = (
    "expected two image inputs (N,3,H,W) / (N,H,W,3) or one stacked 6-channel input "
    "(N,6,H,W) / (N,H,W,6); pass input_layout='nchw'|'nhwc' if the channel axis is "
    "symbolic, output=<name|index> to choose the flow output, or extra_inputs={name: value} "
    "for inputs that are not images (e.g. extra_inputs={iters = 12} for RAFT)"
)


class FlowModelError(ValueError):
    """The ONNX model or its options cannot be used as a flow model (message says why)."""


@dataclass(frozen=True)
class _Signature:
    """What the adapter learnt from the model's inputs and outputs."""

    input_names: tuple[str, ...]
    stacked: bool  # one 6-channel input holding concat(a, b) along channels
    layout: str  # "nchw" | "nhwc"
    dtype: type
    size: tuple[int | None, int | None]  # fixed (H, W) per axis, None where dynamic
    batch: int | None  # fixed batch size, None where dynamic
    output_name: str
    output_reason: str  # why that output is the flow, for the provenance
    kind: str  # "flow" | "stereo"
    kind_reason: str
    extra: dict[str, np.ndarray]  # constants fed to the inputs that are not images


class OnnxFlow:
    """Flow backend for ONNX models; see the module docstring for what it accepts."""

    BACKEND_NAME = "onnx"

    def __init__(self, path: str | Path, *, threads: int = 1, **options: Any) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FlowModelError(
                f"ONNX flow model not found: {self.path}; check the path, or export/download "
                "the model to that location first"
            )
        self.threads = int(threads)
        self.options = _check_options(options)
        self._session = _open_session(self.path, self.threads, self.options["providers"])
        self.signature = _read_signature(self._session, self.options)
        self.max_disparity_px, self.max_disparity_reason = _disparity_range(
            self._session, self.options["max_disparity_px"])
        self.model_sha256 = sha256_file(self.path)
        self._buffers: list[np.ndarray] | None = None

    # ----------------------------------------------------------------- public API

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Flow from ``a`` to ``b`` as float32 (H, W, 2) in pixels of the input images (of a
        stereo model: ``a`` is the left view, ``b`` the right one)."""
        if self.signature.kind == "stereo":
            return self.stereo_flows(a, b)[0]
        return self._run_chunk([(a, b)])[0]

    def flow_many(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """Flow for each pair, batched when the model's batch dimension allows it."""
        if self.signature.kind == "stereo":
            return [self.flow(a, b) for a, b in pairs]
        results: list[np.ndarray] = []
        for chunk in _chunks(list(pairs), self._chunk_size()):
            results.extend(self._run_chunk(chunk))
        return results

    def stereo_flows(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """flow(left, right) and flow(right, left) of a view pair: of a flow model, both run as
        one batch; of a stereo model, its disparities of the pair and of the mirrored pair,
        shifted into its range, with the rig's vertical misalignment as v."""
        if self.signature.kind == "flow":
            flow_lr, flow_rl = self.flow_many([(left, right), (right, left)])
            return flow_lr, flow_rl
        _check_pair(left, right)
        from .onnx_stereo import DisparitySpreadError, stereo_pair_flows

        try:
            return stereo_pair_flows(left, right, self.disparities, self._stereo_settings(left))
        except DisparitySpreadError as exc:
            raise FlowModelError(f"{self.path.name}: {exc}") from exc

    def disparities(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """A stereo model's d = x_first - x_second for each pair, float32 (H, W) in pixels of the
        input images, as the model returns it (its range, unshifted; ``sign`` applied)."""
        if self.signature.kind != "stereo":
            raise FlowModelError(f"{self.path.name} is a flow model ({self.signature.kind_reason})"
                                 ": it has no disparity output; kind='stereo' forces one")
        results: list[np.ndarray] = []
        for chunk in _chunks(list(pairs), self._chunk_size()):
            raw, work, image = self._infer(chunk)
            found = _as_disparity(raw)[: len(chunk)]
            results.extend(self._to_image_disparity(d, work, image) for d in found)
        return results

    def provenance(self) -> dict:
        """Everything needed to reproduce the flow: model file, hash and effective options."""
        sig = self.signature
        effective = dict(self.options)
        effective.update(
            extra_inputs={k: v.tolist() for k, v in sig.extra.items()} or None,
            input_layout=sig.layout,
            inputs=list(sig.input_names),
            stacked_input=sig.stacked,
            input_dtype=np.dtype(sig.dtype).name,
            model_size=None if sig.size == (None, None) else list(sig.size),
            output=sig.output_name,
            output_reason=sig.output_reason,
            kind=sig.kind,
            kind_reason=sig.kind_reason,
            providers=self._session.get_providers(),
            batch_size=self._chunk_size(),
            threads=self.threads,
        )
        if sig.kind == "stereo":
            effective.update(max_disparity_px=self.max_disparity_px,
                             max_disparity_reason=self.max_disparity_reason)
        else:  # options that only a stereo model's pass reads
            for key in ("max_disparity_px", "sign", "disparity_margin_px", "vertical_search_px",
                        "vertical_window", "vertical_scale"):
                effective.pop(key)
        return {
            "backend": self.BACKEND_NAME,
            "model": str(self.path),
            "model_sha256": self.model_sha256,
            "options": effective,
        }

    # ----------------------------------------------------------------- internals

    def _chunk_size(self) -> int:
        # A fixed batch dim dictates the chunk size; a dynamic one takes the user's choice.
        return self.signature.batch or self.options["batch_size"]

    def _run_chunk(self, pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        raw, work, image = self._infer(pairs)
        flows = _as_nhwc_flow(raw, self.options["output_layout"])[: len(pairs)]
        return [self._to_image_flow(f, work, image) for f in flows]

    def _infer(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]
               ) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
        """The model's raw output for a batch of pairs of one size, the work size it ran at
        and the images' size."""
        img_h, img_w = _check_pair(*pairs[0])
        for a, b in pairs[1:]:
            if _check_pair(a, b) != (img_h, img_w):
                raise ValueError("all pairs in one batch must share an image size")
        work = self._work_size(img_h, img_w)
        return self._run(self._feeds(pairs, work)), work, (img_h, img_w)

    def _stereo_settings(self, image: np.ndarray) -> StereoSettings:
        from .onnx_stereo import EDGE_PX, StereoSettings

        # max_disparity_px and the margin are at the model's input size: in image pixels they
        # scale with the width ratio, as the model's disparities do.
        scale = image.shape[1] / self._work_size(*image.shape[:2])[1]
        opts = self.options
        return StereoSettings(reach_px=self.max_disparity_px * scale,
                              margin_px=opts["disparity_margin_px"] * scale,
                              edge_px=EDGE_PX * scale,
                              vertical_search_px=opts["vertical_search_px"],
                              vertical_window=opts["vertical_window"],
                              vertical_scale=opts["vertical_scale"])

    def _run(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        try:
            return self._session.run([self.signature.output_name], feeds)[0]
        except Exception as exc:  # ORT's own error types; add what the user can change
            shapes = {name: arr.shape for name, arr in feeds.items()}
            raise FlowModelError(
                f"onnxruntime failed to run {self.path.name} on inputs {shapes}: "
                f"{str(exc).strip()}; check input_layout and that the model accepts this image "
                "size (pad_multiple)"
            ) from exc

    def _work_size(self, img_h: int, img_w: int) -> tuple[int, int]:
        # Fixed model axes force a resize; dynamic axes keep the image size (padded later).
        fixed_h, fixed_w = self.signature.size
        return fixed_h or img_h, fixed_w or img_w

    def _input_buffers(self, shape: tuple[int, ...]) -> list[np.ndarray]:
        """One array per image input, kept from call to call while the shape holds: fresh
        arrays of this size cost page faults on every call (onnxruntime reads them only while
        it runs)."""
        if self._buffers is None or self._buffers[0].shape != shape:
            self._buffers = [np.empty(shape, self.signature.dtype)
                             for _ in self.signature.input_names]
        return self._buffers

    def _fit(self, img: np.ndarray, work: tuple[int, int]) -> np.ndarray:
        """uint8 RGB (H, W, 3) resized to the work size and edge-padded to the model's multiple
        (padding the uint8 image: the normalisation is per pixel, so it commutes)."""
        if img.shape[:2] != work:
            shrink = work[0] < img.shape[0] or work[1] < img.shape[1]
            interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            img = cv2.resize(img, (work[1], work[0]), interpolation=interp)
        pad_h, pad_w = self._padding(work)
        if pad_h or pad_w:
            img = np.pad(img, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
        return img

    def _padding(self, work: tuple[int, int]) -> tuple[int, int]:
        # Only dynamic axes are padded; networks with strided pyramids need a multiple.
        mult = self.options["pad_multiple"]
        return tuple(
            0 if fixed else (-length) % mult
            for fixed, length in zip(self.signature.size, work, strict=True)
        )

    def _feeds(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]],
               work: tuple[int, int]) -> dict[str, np.ndarray]:
        """The model's inputs for the pairs: each image normalised straight into its place in
        the batch, in the model's layout and dtype (one pass over the pixels)."""
        sig = self.signature
        pad_h, pad_w = self._padding(work)
        h, w = work[0] + pad_h, work[1] + pad_w
        count, total = len(pairs), max(len(pairs), sig.batch or 0)
        channels = 6 if sig.stacked else 3
        shape = (total, channels, h, w) if sig.layout == "nchw" else (total, h, w, channels)
        arrays = self._input_buffers(shape)
        scale, offset = _affine(self.options)
        source = (2, 1, 0) if self.options["channel_order"] == "bgr" else (0, 1, 2)
        for i, pair in enumerate(pairs):
            for k, img in enumerate(pair):
                target = arrays[0] if sig.stacked else arrays[k]
                planes = cv2.split(self._fit(img, work))  # contiguous planes: 2x faster
                for c, src in enumerate(source):
                    channel = 3 * k + c if sig.stacked else c
                    out = target[i, channel] if sig.layout == "nchw" else target[i, ..., channel]
                    np.multiply(planes[src], scale[c], out=out, casting="unsafe")
                    if offset[c]:
                        out += offset[c]
        for array in arrays:  # a fixed batch larger than the request: copies, dropped later
            array[count:] = array[count - 1]
        return {**dict(zip(sig.input_names, arrays, strict=True)), **sig.extra}

    def _to_image_flow(
        self, flow: np.ndarray, work: tuple[int, int], image: tuple[int, int]
    ) -> np.ndarray:
        """Model-output flow -> float32 (H, W, 2) flow in input-image pixels."""
        flow = flow.astype(np.float32) * np.float32(self.options["flow_scale"])
        pad_h, pad_w = self._padding(work)
        flow = _resize_flow(flow, work[0] + pad_h, work[1] + pad_w)  # low-res heads
        flow = flow[: work[0], : work[1]]
        return np.ascontiguousarray(_resize_flow(flow, *image))

    def _to_image_disparity(
        self, disparity: np.ndarray, work: tuple[int, int], image: tuple[int, int]
    ) -> np.ndarray:
        """Model-output disparity -> float32 (H, W) d = x_first - x_second in image pixels."""
        scale = self.options["flow_scale"] * self.options["sign"]
        disparity = disparity.astype(np.float32) * np.float32(scale)
        pad_h, pad_w = self._padding(work)
        disparity = _resize_disparity(disparity, work[0] + pad_h, work[1] + pad_w)
        disparity = disparity[: work[0], : work[1]]
        return np.ascontiguousarray(_resize_disparity(disparity, *image))


# --------------------------------------------------------------------------- options


def _check_options(options: dict[str, Any]) -> dict[str, Any]:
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
    _check_choice(opts, "kind", (None, *_KINDS))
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


def _affine(opts: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Per model channel, x_model = x_uint8 * scale + offset: the range scaling, then mean and
    std (in the model's channel order), folded into one multiply-add."""
    scale, offset = {"0-1": (1 / 255, 0.0), "-1-1": (1 / 127.5, -1.0)}.get(
        opts["input_range"], (1.0, 0.0))
    mean = np.asarray(opts["mean"] if opts["mean"] is not None else [0.0] * 3, np.float64)
    std = np.asarray(opts["std"] if opts["std"] is not None else [1.0] * 3, np.float64)
    return (scale / std).astype(np.float32), ((offset - mean) / std).astype(np.float32)


# --------------------------------------------------------------------------- model signature


def _open_session(path: Path, threads: int, providers: list[str] | None
                  ) -> ort.InferenceSession:
    try:
        import onnxruntime as ort  # heavy import, only paid by users of this backend
    except ImportError as exc:
        raise FlowModelError(
            "the onnx flow backend needs onnxruntime; install it with `pip install onnxruntime`"
        ) from exc
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1  # the pipeline parallelises across clips, not inside ORT
    providers = providers or [CPU_PROVIDER]
    _check_providers(providers, ort.get_available_providers())
    try:
        session = ort.InferenceSession(str(path), so, providers=providers)
    except Exception as exc:  # ORT raises its own exception types for corrupt/unsupported files
        raise FlowModelError(
            f"onnxruntime could not load {path}: {str(exc).strip()}; check that the file is a "
            "complete ONNX model (re-export or re-download it)"
        ) from exc
    if providers[0] not in session.get_providers():  # onnxruntime falls back without a word
        raise FlowModelError(
            f"onnxruntime could not start {providers[0]} for {path.name} (it fell back to "
            f"{session.get_providers()}): check the driver and CUDA/cuDNN versions that "
            "onnxruntime-gpu needs, or put the provider that runs first in providers"
        )
    return session


def _check_providers(wanted: list[str], available: list[str]) -> None:
    missing = [p for p in wanted if p not in available]
    if missing:
        raise FlowModelError(
            f"execution provider(s) {missing} are not available in this onnxruntime; it has "
            f"{available}. CUDA and TensorRT need the onnxruntime-gpu package (in place of "
            f"onnxruntime) and a GPU; or set providers = ['{CPU_PROVIDER}']"
        )


def _read_signature(session: ort.InferenceSession, opts: dict[str, Any]) -> _Signature:
    extra = _extra_inputs(session.get_inputs(), opts["extra_inputs"] or {})
    inputs = [i for i in session.get_inputs() if i.name not in extra]
    not_images = [i for i in inputs if i.type not in _DTYPES or len(_dims(i.shape)) != 4]
    if not_images and len(not_images) < len(inputs):
        names = ", ".join(f"{i.name!r}: ..." for i in not_images)
        raise FlowModelError(
            f"input(s) {_describe(not_images)} are not images: feed each a constant with the "
            f"option extra_inputs={{{names}}} (for RAFT, the iters it was exported with)"
        )
    if len(inputs) not in (1, 2):
        raise FlowModelError(
            f"model has {len(inputs)} inputs {_describe(inputs)}; {_SIGNATURE_HINT}"
        )
    stacked = len(inputs) == 1
    channels = 6 if stacked else 3
    dims = [_dims(i.shape) for i in inputs]
    if any(len(d) != 4 for d in dims) or (not stacked and dims[0] != dims[1]):
        raise FlowModelError(f"unrecognised model signature {_describe(inputs)}; {_SIGNATURE_HINT}")
    layout = _detect_layout(dims[0], channels, opts["input_layout"], inputs)
    dtype = _input_dtype(inputs)
    h_ax, w_ax = (2, 3) if layout == "nchw" else (1, 2)
    output_name, output_reason, kind, kind_reason = _pick_output(
        session.get_outputs(), opts["output"], opts["kind"])
    return _Signature(
        input_names=tuple(i.name for i in inputs),
        stacked=stacked,
        layout=layout,
        dtype=dtype,
        size=(dims[0][h_ax], dims[0][w_ax]),
        batch=dims[0][0],
        output_name=output_name,
        output_reason=output_reason,
        kind=kind,
        kind_reason=kind_reason,
        extra=extra,
    )


def _extra_inputs(inputs: Sequence[ort.NodeArg], given: dict[str, Any]) -> dict[str, np.ndarray]:
    """The constants for the inputs named in extra_inputs, in each input's type and shape."""
    by_name = {i.name: i for i in inputs}
    unknown = sorted(set(given) - set(by_name))
    if unknown:
        raise FlowModelError(f"extra_inputs names {unknown}, which the model does not have; "
                             f"its inputs: {_describe(inputs)}")
    arrays = {}
    for name, value in given.items():
        arg = by_name[name]
        if arg.type not in _EXTRA_DTYPES:
            raise FlowModelError(f"input {name} has type {arg.type}; extra_inputs can feed "
                                 f"{sorted(_EXTRA_DTYPES)}")
        array = np.asarray(value, dtype=_EXTRA_DTYPES[arg.type])
        dims = _dims(arg.shape)
        if dims and None not in dims and array.shape != tuple(dims):
            if array.size != int(np.prod(dims)):
                raise FlowModelError(f"extra_inputs[{name!r}] has {array.size} values; input "
                                     f"{name} takes shape {tuple(dims)}")
            array = array.reshape(dims)
        arrays[name] = array
    return arrays


def _dims(shape: Any) -> list[int | None]:
    # ORT reports symbolic dims as strings and unknown ones as None; keep only real sizes.
    if shape is None:
        return []
    return [d if isinstance(d, int) and d > 0 else None for d in shape]


def _detect_layout(
    dims: list[int | None], channels: int, override: str | None, inputs: Sequence[ort.NodeArg]
) -> str:
    candidates = [name for name, axis in (("nchw", 1), ("nhwc", 3)) if dims[axis] == channels]
    if override is not None:
        # The override is for symbolic channel axes; it may not contradict a visible one.
        if candidates and override not in candidates:
            axis = 1 if override == "nchw" else 3
            raise FlowModelError(
                f"input_layout={override!r} expects {channels} channels on axis {axis}, but the "
                f"model is {candidates[0]}: {_describe(inputs)}; drop input_layout or fix it"
            )
        return override
    if not candidates:
        raise FlowModelError(f"unrecognised model signature {_describe(inputs)}; {_SIGNATURE_HINT}")
    return candidates[0]  # (N,3,H,3)-like ties are resolved as NCHW, the common export


def _input_dtype(inputs: Sequence[ort.NodeArg]) -> type:
    types = {i.type for i in inputs}
    if len(types) != 1 or next(iter(types)) not in _DTYPES:
        raise FlowModelError(
            f"model inputs have type(s) {sorted(types)}; only float32 or float16 image inputs "
            "are supported (re-export the model with float inputs)"
        )
    return _DTYPES[types.pop()]


def _pick_output(outputs: Sequence[ort.NodeArg], choice: str | int | None,
                 kind: str | None) -> tuple[str, str, str, str]:
    """The output to use, why it is the one, the model's kind and why."""
    names = [o.name for o in outputs]
    if choice is not None:
        name, reason = _given_output(names, choice)
        found, kind_reason = _kind_of(next(o for o in outputs if o.name == name), kind)
        return name, reason, found, kind_reason
    for candidate in (kind,) if kind else _KINDS:
        shaped = [o.name for o in outputs if _output_kind(o) == candidate]
        if not shaped:
            continue
        kind_reason = (f"given: kind={kind!r}" if kind else
                       f"output {shaped[-1]!r} is {_KIND_SHAPES[candidate]}, as a "
                       f"{candidate} model's is; kind='flow'|'stereo' forces the kind")
        if len(shaped) == 1:
            return (shaped[0], f"the only {candidate}-shaped output {_KIND_SHAPES[candidate]}",
                    candidate, kind_reason)
        # RAFT-like exports list every refinement's output, coarse to refined: the last is the
        # one to use (the first is often the all-zero initial flow).
        reason = (f"the last of {len(shaped)} {candidate}-shaped outputs {shaped} (a refinement "
                  "network lists its refinements in order, the refined one last); "
                  "output=<name|index> chooses another")
        log.info("ONNX %s model: using output %r, %s", candidate, shaped[-1], reason)
        return shaped[-1], reason, candidate, kind_reason
    if len(names) == 1 and _output_kind(outputs[0]) is None:
        # shape unknown, but the only candidate; checked on the first run
        return (names[0], "the model's only output (its shape is checked when it runs)",
                *_kind_of(outputs[0], kind))
    wanted = f"a {kind} output {_KIND_SHAPES[kind]}" if kind else "the flow or disparity"
    raise FlowModelError(
        f"cannot tell which output is {wanted} among {_describe(outputs)}; pass "
        "output=<name|index>" + ("" if kind else " or kind='flow'|'stereo'")
    )


_KIND_SHAPES = {"flow": "(N,2,H,W or N,H,W,2)", "stereo": "(N,1,H,W, N,H,W,1 or N,H,W)"}


def _given_output(names: list[str], choice: str | int) -> tuple[str, str]:
    if isinstance(choice, int | np.integer) and not isinstance(choice, bool):
        choice = int(choice)
        if not -len(names) <= choice < len(names):
            raise FlowModelError(f"output index {choice} out of range; model outputs: {names}")
        return names[choice], f"given: output={choice}"
    if isinstance(choice, str):
        if choice not in names:
            raise FlowModelError(f"model has no output {choice!r}; choose one of {names}")
        return choice, f"given: output={choice!r}"
    raise FlowModelError(f"output must be a name or an index, got {choice!r}")


def _kind_of(output: ort.NodeArg, kind: str | None) -> tuple[str, str]:
    """The kind of a chosen output: as given, else read from its shape (flow if unknown)."""
    if kind:
        return kind, f"given: kind={kind!r}"
    found = _output_kind(output)
    if found is None:
        return "flow", (f"output {output.name!r} has no declared channel axis of 1 or 2: taken "
                        "as flow (kind='stereo' for a stereo model)")
    return found, (f"output {output.name!r} is {_KIND_SHAPES[found]}, as a {found} model's is; "
                   "kind='flow'|'stereo' forces the kind")


def _output_kind(output: ort.NodeArg) -> str | None:
    """'flow' for a two-channel output, 'stereo' for one channel or none (N,H,W), else None."""
    if output.shape is None:
        return None
    dims = _dims(output.shape)
    if len(dims) == 4:
        if 2 in (dims[1], dims[3]):
            return "flow"
        return "stereo" if 1 in (dims[1], dims[3]) else None
    return "stereo" if len(dims) == 3 and dims[2] != 2 else None


def _disparity_range(session: ort.InferenceSession, given: float | None) -> tuple[float, str]:
    """The stereo model's range at its input size: given, else stated in the model's metadata,
    else the common default."""
    if given is not None:
        return given, f"given: max_disparity_px={given:g}"
    metadata = session.get_modelmeta().custom_metadata_map
    for key in _RANGE_METADATA:
        try:
            value = float(metadata[key])
        except (KeyError, ValueError):
            continue
        if value > 0:
            return value, f"the model's metadata: {key}={metadata[key]}"
    return float(DEFAULT_MAX_DISPARITY_PX), (
        f"the default {DEFAULT_MAX_DISPARITY_PX} px: the model states no range (metadata "
        f"{list(_RANGE_METADATA)}); set max_disparity_px to the range it was trained for")


def _describe(args: Sequence[ort.NodeArg]) -> str:
    return "[" + ", ".join(f"{a.name} {tuple(a.shape or ())} {a.type}" for a in args) + "]"


# --------------------------------------------------------------------------- arrays


def _check_pair(a: np.ndarray, b: np.ndarray) -> tuple[int, int]:
    for name, img in (("a", a), ("b", b)):
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(
                f"image {name} must be uint8 RGB (H, W, 3), got {img.dtype} {img.shape}"
            )
    if a.shape != b.shape:
        raise ValueError(f"images must have the same size, got {a.shape} and {b.shape}")
    return a.shape[0], a.shape[1]


def _as_nhwc_flow(raw: np.ndarray, layout: str | None) -> np.ndarray:
    """Model output -> (N, h, w, 2); the layout is read from the array when not given."""
    if raw.ndim == 3:
        raw = raw[None]  # some exports drop the batch axis for batch size 1
    if raw.ndim != 4 or 2 not in (raw.shape[1], raw.shape[3]):
        raise FlowModelError(
            f"flow output has shape {raw.shape}, expected (N,2,H,W) or (N,H,W,2); "
            "pass output=<name|index> to choose another output"
        )
    if layout is None:
        layout = "nchw" if raw.shape[1] == 2 else "nhwc"
    return raw.transpose(0, 2, 3, 1) if layout == "nchw" else raw


def _as_disparity(raw: np.ndarray) -> np.ndarray:
    """Stereo model output -> (N, h, w): (N,1,H,W), (N,H,W,1), (N,H,W) or a batchless (H,W)."""
    if raw.ndim == 2:
        raw = raw[None]
    if raw.ndim == 4 and raw.shape[1] == 1:
        return raw[:, 0]
    if raw.ndim == 4 and raw.shape[3] == 1:
        return raw[..., 0]
    if raw.ndim == 3:
        return raw
    raise FlowModelError(
        f"disparity output has shape {raw.shape}, expected (N,1,H,W), (N,H,W,1) or (N,H,W); "
        "pass output=<name|index> to choose another output, or kind='flow' for a flow model"
    )


def _resize_disparity(disparity: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of a (h, w) disparity, its values scaled by the width ratio."""
    h, w = disparity.shape
    if (h, w) == (height, width):
        return disparity
    out = cv2.resize(disparity, (width, height), interpolation=cv2.INTER_LINEAR)
    out *= width / w
    return out


def _resize_flow(flow: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of a (h, w, 2) flow field, rescaling u and v to the new pixel size."""
    h, w = flow.shape[:2]
    if (h, w) == (height, width):
        return flow
    out = cv2.resize(flow, (width, height), interpolation=cv2.INTER_LINEAR)
    out[..., 0] *= width / w
    out[..., 1] *= height / h
    return out


def _chunks(items: list, size: int) -> list[list]:
    """Consecutive runs of at most ``size`` pairs that share one image size."""
    chunks: list[list] = []
    for item in items:
        last = chunks[-1] if chunks else None
        if last and len(last) < size and last[0][0].shape == item[0].shape:
            last.append(item)
        else:
            chunks.append([item])
    return chunks

