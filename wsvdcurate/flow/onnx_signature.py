"""What the ONNX adapter reads from a model: its onnxruntime session, its signature, its
disparity range.

`open_session` takes the model file, a thread count and the execution providers, and returns
the session, checked to run on the first provider. `read_signature` takes the session and the
checked options (`onnx_options`) and returns a `Signature`: the image inputs (two, or one
stacked) with their layout, dtype and fixed sizes, the output that is the flow or disparity and
why, the model's kind (flow or stereo) and why, and the constants fed to the inputs that are not
images. `disparity_range` returns a stereo model's range at its input size and where it came
from. Each raises `FlowModelError`, with what to change, for a model it cannot use.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # onnxruntime itself is imported lazily in open_session
    import onnxruntime as ort

log = logging.getLogger("wsvdcurate")
CPU_PROVIDER = "CPUExecutionProvider"

KINDS = ("flow", "stereo")
DEFAULT_MAX_DISPARITY_PX = 192  # the range most stereo networks are trained with
# Model metadata keys (onnx metadata_props) an export may state its disparity range under.
_RANGE_METADATA = ("max_disparity_px", "max_disparity", "max_disp")
_DTYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16}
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
class Signature:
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


def open_session(path: Path, threads: int, providers: list[str] | None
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


def read_signature(session: ort.InferenceSession, opts: dict[str, Any]) -> Signature:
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
    return Signature(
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
    for candidate in (kind,) if kind else KINDS:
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


def disparity_range(session: ort.InferenceSession, given: float | None) -> tuple[float, str]:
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

