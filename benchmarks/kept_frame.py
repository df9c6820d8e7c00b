"""A kept frame against the matcher: the run at one worker and one thread against decoding the
clip once plus the paper's method (DIS medium both ways and the left-right check) per kept
frame, and where a kept frame's time goes (`--only kept-frame`)."""

from __future__ import annotations

import cProfile
import inspect
import os
import pstats
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import av
import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from wsvdcurate.flow import create_backend
from wsvdcurate.out import LocalStore
from wsvdcurate.recipe import Recipe, load_recipe
from wsvdcurate.stages.rectify import Correction, rectify_shot
from wsvdcurate.stages.stereo_checks import lr_consistent
from wsvdcurate.units.tasks import ShotTask
from wsvdcurate.video import decode_frames, probe, sample_indices, split_views

from .common import curate, kept_frames, kept_summary, process_cpu, ratio, table, verdict
from .internals import (
    NESTED,
    STEPS,
    ChunkTask,
    analyse_video,
    decode_size,
    process_chunk,
    read_frames,
    set_worker_threads,
    shot_tasks,
    start_shot,
    views,
    working_sizes,
)

TARGET = 0.75  # the floor over the run, at one worker and one thread


def decode_rgb_once(path: Path) -> tuple[int, float, float]:
    """Frames, seconds and CPU seconds (all threads) to decode the clip once to RGB at its own
    size (PyAV, threads AUTO)."""
    start, cpu = time.perf_counter(), process_cpu()
    count = 0
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for frame in container.decode(stream):
            frame.to_ndarray(format="rgb24")
            count += 1
    return count, time.perf_counter() - start, process_cpu() - cpu


def matcher_ms(clip: Path, size: tuple[int, int], label: str, tolerance_px: float,
               sample: int = 24) -> tuple[float, float]:
    """Milliseconds per frame, wall and CPU, of the paper's method at the working size, on one
    thread: DIS medium left to right and right to left, and the left-right check, on `sample`
    frames spread over the clip (decoded beforehand, not timed)."""
    frames = probe(clip).frame_count
    wanted = set(sample_indices(frames, sample))
    views = [tuple(np.ascontiguousarray(v) for v in split_views(rgb, label))
             for index, rgb in decode_frames(clip, size) if index in wanted]
    dis = create_backend("dis", preset="medium")
    with threadpool_limits(1):
        cv2.setNumThreads(1)
        try:
            start, cpu = time.perf_counter(), time.thread_time()
            for left, right in views:
                flow_lr, flow_rl = dis.flow(left, right), dis.flow(right, left)
                lr_consistent(flow_lr, flow_rl, tolerance_px)
            return ((time.perf_counter() - start) / len(views) * 1000,
                    (time.thread_time() - cpu) / len(views) * 1000)
        finally:
            cv2.setNumThreads(os.cpu_count() or 1)


def _profile_key(function: Callable[..., object]) -> tuple[str, int, str]:
    """The key cProfile files a function's time under."""
    code = inspect.unwrap(function).__code__
    return code.co_filename, code.co_firstlineno, code.co_name


def step_costs(clip: Path, recipe: Recipe, frames: int = 48
               ) -> tuple[list[tuple[str, float]], float, float, int]:
    """Milliseconds per kept frame of each step, from a profile of one chunk of the clip's first
    accepted shot processed as a worker does it at one thread (`process_chunk`), but with its
    decoding and writing in line so that the profile sees them, the rest of its time as
    "other"; the chunk's ms per kept frame so, and as a worker runs it (decoding ahead and
    writing behind on threads of their own); its kept frames."""
    info = probe(clip)
    analysis = analyse_video(clip, info, recipe)
    out = Path(tempfile.mkdtemp(prefix="wsvd-bench-steps-"))
    set_worker_threads(1)
    try:
        for task in shot_tasks(clip, "bench", LocalStore(out), info, analysis, recipe):
            shot, bars, rig = start_shot(task, recipe)
            if shot.status == "accepted":
                break
        else:
            raise RuntimeError(f"{clip}: no shot accepted, nothing to profile")
        chunk = ChunkTask(task, bars, task.start_frame,
                          min(task.end_frame, task.start_frame + frames), rig,
                          Correction.of(shot.rectification))
        profile = cProfile.Profile()
        start = time.perf_counter()
        profile.enable()
        result = process_chunk(chunk, recipe, overlap=False)
        profile.disable()
        inline = time.perf_counter() - start
        start = time.perf_counter()
        process_chunk(chunk, recipe)
        wall = time.perf_counter() - start
    finally:
        set_worker_threads(os.cpu_count() or 1)
        shutil.rmtree(out, ignore_errors=True)
    kept = max(1, len(result.frames))
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    rows = []
    for step, functions in STEPS:
        seconds = sum(stats[key][3] for key in map(_profile_key, functions) if key in stats)
        rows.append((step, seconds / kept * 1000))
    counted = sum(ms for step, ms in rows if not step.startswith(NESTED))
    rows.append(("other (Python, copies, the rest)", inline / kept * 1000 - counted))
    return rows, inline / kept * 1000, wall / kept * 1000, len(result.frames)


def rectify_costs(task: ShotTask, recipe: Recipe, repeat: int = 5) -> tuple[float, float]:
    """CPU ms of a shot's rectification (`rectify_shot` on the sampled frames a check takes,
    grey views at the working size) and of correcting one right view (`Correction.apply`, a
    roll, scale and offset: what every kept frame of a corrected shot pays), on `task`'s
    sampled frames."""
    middle = (task.start_frame + task.end_frame - 1) // 2
    sampled = read_frames(task, decode_size(task, recipe), middle, recipe.rectify.sample_frames)
    pairs = [views(task, rgb, task.bars) for rgb in sampled]
    grey = [tuple(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in pair) for pair in pairs]
    correction = Correction(offset_y_px=1.0, roll_deg=0.3, scale_y=1.003)
    correction.apply(pairs[-1][1])  # its maps, made once a shot
    with threadpool_limits(1):
        cv2.setNumThreads(1)
        start = time.process_time()
        for _ in range(repeat):
            rectify_shot(grey, recipe.rectify)
        estimate = (time.process_time() - start) / repeat * 1000
        start = time.process_time()
        for _ in range(10 * repeat):
            correction.apply(pairs[-1][1])
        apply = (time.process_time() - start) / (10 * repeat) * 1000
        cv2.setNumThreads(os.cpu_count() or 1)
    return estimate, apply


def bench_kept_frame(clip: Path, out: Path) -> None:
    """The run at one worker and one thread against the paper's method on the same clip: decode
    it once, plus DIS medium both ways and the left-right check per kept frame."""
    recipe = load_recipe()
    info = probe(clip)
    analysis = analyse_video(clip, info, recipe)  # the clip's pass, once for what follows
    fmt = analysis.format
    size, width, height = working_sizes(info, fmt, recipe.stereo_checks.working_width)
    # The machine's speed can drift from minute to minute (other work on it, other guests of its
    # host): the floor is measured right before and right after the run, and their mean taken.
    tolerance = recipe.stereo_checks.lr_tolerance_px
    frames, decode_s, decode_cpu = decode_rgb_once(clip)
    dis_before = matcher_ms(clip, size, fmt.label, tolerance)
    run = curate([clip], out / "runs" / "kept_t1", 1, threads=1)
    kept = kept_frames(out / "runs" / "kept_t1")
    dis_after = matcher_ms(clip, size, fmt.label, tolerance)
    decode_after_s = decode_rgb_once(clip)[1]
    dis_ms, dis_cpu_ms = ((a + b) / 2 for a, b in zip(dis_before, dis_after, strict=True))
    floor_s, floor_cpu = decode_s + kept * dis_ms / 1000, decode_cpu + kept * dis_cpu_ms / 1000
    steps, inline_ms, chunk_ms, profiled = step_costs(clip, recipe)
    share, cpu_share = ratio(floor_s, run.seconds), ratio(floor_cpu, run.cpu_s)
    table(f"a kept frame against the matcher: {clip.name}, {frames} frames, {kept} kept, "
          "`--workers 1 --threads 1`",
          ["pass", "seconds", "CPU s", "ms per kept frame", "x run", "CPU x run", "target",
           "status"], [
              ("decode once (PyAV RGB, threads AUTO)", decode_s, decode_cpu,
               ratio(decode_s, kept) * 1000, "", "", "", ""),
              (f"DIS medium both ways + LR check at {width}x{height}, one thread",
               kept * dis_ms / 1000, kept * dis_cpu_ms / 1000, dis_ms, "", "", "", ""),
              ("decode once + DIS medium per kept frame", floor_s, floor_cpu,
               ratio(floor_s, kept) * 1000, share, cpu_share, f">= {TARGET}",
               verdict(share, TARGET)),
              ("`wsvdcurate run --workers 1 --threads 1`", run.seconds, run.cpu_s,
               ratio(run.seconds, kept) * 1000, 1.0, 1.0, "", ""),
          ])
    print(f"DIS medium per kept frame {dis_before[0]:.0f} ms before the run, {dis_after[0]:.0f} "
          f"ms after it; decoding the clip {decode_s:.2f} s before, {decode_after_s:.2f} s after "
          "(the figures above: the mean of the DIS pair, the first decode).")
    print(f"run: {kept_summary(out / 'runs' / 'kept_t1')}; {run.cores_busy:.2f} cores busy on "
          "average (the next frames decode and the last ones are written on threads of their "
          "own). CPU s: user + system of every thread; the run's include process start, "
          "imports, the whole-video pass and each shot's checks. On a machine shared with "
          "other work the wall ratio moves with the load; the CPU ratio much less.")
    table(f"where a kept frame's time goes (profile of one chunk, {profiled} kept frames, one "
          "thread, decoding and writing in line)", ["step", "ms per kept frame", "share"],
          [(step, ms, f"{ratio(ms, inline_ms):.0%}") for step, ms in steps]
          + [("total, all in line", inline_ms, "100%"),
             ("the same chunk as a worker runs it (decode ahead, write behind)", chunk_ms,
              f"{ratio(chunk_ms, inline_ms):.0%}")])
    tasks = shot_tasks(clip, "bench", LocalStore(out), info, analysis, recipe)
    shots = len(tasks)
    estimate, apply = rectify_costs(tasks[0], recipe)
    per_kept = estimate * shots / max(kept, 1)
    print(f"rectify: {estimate:.0f} CPU ms a shot to estimate its correction "
          f"({recipe.rectify.sample_frames} sampled frames; {shots} shots over {kept} kept frames: "
          f"{per_kept:.1f} ms, {ratio(per_kept, inline_ms):.1%} of a kept frame), and "
          f"{apply:.1f} ms ({ratio(apply, inline_ms):.1%}) to correct the right view of each kept "
          "frame of a shot whose correction is applied (none of this clip's: its views are "
          "aligned, so the profile's row reads 0).")
