"""The ONNX stereo adapter against a bare onnxruntime session on the same pairs."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from wsvdcurate.sample import Pair, render_views

from .common import ROOT, table, verdict

TARGET = 0.05  # the adapter's own work beyond a bare user's feeds, as a share of the run


def bench_onnx_stereo(out: Path, model: Path | None = None, repeat: int = 9) -> None:
    """The ONNX stereo path against a bare onnxruntime session on the same pairs: the model's
    two runs for a 640x360 view pair (the pair and its mirror, one batch), as session.run alone
    makes them, as the adapter makes them, and what the adapter does around the run (its
    feeds and the maps it brings back), timed alone so that load elsewhere does not drown it;
    the target is that work, beyond the numpy feeds a bare user writes too, within 5 % of the
    run. The whole disparity of a pair (sparse range, shift, both directions, misalignment
    fit) is beside them.
    Without `model`, the tests' cost-volume network (quarter-size head, R = 192) is exported
    here, which needs torch and the checkout's tests/."""
    import onnxruntime as ort

    from wsvdcurate.flow.onnx import OnnxFlow

    if model is None:
        model = _export_bench_stereo_net(out)
        if model is None:
            print("\nonnx stereo: skipped (needs torch and the checkout's tests/, or a model)")
            return
    view = next(render_views(Pair.middlebury(), (640, 360), 1))
    left, right = view.left, view.right
    net = OnnxFlow(model, input_range="0-1", threads=1)
    mirrored = (np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1]))
    pairs = [(left, right), mirrored]
    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
    session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]

    def user_feeds() -> dict[str, np.ndarray]:  # what a user of the bare session writes
        return {name: np.stack([(p[k].astype(np.float32) / 255).transpose(2, 0, 1)
                                for p in pairs]) for k, name in enumerate(names)}

    feeds = user_feeds()
    raw = session.run(None, feeds)[0]
    work = left.shape[:2]

    def own_work() -> None:  # all that disparities() adds to session.run: inputs in, maps out
        net._feeds(pairs, work)
        for disparity in raw:
            net._to_image_disparity(disparity, work, work)

    calls = {"bare": lambda: session.run(None, feeds), "user": user_feeds,
             "adapter": lambda: net.disparities(pairs), "own": own_work,
             "whole": lambda: net.stereo_flows(left, right)}
    timings: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeat):  # interleaved, so that load from elsewhere falls on all of them
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            timings[name].append(1000 * (time.perf_counter() - start))
    bare, user, adapter, own, whole = (min(t) for t in timings.values())
    overhead = max(0.0, own - user) / bare  # beyond the conversion a bare user writes too
    load = os.getloadavg()[0]  # other work on the machine moves both; said beside the figure
    table(f"onnx stereo adapter vs bare onnxruntime ({model.name}, 640x360 pair + mirror, "
          f"1 thread, best of {repeat})", ["path", "ms", "vs bare", "target"], [
              ("bare session.run (batch of 2)", bare, "1.00x", ""),
              ("  a bare user's numpy feeds", user, f"{user / bare:.1%}", ""),
              ("adapter: OnnxFlow.disparities", adapter, f"{adapter / bare:.2f}x", ""),
              ("  adapter's own work (feeds, maps out)", own, f"{own / bare:.1%}",
               f"beyond the user's: {overhead:.1%}, <= 5 %: "
               f"{verdict(overhead, TARGET, False)}"),
              ("adapter: stereo_flows (whole pair)", whole, f"{whole / bare:.2f}x",
               "range + mirror + misalignment"),
          ])
    print(f"load average during the row: {load:.1f} on {os.cpu_count()} cores (above the core "
          "count the two runs' ratio is noise; the adapter's own work, timed alone, holds)")


def _export_bench_stereo_net(out: Path) -> Path | None:
    tests = ROOT / "tests"
    try:
        import torch  # noqa: F401  (only to say why it is skipped)
    except ImportError:
        return None
    if not (tests / "onnx_stereo_models.py").is_file():
        return None
    sys.path.insert(0, str(tests))
    try:
        import onnx_stereo_models
    finally:
        sys.path.remove(str(tests))
    path = out / "bench_stereo_quarter.onnx"
    out.mkdir(parents=True, exist_ok=True)
    return onnx_stereo_models.export_stereo_net(path, "quarter", max_disparity=192)
