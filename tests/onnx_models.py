"""Small but real ONNX optical-flow models built offline for the adapter tests.

Nothing can be downloaded in the test environment, so the tests build their own flow
networks: a cost-volume matcher exported from torch (two NCHW inputs, dynamic size,
half-resolution output) and a shift-and-compare SAD matcher written directly with
``onnx.helper`` (one stacked NHWC input, fixed size, full-resolution NHWC output).
Both follow the flow convention a(x, y) ~ b(x + u, y + v).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17  # old enough for every onnxruntime we may meet, new enough for GatherElements/Pad


def _save(graph: onnx.GraphProto, path: Path) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8  # ORT rejects IR versions newer than it knows; 8 matches opset 17
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


# --------------------------------------------------------------------------- torch matcher


def export_torch_matcher(
    path: Path,
    *,
    max_dx: int = 16,
    max_dy: int = 2,
    fixed_size: tuple[int, int] | None = None,
    window: int = 7,
    texture: int = 9,
) -> Path:
    """Export a cost-volume matcher; flow comes out at 1/2 resolution in 1/2-res pixels.

    Outputs ``confidence`` (N,1,h,w) first and ``flow_lowres`` (N,2,h,w) second, so the
    adapter has to pick the flow output by its shape rather than by position. With
    ``fixed_size=(H, W)`` batch and size are frozen; otherwise N, H and W are dynamic.
    """
    import torch

    module = _make_torch_matcher(max_dx, max_dy, window, texture).eval()
    height, width = fixed_size or (64, 96)
    example = torch.rand(1, 3, height, width), torch.rand(1, 3, height, width)
    dyn = {0: "batch", 2: "height", 3: "width"}
    low = {0: "batch", 2: "h_low", 3: "w_low"}
    axes = {"image_a": dyn, "image_b": dyn, "confidence": low, "flow_lowres": low}
    torch.onnx.export(
        module,
        example,
        str(path),
        input_names=["image_a", "image_b"],
        output_names=["confidence", "flow_lowres"],
        dynamic_axes=None if fixed_size else axes,
        opset_version=OPSET,
        dynamo=False,  # the dynamo exporter needs onnxscript, which is not installed here
    )
    return path


def _make_torch_matcher(max_dx: int, max_dy: int, window: int, texture: int):  # -> torch.nn.Module
    import torch
    import torch.nn.functional as F

    class CostVolumeMatcher(torch.nn.Module):
        """SSD block matching over a (2*max_dy+1) x (2*max_dx+1) window at half res."""

        def forward(self, a: torch.Tensor, b: torch.Tensor):
            fa, fb = self._features(a), self._features(b)
            h, w = fa.shape[-2:]
            bp = F.pad(fb, (max_dx, max_dx, max_dy, max_dy), mode="replicate")
            costs = []
            for j in range(2 * max_dy + 1):
                for i in range(2 * max_dx + 1):
                    shifted = bp[:, :, j : j + h, i : i + w]  # b(x + i - dx, y + j - dy)
                    costs.append(((fa - shifted) ** 2).sum(1, keepdim=True))
            cost = torch.cat(costs, 1)
            cost = F.avg_pool2d(cost, window, 1, window // 2, count_include_pad=False)
            flow = self._subpixel_argmin(cost)
            return -cost.min(1, keepdim=True)[0], flow

        @staticmethod
        def _features(img: torch.Tensor) -> torch.Tensor:
            # Half resolution, then remove the local mean so brightness offsets do not match.
            half = F.avg_pool2d(img, 2)
            return half - F.avg_pool2d(half, texture, 1, texture // 2, count_include_pad=False)

        @staticmethod
        def _subpixel_argmin(flat: torch.Tensor) -> torch.Tensor:
            # flat: (N, ky*kx, h, w) costs, candidate index = row * kx + column
            ky, kx = 2 * max_dy + 1, 2 * max_dx + 1  # python ints, so tracing keeps them static
            idx = flat.argmin(1, keepdim=True)
            iy, ix = idx // kx, idx % kx
            u = _refine(flat, ix, kx, lambda c: iy * kx + c, 1) - max_dx
            v = _refine(flat, iy, ky, lambda c: c * kx + ix, kx) - max_dy
            return torch.cat([u, v], 1)

    def _refine(flat, best, k, flat_index, step):
        # Vertex of the parabola through the best cost and its two neighbours on one axis.
        if k < 3:
            return best.float()
        centre = best.clamp(1, k - 2)  # keep both neighbours inside the search window
        base = flat_index(centre)
        cm, c0, cp = (flat.gather(1, base + d) for d in (-step, 0, step))
        frac = (cm - cp) / (2 * (cm - 2 * c0 + cp).clamp(min=1e-6))
        return centre.float() + frac.clamp(-1.0, 1.0)

    return CostVolumeMatcher()


# --------------------------------------------------------------------------- SAD matcher


def build_sad_matcher(path: Path, *, height: int, width: int, max_disp: int) -> Path:
    """Horizontal SAD matcher with one stacked (1,H,W,6) input and a (1,H,W,2) output."""
    k = 2 * max_disp + 1
    box = np.full((1, 3, 5, 5), 1.0 / 75.0, np.float32)  # channel sum + 5x5 box in one Conv
    inits = [
        numpy_helper.from_array(box, "box"),
        numpy_helper.from_array(np.array([3, 3], np.int64), "split"),
        numpy_helper.from_array(np.array([0, 0, 0, max_disp] * 2, np.int64), "pads"),
        numpy_helper.from_array(np.array([3], np.int64), "axis_w"),
        numpy_helper.from_array(np.array(1, np.int64), "one"),
        numpy_helper.from_array(np.array(k - 2, np.int64), "hi"),
        numpy_helper.from_array(np.array(float(max_disp), np.float32), "dmax"),
        numpy_helper.from_array(np.array(1e-6, np.float32), "eps"),
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        numpy_helper.from_array(np.array(-1.0, np.float32), "neg1"),
        numpy_helper.from_array(np.array(1.0, np.float32), "pos1"),
    ]
    nodes = [
        helper.make_node("Transpose", ["pair"], ["x"], perm=[0, 3, 1, 2]),
        helper.make_node("Split", ["x", "split"], ["a", "b"], axis=1),
        helper.make_node("Pad", ["b", "pads"], ["bp"], mode="edge"),
    ]
    for i in range(k):
        nodes += _shifted_sad_nodes(i, width, inits)
    nodes.append(helper.make_node("Concat", [f"cost{i}" for i in range(k)], ["cost"], axis=1))
    nodes += _equiangular_argmin_nodes()
    graph = helper.make_graph(
        nodes,
        "sad_matcher",
        [helper.make_tensor_value_info("pair", TensorProto.FLOAT, [1, height, width, 6])],
        [helper.make_tensor_value_info("flow", TensorProto.FLOAT, [1, height, width, 2])],
        inits,
    )
    return _save(graph, path)


def _shifted_sad_nodes(i: int, width: int, inits: list) -> list:
    # Candidate i compares a(x) with b(x + i - max_disp), read from the edge-padded b.
    inits += [
        numpy_helper.from_array(np.array([i], np.int64), f"s{i}"),
        numpy_helper.from_array(np.array([i + width], np.int64), f"e{i}"),
    ]
    return [
        helper.make_node("Slice", ["bp", f"s{i}", f"e{i}", "axis_w"], [f"b{i}"]),
        helper.make_node("Sub", ["a", f"b{i}"], [f"d{i}"]),
        helper.make_node("Abs", [f"d{i}"], [f"ad{i}"]),
        helper.make_node("Conv", [f"ad{i}", "box"], [f"cost{i}"], pads=[2, 2, 2, 2]),
    ]


def _equiangular_argmin_nodes() -> list:
    # Integer ArgMin, then an equiangular (V-shaped) fit, which suits SAD costs; the
    # constants (one, hi, eps, ...) are initialisers registered by build_sad_matcher.
    n = helper.make_node
    return [
        n("ArgMin", ["cost"], ["idx"], axis=1, keepdims=1),
        n("Clip", ["idx", "one", "hi"], ["ic"]),
        n("Sub", ["ic", "one"], ["im"]),
        n("Add", ["ic", "one"], ["ip"]),
        n("GatherElements", ["cost", "im"], ["cm"], axis=1),
        n("GatherElements", ["cost", "ic"], ["c0"], axis=1),
        n("GatherElements", ["cost", "ip"], ["cp"], axis=1),
        n("Max", ["cm", "cp"], ["cmax"]),
        n("Sub", ["cmax", "c0"], ["rise"]),
        n("Add", ["rise", "rise"], ["rise2"]),
        n("Max", ["rise2", "eps"], ["den"]),
        n("Sub", ["cm", "cp"], ["num"]),
        n("Div", ["num", "den"], ["ratio"]),
        n("Clip", ["ratio", "neg1", "pos1"], ["frac"]),  # argmin on the window edge: no fit
        n("Cast", ["ic"], ["icf"], to=TensorProto.FLOAT),
        n("Sub", ["icf", "dmax"], ["u0"]),
        n("Add", ["u0", "frac"], ["u"]),
        n("Mul", ["u", "zero"], ["v"]),  # horizontal-only matcher: v is exactly 0
        n("Concat", ["u", "v"], ["uv"], axis=1),
        n("Transpose", ["uv"], ["flow"], perm=[0, 2, 3, 1]),
    ]


# --------------------------------------------------------------------------- probes


def build_probe(
    path: Path, *, elem_type: int = TensorProto.FLOAT, symbolic_channels: bool = False
) -> Path:
    """Two NCHW inputs; 'flow' = (a channel 0, b channel 2) so preprocessing is observable."""
    chan = "C" if symbolic_channels else 3
    inputs = [
        helper.make_tensor_value_info(name, elem_type, ["N", chan, "H", "W"]) for name in ("a", "b")
    ]
    inits = [
        numpy_helper.from_array(np.array([0], np.int64), "s0"),
        numpy_helper.from_array(np.array([1], np.int64), "e0"),
        numpy_helper.from_array(np.array([2], np.int64), "s2"),
        numpy_helper.from_array(np.array([3], np.int64), "e2"),
        numpy_helper.from_array(np.array([1], np.int64), "ax"),
    ]
    nodes = [
        helper.make_node("Slice", ["a", "s0", "e0", "ax"], ["a0"]),
        helper.make_node("Slice", ["b", "s2", "e2", "ax"], ["b2"]),
        helper.make_node("Concat", ["a0", "b2"], ["flow"], axis=1),
    ]
    out = helper.make_tensor_value_info("flow", elem_type, ["N", 2, "H", "W"])
    return _save(helper.make_graph(nodes, "probe", inputs, [out], inits), path)


def build_size_locked_probe(path: Path, *, height: int, width: int) -> Path:
    """Declares dynamic H, W but reshapes to one fixed size, like a carelessly traced export."""
    build_probe(path)
    model = onnx.load(str(path))
    shape = numpy_helper.from_array(np.array([1, 2, height, width], np.int64), "locked")
    model.graph.initializer.append(shape)
    model.graph.node[-1].output[0] = "flow_any"
    model.graph.node.append(helper.make_node("Reshape", ["flow_any", "locked"], ["flow"]))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def build_single_channel_model(path: Path) -> Path:
    """An image model that is not a flow model: one (1,1,H,W) input."""
    x = helper.make_tensor_value_info("gray", TensorProto.FLOAT, [1, 1, 64, 64])
    y = helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 1, 64, 64])
    graph = helper.make_graph([helper.make_node("Identity", ["gray"], ["out"])], "bad", [x], [y])
    return _save(graph, path)


def add_iters_input(source: Path, path: Path) -> Path:
    """The model at `source` with a RAFT-style extra input first, `iters` (int64, shape [1]):
    the flow is multiplied by iters / iters, so it has to be fed and changes nothing, as RAFT
    exports take their refinement count."""
    model = onnx.load(str(source))
    graph = model.graph
    flow = graph.output[0].name
    for node in graph.node:
        node.output[:] = ["flow_before_iters" if o == flow else o for o in node.output]
    graph.node.extend([
        helper.make_node("Cast", ["iters"], ["iters_f"], to=TensorProto.FLOAT),
        helper.make_node("Div", ["iters_f", "iters_f"], ["unit"]),
        helper.make_node("Mul", ["flow_before_iters", "unit"], [flow]),
    ])
    images = list(graph.input)
    del graph.input[:]
    graph.input.extend([helper.make_tensor_value_info("iters", TensorProto.INT64, [1]),
                        *images])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def add_refinement_outputs(source: Path, path: Path) -> Path:
    """The model at `source` as a RAFT export looks to a new user: its one (1,H,W,2) flow output
    becomes three of the same shape, `flow_iter0` (all zero: the initial flow), `flow_iter1`
    (half of it) and `flow_iter2` (the model's flow: the refined one, last)."""
    model = onnx.load(str(source))
    graph = model.graph
    flow = graph.output[0]
    dims = [d.dim_value for d in flow.type.tensor_type.shape.dim]
    for node in graph.node:
        node.output[:] = ["refined" if o == flow.name else o for o in node.output]
    graph.initializer.extend([numpy_helper.from_array(np.array(0.0, np.float32), "times0"),
                              numpy_helper.from_array(np.array(0.5, np.float32), "times1")])
    graph.node.extend([
        helper.make_node("Mul", ["refined", "times0"], ["flow_iter0"]),
        helper.make_node("Mul", ["refined", "times1"], ["flow_iter1"]),
        helper.make_node("Identity", ["refined"], ["flow_iter2"]),
    ])
    del graph.output[:]
    graph.output.extend([helper.make_tensor_value_info(f"flow_iter{i}", TensorProto.FLOAT, dims)
                         for i in range(3)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
