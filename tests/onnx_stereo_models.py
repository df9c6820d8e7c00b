"""Small but real ONNX stereo networks, built with torch for the adapter's stereo tests.

Each is a cost volume with a soft argmin, the core of GC-Net, PSMNet and their kin: features
(the image less its local mean, over its local contrast), the squared difference of the left
features with the right ones moved by every candidate disparity 0..R-1, averaged over a window,
and the expectation of d under softmax(-cost / temperature). Like a real stereo network it
returns d = x_left - x_right in [0, R - 1] only. Exported in three layouts:

- `two_nchw`: two inputs (N,3,H,W), dynamic size, disparity (N,1,H,W) at full size;
- `stacked_nhwc`: one input (N,H,W,6) = left and right stacked on channels, dynamic size,
  disparity (N,H,W,1), returned as x_right - x_left (a model that needs `sign = -1`);
- `quarter`: two inputs (N,3,H,W), disparity (N,H/4,W/4) without a channel axis, at a quarter
  of the size in quarter-size pixels (matched at that size).

The range R is written into the model's metadata (`max_disparity_px`) unless `state_range`
is false.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import onnx
import onnx.helper
import onnx.numpy_helper
import torch
import torch.nn.functional as F

LAYOUTS = ("two_nchw", "stacked_nhwc", "quarter")
OPSET = 17


def export_stereo_net(path: Path, layout: str, *, max_disparity: int = 48, window: int = 9,
                      texture: int = 9, temperature: float = 0.05,
                      state_range: bool = True) -> Path:
    """Export the cost-volume network in `layout` (see the module docstring) to `path`;
    `max_disparity` is R at the model's input size."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: one of {LAYOUTS}")
    down = 4 if layout == "quarter" else 1
    net = _CostVolumeStereo(max_disparity // down, down, window, texture, temperature,
                            layout).eval()
    example = torch.rand(1, 3, 64, 96)
    if layout == "stacked_nhwc":
        args = (torch.cat([example, example], 1).permute(0, 2, 3, 1),)
        names, axes = ["pair"], {"pair": {0: "batch", 1: "height", 2: "width"}}
    else:
        args = (example, example)
        axes = {name: {0: "batch", 2: "height", 3: "width"} for name in ("left", "right")}
        names = ["left", "right"]
    low = {0: "batch", 1: "h_out", 2: "w_out"}
    axes["disparity"] = low if layout != "two_nchw" else {0: "batch", 2: "height", 3: "width"}
    with warnings.catch_warnings():  # tracer chatter from the exporter
        warnings.simplefilter("ignore")
        torch.onnx.export(net, args, str(path), input_names=names, output_names=["disparity"],
                          dynamic_axes=axes, opset_version=OPSET, dynamo=False)
    if state_range:
        model = onnx.load(str(path))
        model.metadata_props.add(key="max_disparity_px", value=str(max_disparity))
        onnx.save(model, str(path))
    return path


class _CostVolumeStereo(torch.nn.Module):
    """Soft-argmin stereo over candidates 0..count-1 at 1/down of the size."""

    def __init__(self, count: int, down: int, window: int, texture: int, temperature: float,
                 layout: str) -> None:
        super().__init__()
        self.count, self.down, self.window, self.texture = count, down, window, texture
        self.temperature, self.layout = temperature, layout

    def forward(self, *inputs):
        if self.layout == "stacked_nhwc":
            pair = inputs[0].permute(0, 3, 1, 2)
            left, right = pair[:, :3], pair[:, 3:]
        else:
            left, right = inputs
        fl, fr = self._features(left), self._features(right)
        w = fl.shape[-1]
        padded = F.pad(fr, (self.count - 1, 0, 0, 0), mode="replicate")
        costs = [((fl - padded[..., self.count - 1 - d: self.count - 1 - d + w]) ** 2).mean(1)
                 for d in range(self.count)]  # candidate d compares left(x) with right(x - d)
        cost = _box(torch.stack(costs, 1), self.window)
        weights = torch.softmax(-cost / self.temperature, 1)
        candidates = torch.arange(self.count, dtype=cost.dtype).view(1, -1, 1, 1)
        disparity = (weights * candidates).sum(1)  # (N, h, w)
        if self.layout == "stacked_nhwc":
            return -disparity.unsqueeze(-1)  # x_right - x_left, (N, H, W, 1)
        return disparity.unsqueeze(1) if self.layout == "two_nchw" else disparity

    def _features(self, image):
        if self.down > 1:
            image = F.avg_pool2d(image, self.down)
        centred = image - _box(image, self.texture)
        spread = _box(centred * centred, self.texture)
        return centred / (spread.mean(1, keepdim=True) + 1e-4).sqrt()


def _box(x: torch.Tensor, k: int) -> torch.Tensor:
    """Mean over a k x k window (edges: over the part inside), as two 1-D passes."""
    x = F.avg_pool2d(x, (k, 1), 1, (k // 2, 0), count_include_pad=False)
    return F.avg_pool2d(x, (1, k), 1, (0, k // 2), count_include_pad=False)


def lock_output_size(source: Path, path: Path, *, height: int, width: int) -> Path:
    """The model at `source` with its disparity reshaped to one fixed (N,1,height,width), as a
    carelessly traced export is: it runs at that size and fails at any other."""
    model = onnx.load(str(source))
    graph = model.graph
    shape = onnx.numpy_helper.from_array(np.array([-1, 1, height, width], np.int64), "locked")
    graph.initializer.append(shape)
    for node in graph.node:
        node.output[:] = ["any_size" if o == "disparity" else o for o in node.output]
    graph.node.append(onnx.helper.make_node("Reshape", ["any_size", "locked"], ["disparity"]))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
