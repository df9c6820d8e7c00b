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

The model's signature is read in `onnx_signature`, the options checked in `onnx_options`; this
module runs the model: the images into its inputs, its output back into flows or disparities.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from ..video import sha256_file
from .onnx_options import check_options
from .onnx_signature import (
    CPU_PROVIDER,
    DEFAULT_MAX_DISPARITY_PX,
    FlowModelError,
    disparity_range,
    open_session,
    read_signature,
)

if TYPE_CHECKING:
    from .onnx_stereo import StereoSettings

__all__ = ["CPU_PROVIDER", "DEFAULT_MAX_DISPARITY_PX", "FlowModelError", "OnnxFlow"]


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
        self.options = check_options(options)
        self._session = open_session(self.path, self.threads, self.options["providers"])
        self.signature = read_signature(self._session, self.options)
        self.max_disparity_px, self.max_disparity_reason = disparity_range(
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


# --------------------------------------------------------------------------- arrays


def _affine(opts: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Per model channel, x_model = x_uint8 * scale + offset: the range scaling, then mean and
    std (in the model's channel order), folded into one multiply-add."""
    scale, offset = {"0-1": (1 / 255, 0.0), "-1-1": (1 / 127.5, -1.0)}.get(
        opts["input_range"], (1.0, 0.0))
    mean = np.asarray(opts["mean"] if opts["mean"] is not None else [0.0] * 3, np.float64)
    std = np.asarray(opts["std"] if opts["std"] is not None else [1.0] * 3, np.float64)
    return (scale / std).astype(np.float32), ((offset - mean) / std).astype(np.float32)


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

