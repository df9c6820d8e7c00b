"""End to end on the main clip: `wsvdcurate run` at one worker a core against decoding alone,
and what one kept frame costs on one thread (the ceiling this design allows)."""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from wsvdcurate.flow import create_backend
from wsvdcurate.outputs import write_exr, write_image
from wsvdcurate.recipe import load_recipe
from wsvdcurate.stages.stereo_checks import compute_disparity
from wsvdcurate.video import (
    iter_frames,
    probe,
    scaled_size,
    set_decode_threads,
    split_views,
    to_rgb,
)

from .common import RECIPES, analysis_pass, curate, decode_only, kept_summary, ratio, table, verdict
from .internals import ANALYSIS_SCALER, analyse_video, working_sizes

TARGET = 0.5  # end to end, frames/s over decoding alone's
DISPARITY_ROW = 4  # the row of `frame_costs` that is the disparity step


def _per_call_ms(fn: Callable[[], object], repeat: int) -> float:
    fn()  # warm up (allocations, lazy imports)
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat * 1000


def frame_costs(clip: Path, out: Path,
                sample: int = 96) -> tuple[list[tuple[str, float]], float]:
    """Milliseconds per frame of each step a kept frame goes through, on one thread, and of the
    disparity step with DIS medium (the default disparity before sgbm), measured beside it."""
    recipe = load_recipe()
    info = probe(clip)
    fmt = analyse_video(clip, info, recipe).format
    size, width, height = working_sizes(info, fmt, recipe.stereo_checks.working_width)
    small = scaled_size(info.width, info.height, 2 * recipe.shots.analysis_width)
    cv2.setNumThreads(1)
    set_decode_threads(1)
    blas = threadpool_limits(1)  # numpy's BLAS; the sgbm backend caps its own at one thread
    try:
        start, frames = time.perf_counter(), []
        for _, frame in iter_frames(clip):
            frames.append(frame)
            if len(frames) == sample:
                break
        decode_ms = (time.perf_counter() - start) / len(frames) * 1000
        frame = frames[len(frames) // 2]
        left, right = split_views(to_rgb(frame, size), fmt.label)
        left, right = np.ascontiguousarray(left), np.ascontiguousarray(right)
        disparity = create_backend(recipe.flow.backend)
        previous = create_backend("dis", preset="medium")  # the default before sgbm
        temporal = create_backend("dis", preset=recipe.frames.temporal_flow.preset)
        tiny = scaled_size(width, height, recipe.frames.temporal_width)
        a, b = (cv2.resize(v, tiny, interpolation=cv2.INTER_AREA) for v in (left, right))
        disp = compute_disparity(left, right, disparity, recipe.stereo_checks.lr_tolerance_px)
        channels = {"disparity": disp.disparity, "vertical": disp.vertical,  # as a run writes
                    "valid": disp.supervision(recipe.frames.valid).astype(np.float32),
                    "matched": disp.matched.astype(np.float32)}
        scratch = out / "scratch"
        scratch.mkdir(parents=True, exist_ok=True)  # the writers take a folder that exists
        costs = [
            ("decode 1080p (FFmpeg, 1 thread)", decode_ms),
            (f"scale to {small[0]}x{small[1]} for the shot split", _per_call_ms(
                lambda: to_rgb(frame, small, ANALYSIS_SCALER), 20)),
            ("decode again in the shot unit", decode_ms),
            (f"scale to {size[0]}x{size[1]} (working size)", _per_call_ms(
                lambda: to_rgb(frame, size), 20)),
            (f"disparity: {recipe.flow.backend} L->R and R->L + LR check", _per_call_ms(
                lambda: compute_disparity(left, right, disparity, 1.0), 10)),
            (f"temporal flow: DIS {recipe.frames.temporal_flow.preset} at {tiny[0]} px",
             _per_call_ms(lambda: temporal.flow(a, b), 20)),
            (f"EXR write ({recipe.frames.exr_compression}, {len(channels)} "
             f"{recipe.frames.exr_pixel_type} channels)", _per_call_ms(
                lambda: write_exr(scratch / "f.exr", channels, {}, recipe.frames.exr_compression,
                                  recipe.frames.exr_pixel_type),
                10)),
            ("JPEG write (q95)", _per_call_ms(lambda: write_image(scratch / "f.jpg", left), 20)),
        ]
        shutil.rmtree(scratch, ignore_errors=True)
        return costs, _per_call_ms(lambda: compute_disparity(left, right, previous, 1.0), 10)
    finally:
        blas.restore_original_limits()
        cv2.setNumThreads(os.cpu_count() or 1)
        set_decode_threads(0)


def bench_costs(clip: Path, out: Path, decode_fps: float) -> float:
    """Where a kept frame's time goes, and the best frames/s this design allows; returns it."""
    costs, dis_ms = frame_costs(clip, out)
    total = sum(ms for _, ms in costs)
    disparity_ms = costs[DISPARITY_ROW][1]
    cores = os.cpu_count() or 1
    table("cost of one kept frame, one thread (the shot unit decodes its frames again)",
          ["step", "ms per frame", "share"],
          [(name, ms, f"{ms / total:.0%}") for name, ms in costs] + [("total", total, "100%")])
    before = total - disparity_ms + dis_ms
    print(f"a kept frame with DIS medium disparity (the default before): {before:.1f} ms; "
          f"now {total:.1f} ms = {ratio(total, before):.2f}x (limit 1.5x). Disparity alone: "
          f"{disparity_ms:.1f} against {dis_ms:.1f} ms.")
    ceiling = cores * 1000 / total
    print(f"ceiling on {cores} cores with every core busy: {ceiling:.1f} frames/s = "
          f"{ratio(ceiling, decode_fps):.2f}x decode-only; the decode-only floor itself uses "
          f"{cores} threads. Per-frame disparity alone caps it at "
          f"{cores * 1000 / disparity_ms:.1f} frames/s.")
    return ceiling


def bench_throughput(clip: Path, out: Path) -> tuple[int, float]:
    """Decode floor, analysis pass and end to end on the main clip; returns the decode floor."""
    frames, decode_s = decode_only(clip)
    decode_fps = frames / decode_s
    _, analysis_s, _ = analysis_pass(clip)  # per frame of the video, whatever it decoded
    workers = os.cpu_count() or 1
    run = curate([clip], out / "runs" / "main", workers)
    e2e_fps = frames / run.seconds
    preview = curate([clip], out / "runs" / "preview", workers,
                     extra=("--recipe", str(RECIPES / "preview.toml")))
    preview_fps = frames / preview.seconds
    ceiling = bench_costs(clip, out, decode_fps)
    table(f"throughput on {clip.name} ({frames} frames, 1920x1080 half SBS H.264)",
          ["pass", "seconds", "frames/s", "x decode-only", "target", "status"], [
              ("decode only (PyAV, threads AUTO)", decode_s, decode_fps, 1.0, "", ""),
              ("analysis pass (format + shots + bars)", analysis_s, frames / analysis_s,
               ratio(frames / analysis_s, decode_fps), "", ""),
              (f"end to end, `wsvdcurate run --workers {workers}`", run.seconds, e2e_fps,
               ratio(e2e_fps, decode_fps), f">= {TARGET}x",
               verdict(ratio(e2e_fps, decode_fps), TARGET)),
              ("the same with stages/preview.toml (every 10th frame)", preview.seconds,
               preview_fps, ratio(preview_fps, decode_fps), "", ""),
          ])
    print(f"end to end: {kept_summary(out / 'runs' / 'main')}; {run.cores_busy:.2f} of "
          f"{workers} cores busy on average; {ratio(e2e_fps, ceiling):.0%} of the ceiling above. "
          "Wall time includes process start and imports.")
    return frames, decode_s
