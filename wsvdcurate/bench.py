"""Throughput, memory, scaling and accuracy benchmark (`make bench`, `python -m wsvdcurate.bench`).

Every number is measured on clips rendered here from the Middlebury pair (nothing is downloaded)
and printed as plain tables, with ratios against a baseline measured in the same run. Nothing is
asserted about wall-clock times: targets are reported as met or not.

    python -m wsvdcurate.bench          # full: a 20 s 1080p clip and more (~5 min on 2 cores)
    python -m wsvdcurate.bench --quick  # shorter clips everywhere (~2 min); says so in its output
    python -m wsvdcurate.bench --out DIR  # where clips and outputs go [default: bench-out]
    python -m wsvdcurate.bench --only kept-frame  # the run against the matcher alone
    python -m wsvdcurate.bench --only workers     # one worker against two

Generated clips are kept in the output folder and reused by a later run with the same settings.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import av
import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from .executors.local import threads_per_worker
from .executors.loopback_cluster import ADDRESS, LoopbackCluster
from .flow import create_backend
from .manifest import read_manifest
from .outputs import write_exr, write_image
from .pipeline import ANALYSIS_SCALER, CHUNK_FRAMES, analyse_video, working_sizes
from .recipe import Recipe, load_recipe
from .sample import Pair, render_views, side_by_side
from .stages.stereo_checks import compute_disparity, lr_consistent
from .video import (
    decode_frames,
    iter_frames,
    probe,
    sample_indices,
    scaled_size,
    set_decode_threads,
    split_views,
    to_rgb,
)

FPS = 24
RECIPES = Path(__file__).resolve().parents[1] / "stages"  # the checkout's recipes (make bench)


@dataclass(frozen=True)
class Scale:
    """Clip lengths in seconds; `--quick` shortens all of them."""

    name: str
    main_s: float  # the 1080p half-SBS clip (sections 2-4)
    rss_s: float  # the shorter RSS clip; the longer one is 4x this
    worker_clips: int
    worker_s: float
    accuracy_frames: int


FULL = Scale("full", main_s=20.0, rss_s=4.0, worker_clips=4, worker_s=5.0, accuracy_frames=8)
QUICK = Scale("quick", main_s=6.0, rss_s=2.0, worker_clips=4, worker_s=1.5, accuracy_frames=4)


@dataclass(frozen=True)
class ShotSpec:
    """One shot of a rendered clip: camera window, convergence shift, exposure, orientation."""

    window: float = 0.85
    offset_px: float = 0.0
    speed_px: float = 12.0
    gain: float = 1.0
    flip: bool = False


# Four visibly different shots (a different crop and exposure each), so that there are cuts.
MAIN_SHOTS = (
    ShotSpec(),
    ShotSpec(window=0.75, offset_px=15.0, gain=0.6),
    ShotSpec(window=0.8, offset_px=-10.0, flip=True),
    ShotSpec(window=0.7, gain=1.35, speed_px=8.0),
)


# ---------------------------------------------------------------- printing


def table(title: str, headers: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """A plain left-aligned text table."""
    cells = [[str(h) for h in headers]] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = "  ".join("-" * w for w in widths)
    print(f"\n## {title}")
    for i, row in enumerate(cells):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
        if i == 0:
            print(line)
    sys.stdout.flush()


def _cell(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return str(value)


def ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def verdict(value: float, target: float, higher_is_better: bool = True) -> str:
    met = value >= target if higher_is_better else value <= target
    return "met" if met else "NOT met"


def print_environment(scale: Scale, out: Path) -> None:
    import onnxruntime

    table("environment", ["item", "value"], [
        ("cpu count", os.cpu_count()),
        ("python", platform.python_version()),
        ("platform", platform.platform()),
        ("av (PyAV)", av.__version__),
        ("cv2 (OpenCV)", cv2.__version__),
        ("onnxruntime", onnxruntime.__version__),
        ("scenedetect", _scenedetect_version()),
        ("scale", f"{scale.name}" + (" (--quick: shortened clips)" if scale is QUICK else "")),
        ("output folder", out),
    ])


def _scenedetect_version() -> str:
    import scenedetect

    return scenedetect.__version__


# ---------------------------------------------------------------- clips


def shot_frames(pair: Pair, view: tuple[int, int], spec: ShotSpec, frames: int,
                half: bool) -> Iterator[np.ndarray]:
    """SBS frames of one shot, rendered at `view` per eye."""
    for v in render_views(pair, view, frames, spec.window, spec.speed_px, spec.offset_px):
        left, right = v.left, v.right
        if spec.gain != 1.0:
            left, right = (np.clip(x * spec.gain, 0, 255).astype(np.uint8) for x in (left, right))
        if spec.flip:  # upside down keeps the views rectified and the disparities horizontal
            left, right = left[::-1], right[::-1]
        yield side_by_side(left, right, half=half)


def clip_frames(shots: Sequence[tuple[ShotSpec, int]], view: tuple[int, int],
                size: tuple[int, int], half: bool = True) -> Iterator[np.ndarray]:
    """A clip's frames, one shot after another, scaled to `size` (streamed: low memory)."""
    pair = Pair.middlebury()
    for spec, frames in shots:
        for sbs in shot_frames(pair, view, spec, frames, half):
            if sbs.shape[1::-1] != size:
                sbs = cv2.resize(sbs, size, interpolation=cv2.INTER_LINEAR)
            yield sbs


def write_clip(path: Path, frames: Iterator[np.ndarray]) -> tuple[Path, float]:
    """Encode to a temporary name, then rename: a reused clip is always complete."""
    from .sample import encode

    if path.is_file():
        return path, 0.0
    start = time.perf_counter()
    tmp = path.with_name(f".{path.stem}.partial.mp4")
    encode(tmp, frames, fps=FPS)
    tmp.replace(path)
    return path, time.perf_counter() - start


def split_evenly(specs: Sequence[ShotSpec], seconds: float) -> list[tuple[ShotSpec, int]]:
    total = round(seconds * FPS)
    return [(s, total // len(specs) + (i < total % len(specs))) for i, s in enumerate(specs)]


def make_main_clip(out: Path, scale: Scale) -> tuple[Path, float]:
    """1080p half SBS, rendered at 960x540 per view (the source is 741 px wide) and upscaled."""
    shots = split_evenly(MAIN_SHOTS, scale.main_s)
    path = out / "clips" / f"main_1080p_{scale.main_s:g}s.mp4"
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_clip(path, clip_frames(shots, (960, 540), (1920, 1080)))


# ---------------------------------------------------------------- measurements


def decode_only(path: Path) -> tuple[int, float]:
    """Frames and seconds for a threaded PyAV decode, no conversion: the floor."""
    start = time.perf_counter()
    count = 0
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for _ in container.decode(stream):
            count += 1
    return count, time.perf_counter() - start


def analysis_pass(path: Path, recipe: Recipe | None = None) -> tuple[int, float, int]:
    """Frames decoded, seconds and shots found by the whole-video pass (format + shots)."""
    start = time.perf_counter()
    analysis = analyse_video(path, probe(path), recipe or load_recipe())
    return analysis.frames_decoded, time.perf_counter() - start, len(analysis.shots)


SHORT_PASS_S = 6.0  # the short clip the pass is also measured on


def bench_pass(clip: Path, out: Path, scale: Scale, repeat: int = 2) -> None:
    """The whole-video pass (format, shots, letterbox, eye order) against decoding alone, on the
    main clip and on a 6 s one (issue 20: at least 0.8x): each measured `repeat` times, the two
    alternating in one process so that both see the same minute of a machine whose speed drifts.
    The ratio is in frames of the video a second, whatever the pass decoded."""
    clips = [clip]
    if scale.main_s != SHORT_PASS_S:
        clips.append(make_main_clip(out, replace(scale, main_s=SHORT_PASS_S))[0])
    rows = []
    for clip in clips:
        decode_s, pass_s, decode_cpu, pass_cpu = [], [], [], []
        for _ in range(repeat):
            cpu = _process_cpu()
            frames, seconds = decode_only(clip)
            decode_s.append(seconds)
            decode_cpu.append(_process_cpu() - cpu)
            cpu = _process_cpu()
            pass_s.append(analysis_pass(clip)[1])
            pass_cpu.append(_process_cpu() - cpu)
        ratios = [ratio(d, a) for d, a in zip(decode_s, pass_s, strict=True)]
        rows.append((f"{clip.name} ({frames} frames)", _span(decode_s), _span(decode_cpu),
                     _span(pass_s), _span(pass_cpu), _span(ratios), ">= 0.8x",
                     verdict(min(ratios), 0.8)))
    table("the whole-video pass against decoding alone (seconds, CPU s of every thread; "
          f"{repeat} alternating runs each)",
          ["clip", "decode only s", "decode CPU s", "pass s", "pass CPU s", "x decode-only",
           "target", "status"], rows)
    print("The pass decodes every frame (FFmpeg's threads), splits the left view of each "
          "candidate layout into shots, scores 8 format samples on a thread beside it and "
          "votes the eye order on them. Decoding alone keeps most of the cores busy, so what "
          "the pass adds shows in its CPU seconds.")


def _span(values: Sequence[float]) -> str:
    low, high = min(values), max(values)
    return f"{low:.2f}" if f"{low:.2f}" == f"{high:.2f}" else f"{low:.2f}-{high:.2f}"


def _bin(name: str) -> str:
    """A console script of this environment (next to the interpreter), else from PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.is_file() else (shutil.which(name) or name)


@dataclass(frozen=True)
class Child:
    seconds: float
    max_rss_mib: float
    returncode: int
    output: str
    cpu_s: float = 0.0  # user + system, the child and the workers it waited for

    @property
    def cores_busy(self) -> float:
        """Average number of cores kept busy over the run."""
        return self.cpu_s / self.seconds if self.seconds else 0.0


def _status_kib(pid: int, field: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            with open(f"/proc/{parent}/task/{parent}/children") as f:
                children = [int(c) for c in f.read().split()]
        except OSError:
            children = []
        found += children
        todo += children
    return found


class TreeMemory(threading.Thread):
    """Peak memory of a process and its workers, from /proc.

    wait4's ru_maxrss is no use here: Linux carries the high-water mark over exec, so a child
    forked from this (large) process reports at least this process's size. VmHWM is per address
    space; the tree's peak is the largest sum of VmRSS seen, polled every 50 ms.
    """

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.pid, self.peak_kib, self._done = pid, 0, threading.Event()

    def run(self) -> None:
        while not self._done.wait(0.05):
            tree = [self.pid, *_descendants(self.pid)]
            total = sum(_status_kib(p, "VmRSS") for p in tree)
            self.peak_kib = max(self.peak_kib, total, _status_kib(self.pid, "VmHWM"))

    def stop(self) -> float:
        """The peak, MiB; call before the process is reaped."""
        self.peak_kib = max(self.peak_kib, _status_kib(self.pid, "VmHWM"))
        self._done.set()
        self.join()
        return self.peak_kib / 1024


def run_child(command: Sequence[str], env: dict[str, str] | None = None) -> Child:
    """Run a command: wall and CPU seconds (wait4), and the peak memory of its process tree."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)
    memory = TreeMemory(proc.pid)
    memory.start()
    assert proc.stdout is not None
    output = proc.stdout.read()  # to EOF; not communicate(), which would reap the child
    proc.stdout.close()
    os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT)  # exited, not yet reaped
    peak = memory.stop()
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    return Child(seconds, peak, proc.returncode, output, usage.ru_utime + usage.ru_stime)


def curate(paths: Sequence[Path], out: Path, workers: int, threads: int | None = None,
           extra: Sequence[str] = (), cluster: LoopbackCluster | None = None) -> Child:
    """`wsvdcurate run` with the default recipe, in a fresh process (fresh thread settings);
    with `cluster`, its driver in the cluster's namespace."""
    shutil.rmtree(out, ignore_errors=True)
    args = ["run", *map(str, paths), "--out", str(out), "--workers", str(workers), "--force",
            "--log-level", "warning"]
    if threads is not None:
        args += ["--threads", str(threads)]
    args += list(extra)
    command = cluster.driver(*args) if cluster else [_bin("wsvdcurate"), *args]
    child = run_child(command, cluster.env if cluster else None)
    if child.returncode != 0:
        print(f"warning: {' '.join(command)} exited {child.returncode}:\n{child.output[-2000:]}")
    return child


def kept_summary(out: Path) -> str:
    """Shots accepted / total, frames written and rejection reasons, from the run's manifests."""
    accepted = total = frames = 0
    reasons: Counter[str] = Counter()
    for path in sorted((out / "manifests").glob("*.json")):
        for shot in read_manifest(path).shots:
            total += 1
            accepted += shot.status == "accepted"
            frames += len(shot.frames)
            reasons.update(r.code for r in shot.reasons)
    why = ", ".join(f"{code} x{n}" for code, n in sorted(reasons.items()))
    return f"{accepted}/{total} shots accepted, {frames} frames written" + (
        f" (rejections: {why})" if why else "")


# ---------------------------------------------------------------- section 1: a kept frame


def decode_rgb_once(path: Path) -> tuple[int, float, float]:
    """Frames, seconds and CPU seconds (all threads) to decode the clip once to RGB at its own
    size (PyAV, threads AUTO)."""
    start, cpu = time.perf_counter(), _process_cpu()
    count = 0
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for frame in container.decode(stream):
            frame.to_ndarray(format="rgb24")
            count += 1
    return count, time.perf_counter() - start, _process_cpu() - cpu


def _process_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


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


# The steps of a kept frame, each the cumulative time of the functions named (module, name).
STEPS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("decode (FFmpeg, 1 thread)", (("video.py", "iter_frames"),)),
    ("scale to the working size (swscale)", (("video.py", "to_rgb"),)),
    ("SGBM matching, both directions", (("sgbm.py", "_match"),)),
    ("cross-check + match support", (("sgbm.py", "cross_checked"),
                                     ("sgbm.py", "match_support"))),
    ("membrane fill (with the solve)", (("sgbm.py", "fill_weak"),)),
    ("  of it: plane fit", (("sgbm.py", "fit_flat_surfaces"),)),
    ("  of it: the sparse solve", (("sgbm.py", "_solve_membrane"),)),
    ("vertical search + misalignment fit", (("sgbm.py", "vertical_offset"),
                                            ("sgbm.py", "fit_misalignment"))),
    ("vertical from the misalignment field", (("sgbm.py", "vertical"),)),
    ("depth-edge reselection", (("sgbm.py", "reselect_at_edges"),)),
    ("left-right check", (("stereo_checks.py", "lr_consistent"),)),
    ("temporal flow (static check)", (("pipeline.py", "__call__"), ("pipeline.py", "prepare"))),
    ("EXR write", (("outputs.py", "write_exr"),)),
    ("image write", (("outputs.py", "write_image"),)),
)
_NESTED = ("  of it:",)  # rows inside the row above: not added to the total


def step_costs(clip: Path, recipe: Recipe, frames: int = 48
               ) -> tuple[list[tuple[str, float]], float, float, int]:
    """Milliseconds per kept frame of each step, from a profile of one chunk of the clip's first
    accepted shot processed as a worker does it at one thread (`process_chunk`), but with its
    decoding and writing in line so that the profile sees them, the rest of its time as
    "other"; the chunk's ms per kept frame so, and as a worker runs it (decoding ahead and
    writing behind on threads of their own); its kept frames."""
    import cProfile
    import pstats

    from .pipeline import (
        ChunkTask,
        process_chunk,
        set_worker_threads,
        shot_tasks,
        start_shot,
    )

    info = probe(clip)
    analysis = analyse_video(clip, info, recipe)
    out = Path(tempfile.mkdtemp(prefix="wsvd-bench-steps-"))
    set_worker_threads(1)
    try:
        for task in shot_tasks(clip, "bench", out, info, analysis, recipe):
            shot, bars, rig = start_shot(task, recipe)
            if shot.status == "accepted":
                break
        else:
            raise RuntimeError(f"{clip}: no shot accepted, nothing to profile")
        chunk = ChunkTask(task, bars, task.start_frame,
                          min(task.end_frame, task.start_frame + frames), rig)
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
        seconds = sum(entry[3] for (file, _, name), entry in stats.items()
                      if any(file.endswith(f"/{module}") and name == wanted
                             for module, wanted in functions))
        rows.append((step, seconds / kept * 1000))
    counted = sum(ms for step, ms in rows if not step.startswith(_NESTED))
    rows.append(("other (Python, copies, the rest)", inline / kept * 1000 - counted))
    return rows, inline / kept * 1000, wall / kept * 1000, len(result.frames)


def bench_kept_frame(clip: Path, out: Path) -> None:
    """The run at one worker and one thread against the paper's method on the same clip: decode
    it once, plus DIS medium both ways and the left-right check per kept frame (issue 20)."""
    recipe = load_recipe()
    info = probe(clip)
    fmt = analyse_video(clip, info, recipe).format
    size, width, height = working_sizes(info, fmt, recipe.stereo_checks.working_width)
    # The machine's speed drifts from minute to minute (other guests of its host): the floor is
    # measured right before and right after the run, and their mean taken.
    tolerance = recipe.stereo_checks.lr_tolerance_px
    frames, decode_s, decode_cpu = decode_rgb_once(clip)
    dis_before = matcher_ms(clip, size, fmt.label, tolerance)
    run = curate([clip], out / "runs" / "kept_t1", 1, threads=1)
    kept = _kept_frames(out / "runs" / "kept_t1")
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
               ratio(floor_s, kept) * 1000, share, cpu_share, ">= 0.75", verdict(share, 0.75)),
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


def _kept_frames(out: Path) -> int:
    return sum(len(shot.frames) for path in (out / "manifests").glob("*.json")
               for shot in read_manifest(path).shots)


# ---------------------------------------------------------------- sections 2-4


def _per_call_ms(fn: Callable[[], object], repeat: int) -> float:
    fn()  # warm up (allocations, lazy imports)
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat * 1000


def frame_costs(clip: Path, out: Path,
                sample: int = 96) -> tuple[list[tuple[str, float]], float]:
    """Milliseconds per frame of each step a kept frame goes through, on one thread, and of the
    disparity step with DIS medium (the default before issue 9), measured beside it."""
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
        previous = create_backend("dis", preset="medium")  # the default until issue 9
        temporal = create_backend("dis", preset=recipe.frames.temporal_flow.preset)
        tiny = scaled_size(width, height, recipe.frames.temporal_width)
        a, b = (cv2.resize(v, tiny, interpolation=cv2.INTER_AREA) for v in (left, right))
        disp = compute_disparity(left, right, disparity, recipe.stereo_checks.lr_tolerance_px)
        channels = {"disparity": disp.disparity, "vertical": disp.vertical,
                    "valid": disp.valid.astype(np.float32)}
        scratch = out / "scratch"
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
            (f"EXR write ({recipe.frames.exr_compression}, 3 {recipe.frames.exr_pixel_type} "
             "channels)", _per_call_ms(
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
    cores = os.cpu_count() or 1
    table("cost of one kept frame, one thread (the shot unit decodes its frames again)",
          ["step", "ms per frame", "share"],
          [(name, ms, f"{ms / total:.0%}") for name, ms in costs] + [("total", total, "100%")])
    before = total - costs[4][1] + dis_ms
    print(f"a kept frame with DIS medium disparity (the default before): {before:.1f} ms; "
          f"now {total:.1f} ms = {ratio(total, before):.2f}x (limit 1.5x). Disparity alone: "
          f"{costs[4][1]:.1f} against {dis_ms:.1f} ms.")
    ceiling = cores * 1000 / total
    print(f"ceiling on {cores} cores with every core busy: {ceiling:.1f} frames/s = "
          f"{ratio(ceiling, decode_fps):.2f}x decode-only; the decode-only floor itself uses "
          f"{cores} threads. Per-frame disparity alone caps it at "
          f"{cores * 1000 / costs[4][1]:.1f} frames/s.")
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
               ratio(e2e_fps, decode_fps), ">= 0.5x", verdict(ratio(e2e_fps, decode_fps), 0.5)),
              ("the same with stages/preview.toml (every 10th frame)", preview.seconds,
               preview_fps, ratio(preview_fps, decode_fps), "", ""),
          ])
    print(f"end to end: {kept_summary(out / 'runs' / 'main')}; {run.cores_busy:.2f} of "
          f"{workers} cores busy on average; {ratio(e2e_fps, ceiling):.0%} of the ceiling above. "
          "Wall time includes process start and imports.")
    return frames, decode_s


def scenedetect_cli(clip: Path) -> tuple[float, int | None]:
    """`scenedetect -i CLIP detect-hist list-scenes -n`: seconds and scenes it reports."""
    child = run_child([_bin("scenedetect"), "-i", str(clip), "detect-hist", "list-scenes", "-n"])
    found = re.search(r"Detected (\d+) scenes", child.output)
    if child.returncode != 0:
        print(f"warning: scenedetect exited {child.returncode}:\n{child.output[-2000:]}")
    return child.seconds, int(found.group(1)) if found else None


def bench_shots(clip: Path, frames: int) -> None:
    _, ours_s, ours_shots = analysis_pass(clip)
    theirs_s, theirs_shots = scenedetect_cli(clip)
    table(f"shot detection on {clip.name} (rendered with {len(MAIN_SHOTS)} shots)",
          ["tool", "seconds", "frames/s", "x scenedetect", "shots found"], [
              ("scenedetect CLI: detect-hist list-scenes -n", theirs_s, frames / theirs_s, 1.0,
               theirs_shots if theirs_shots is not None else "?"),
              ("wsvdcurate analyse_video (format + shots + bars)", ours_s, frames / ours_s,
               ratio(frames / ours_s, frames / theirs_s), ours_shots),
          ])
    print("scenedetect: its defaults (OpenCV backend, automatic downscale, 0.6 s min scene); "
          "its time includes process start. Ours: one pass, also format and letterbox, "
          "shots on the left view at 320 px.")


def mono_clip(out: Path, frames: int) -> Path:
    """A mono 1280x720 pan (the Middlebury left view alone), long enough to be sought first."""
    pair = Pair.middlebury()
    views = (cv2.resize(v.left, (1280, 720), interpolation=cv2.INTER_LINEAR)
             for v in render_views(pair, (640, 360), frames, 0.85, 6.0, 0.0))
    path, _ = write_clip(out / "clips" / f"mono_720p_{frames}f.mp4", views)
    return path


def bench_mono(out: Path) -> None:
    recipe = load_recipe()
    clip = mono_clip(out, recipe.stereo_format.seek_min_frames + 600)
    frames, decode_s = decode_only(clip)
    whole = recipe.model_copy(update={"stereo_format": recipe.stereo_format.model_copy(
        update={"seek_min_frames": 10**9})})
    whole_decoded, whole_s, _ = analysis_pass(clip, whole)
    seek_decoded, seek_s, _ = analysis_pass(clip, recipe)
    run = curate([clip], out / "runs" / "mono", 1)
    (manifest,) = [read_manifest(p) for p in (out / "runs" / "mono" / "manifests").glob("*.json")]
    verdict_text = f"{manifest.status} ({', '.join(r.code for r in manifest.reasons)})"
    table(f"a mono video, {frames} frames 1280x720 (not stereo: rejected)",
          ["pass", "seconds", "frames decoded", "x decode-only time", "result"], [
              ("decode only (PyAV, threads AUTO)", decode_s, frames, 1.0, ""),
              ("analysis, decoding it whole", whole_s, whole_decoded, ratio(whole_s, decode_s),
               ""),
              ("analysis, seeking to the samples first (default)", seek_s, seek_decoded,
               ratio(seek_s, decode_s), ""),
              ("`wsvdcurate run --workers 1`", run.seconds, "", ratio(run.seconds, decode_s),
               verdict_text),
          ])
    print(f"videos of {recipe.stereo_format.seek_min_frames} frames or more are sampled by "
          "seeking; one that is not stereo is never decoded whole. The run's time includes "
          "process start and imports.")


# ---------------------------------------------------------------- section 5: memory


def rss_clips(out: Path, scale: Scale) -> tuple[Path, Path]:
    """640x360 half SBS, two shots (a pan, then a slow near-static pan); the second clip is the
    first with each shot four times as long. Same shots, same models: only the length differs."""
    half = round(scale.rss_s * FPS / 2)
    moving, slow = ShotSpec(), ShotSpec(window=0.75, speed_px=0.05, gain=0.7)
    folder = out / "clips"
    short, _ = write_clip(folder / f"rss2_{scale.rss_s:g}s.mp4",
                          clip_frames([(moving, half), (slow, half)], (640, 360), (640, 360)))
    long, _ = write_clip(folder / f"rss2_{4 * scale.rss_s:g}s.mp4",
                         clip_frames([(moving, 4 * half), (slow, 4 * half)], (640, 360),
                                     (640, 360)))
    return short, long


def bench_memory(out: Path, scale: Scale) -> None:
    rows = []
    peaks = []
    for clip in rss_clips(out, scale):
        run = curate([clip], out / "runs" / f"rss_{clip.stem}", 1)
        peaks.append(run.max_rss_mib)
        info = probe(clip)
        rows.append((clip.name, info.frame_count, run.seconds, run.max_rss_mib,
                     kept_summary(out / "runs" / f"rss_{clip.stem}")))
    table("peak RSS, `wsvdcurate run --workers 1` (one process: the whole run)",
          ["clip (640x360 half SBS)", "frames", "seconds", "peak RSS MiB", "result"], rows)
    growth = ratio(peaks[1], peaks[0])
    print(f"peak RSS 4x clip / 1x clip = {growth:.3f} (target ~1: independent of length): "
          f"{verdict(growth, 1.1, higher_is_better=False)} (<= 1.10). Both clips: a pan, then a "
          "slow pan (static frames: decoded and flow-checked, not written); each shot of the "
          "4x clip is 4x as long.")


# ---------------------------------------------------------------- section 6: workers


def worker_clips(out: Path, scale: Scale) -> list[Path]:
    """Distinct short clips (a different shift each, so no two are duplicates)."""
    folder = out / "clips" / f"workers_{scale.worker_s:g}s"
    folder.mkdir(parents=True, exist_ok=True)
    frames = round(scale.worker_s * FPS)
    paths = []
    for i in range(scale.worker_clips):
        spec = ShotSpec(offset_px=4.0 * i, speed_px=10.0 + i)
        path, _ = write_clip(folder / f"clip_{i}.mp4",
                             clip_frames([(spec, frames)], (640, 360), (640, 360)))
        paths.append(path)
    return paths


def bench_workers(out: Path, scale: Scale) -> None:
    clips = worker_clips(out, scale)
    folder = clips[0].parent
    cores = os.cpu_count() or 1
    one = curate([folder], out / "runs" / "workers_1", 1)  # threads: all the cores
    one_thread = curate([folder], out / "runs" / "workers_1t1", 1, threads=1)
    two = curate([folder], out / "runs" / "workers_2", 2)  # threads: cores / 2 each
    speedup = ratio(one.seconds, two.seconds)
    table(f"workers on a folder of {len(clips)} clips x {scale.worker_s:g} s (640x360 half SBS)",
          ["run", "seconds", "cores busy", "speedup", "target", "status", "result"], [
              (f"--workers 1 (threads {threads_per_worker(1)})", one.seconds, one.cores_busy,
               1.0, "", "", kept_summary(out / "runs" / "workers_1")),
              ("--workers 1 --threads 1", one_thread.seconds, one_thread.cores_busy,
               ratio(one.seconds, one_thread.seconds), "", "",
               kept_summary(out / "runs" / "workers_1t1")),
              (f"--workers 2 (threads {threads_per_worker(2)} each)", two.seconds,
               two.cores_busy, speedup, ">= 1.8x", verdict(speedup, 1.8),
               kept_summary(out / "runs" / "workers_2")),
          ])
    print(f"on {cores} cores. Speedup is against `--workers 1`, which gives one worker all the "
          f"cores' threads. At one thread per worker, 2 workers are "
          f"{ratio(one_thread.seconds, two.seconds):.2f}x one. Cores busy = CPU seconds / wall "
          "seconds; each run includes process start, imports and one text-model load per worker.")


def bench_ray(out: Path, scale: Scale) -> None:
    """The same folder through Ray on a two-node cluster here (one CPU a node) and through the
    local pool at the same CPU count: what the Ray executor costs."""
    folder = worker_clips(out, scale)[0].parent
    local = curate([folder], out / "runs" / "ray_local_pool", 2, threads=1)
    try:
        cluster = LoopbackCluster(Path(tempfile.mkdtemp(prefix="wsvd-bench-ray-")))
    except OSError as exc:  # not root, or no unshare: no namespaces for a loopback cluster
        print(f"\nray: skipped, no loopback cluster here ({exc})")
        return
    try:
        started = time.perf_counter()
        cluster.start_node(head=True)
        time.sleep(1)
        cluster.start_node()
        cluster.wait_for(2)
        up_s = time.perf_counter() - started
        ray = curate([folder], out / "runs" / "ray_cluster", 2, threads=1, cluster=cluster,
                     extra=["--executor", "ray", "--ray-address", ADDRESS])
    finally:
        cluster.stop()
    overhead = ray.seconds / local.seconds - 1
    table(f"Ray on a folder of {scale.worker_clips} clips x {scale.worker_s:g} s, 2 CPUs",
          ["run", "seconds", "overhead", "target", "status", "result"], [
              ("local pool, --workers 2 --threads 1", local.seconds, "", "", "",
               kept_summary(out / "runs" / "ray_local_pool")),
              ("Ray, 2 nodes x 1 CPU, --workers 2 --threads 1", ray.seconds, f"{overhead:+.1%}",
               "<= +15%", verdict(overhead, 0.15, higher_is_better=False),
               kept_summary(out / "runs" / "ray_cluster")),
          ])
    print(f"The cluster (two `ray start` on 127.0.0.1) was up in {up_s:.1f} s, not counted; the "
          "Ray run counts its driver's connection to it, and the shared-storage check.")


def bench_long_shot(out: Path, scale: Scale) -> None:
    """One long shot: its frames are work units (chunks), shared out between the workers."""
    chunk = CHUNK_FRAMES if scale is FULL else 48  # the default, or less for --quick
    frames = 2 * chunk
    clip, _ = write_clip(out / "clips" / f"long_shot_{frames}f.mp4",
                         clip_frames([(ShotSpec(), frames)], (640, 360), (640, 360)))
    chunks = ["--chunk-frames", str(chunk)]
    runs = {
        "long_1": ("--workers 1", curate([clip], out / "runs" / "long_1", 1, extra=chunks)),
        "long_2_whole": (f"--workers 2 --chunk-frames {frames} (the shot is one unit)",
                         curate([clip], out / "runs" / "long_2_whole", 2,
                                extra=["--chunk-frames", str(frames)])),
        "long_2": (f"--workers 2 --chunk-frames {chunk}",
                   curate([clip], out / "runs" / "long_2", 2, extra=chunks)),
    }
    base = runs["long_1"][1].seconds
    table(f"one shot of {frames} frames (640x360 half SBS)",
          ["run", "seconds", "cores busy", "speedup", "result"],
          [(name, run.seconds, run.cores_busy, ratio(base, run.seconds),
            kept_summary(out / "runs" / key)) for key, (name, run) in runs.items()])
    print(f"an accepted shot's frames are processed in chunks of {CHUNK_FRAMES} frames by "
          "default (--chunk-frames), each a work unit of its own")


# ---------------------------------------------------------------- section 7: accuracy


SGBM_MIN, SGBM_NUM = -48, 144  # one fixed search range for every offset: d in [-48, 96)


def sgbm_matcher() -> cv2.StereoSGBM:
    block = 5
    return cv2.StereoSGBM.create(
        minDisparity=SGBM_MIN, numDisparities=SGBM_NUM, blockSize=block,
        P1=8 * 3 * block**2, P2=32 * 3 * block**2, disp12MaxDiff=-1, uniquenessRatio=10,
        speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def sgbm_disparity(left: np.ndarray, right: np.ndarray,
                   tolerance_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """SGBM disparity (d = x_left - x_right) and validity: SGBM's own plus a left-right check.

    The right view's disparity is SGBM on the mirrored pair (mirrored right as the left image):
    the same sign and range, so the same matcher serves both.
    """
    matcher = sgbm_matcher()
    gl, gr = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (left, right))
    d_left = matcher.compute(gl, gr).astype(np.float32) / 16
    d_right = matcher.compute(gr[:, ::-1].copy(), gl[:, ::-1].copy())[:, ::-1]
    d_right = d_right.astype(np.float32) / 16
    own = (d_left > SGBM_MIN - 1) & np.isfinite(d_left)
    xs = np.arange(left.shape[1])[None, :] - np.round(d_left).astype(int)
    inside = (xs >= 0) & (xs < left.shape[1])
    back = np.take_along_axis(d_right, np.clip(xs, 0, left.shape[1] - 1), axis=1)
    consistent = inside & (back > SGBM_MIN - 1) & (np.abs(d_left - back) <= tolerance_px)
    return d_left, own & consistent


def score(d: np.ndarray, valid: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """Mean |d - gt| and >2 px fraction over GT-valid pixels marked valid; their coverage."""
    known = np.isfinite(gt)
    both = known & valid
    if not both.any():
        return float("nan"), 0.0, float("nan")
    err = np.abs(d[both] - gt[both])
    return float(err.mean()), float(both.sum() / known.sum()), float((err > 2).mean())


def accuracy_pair(out: Path, offset: float, frames: int) -> list[tuple[str, tuple]]:
    """Render, encode (full SBS, 640x360 per view), decode back; score both methods per frame."""
    from .sample import encode

    views = list(render_views(Pair.middlebury(), (640, 360), frames, offset_px=offset))
    path = out / "clips" / f"accuracy_offset_{offset:+g}.mp4"
    encode(path, (side_by_side(v.left, v.right, half=False) for v in views), fps=FPS)
    backends = {
        "sgbm (SGBM 0.625x, cross-checked, filled, edges) + LR check": create_backend("sgbm"),
        "DIS medium + LR check (the default before)": create_backend("dis", preset="medium"),
        "DIS fast + LR check (cheaper)": create_backend("dis", preset="fast"),
    }
    results: list[tuple[str, tuple]] = []
    for (_, rgb), view in zip(decode_frames(path, (1280, 360)), views, strict=True):
        left, right = split_views(rgb, "sbs")
        for name, backend in backends.items():
            disp = compute_disparity(left, right, backend, 1.0)
            results.append((name, score(disp.disparity, disp.valid, view.disparity)))
        results.append(("OpenCV SGBM 3-way + LR check",
                        score(*sgbm_disparity(left, right), view.disparity)))
    return results


def bench_accuracy(out: Path, scale: Scale) -> None:
    rows = []
    for offset in (0.0, 30.0, -20.0):
        results = accuracy_pair(out, offset, scale.accuracy_frames)
        gt = next(render_views(Pair.middlebury(), (640, 360), 1, offset_px=offset)).disparity
        for method in dict.fromkeys(name for name, _ in results):
            values = np.array([r for name, r in results if name == method])
            mean_err, coverage, bad = np.nanmean(values, axis=0)
            rows.append((f"{offset:+g}", f"{np.nanmin(gt):.0f}..{np.nanmax(gt):.0f}", method,
                         mean_err, f"{coverage:.1%}", f"{bad:.1%}"))
    table(f"accuracy vs Middlebury ground truth ({scale.accuracy_frames} frames per offset, "
          "640x360 per view, full SBS H.264 round trip)",
          ["offset px", "GT d range", "method", "mean |d-gt| px", "GT px marked valid",
           "valid >2 px off"], rows)
    print(f"SGBM: fixed range [{SGBM_MIN}, {SGBM_MIN + SGBM_NUM}) for all offsets, block 5; "
          "valid = its own valid disparities and |d_L - d_R| <= 1 px. DIS: LR tolerance 1 px.")


# ---------------------------------------------------------------- ONNX stereo adapter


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

    from .flow.onnx import OnnxFlow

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
               f"beyond the user's: {overhead:.1%}, <= 5 %: {verdict(overhead, 0.05, False)}"),
              ("adapter: stereo_flows (whole pair)", whole, f"{whole / bare:.2f}x",
               "range + mirror + misalignment"),
          ])
    print(f"load average during the row: {load:.1f} on {os.cpu_count()} cores (above the core "
          "count the two runs' ratio is noise; the adapter's own work, timed alone, holds)")


def _export_bench_stereo_net(out: Path) -> Path | None:
    tests = Path(__file__).resolve().parents[1] / "tests"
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


# ---------------------------------------------------------------- main


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m wsvdcurate.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help=f"shorter clips: main {QUICK.main_s:g} s instead of "
                        f"{FULL.main_s:g} s, RSS {QUICK.rss_s:g}/{4 * QUICK.rss_s:g} s, "
                        f"workers {QUICK.worker_clips} x {QUICK.worker_s:g} s")
    parser.add_argument("--out", type=Path, default=Path("bench-out"),
                        help="clips and outputs [default: bench-out]")
    parser.add_argument("--only", choices=["kept-frame", "pass", "workers"],
                        help="one section: kept-frame, the run against decode + DIS medium per "
                        "kept frame, with where a kept frame's time goes; pass, the whole-video "
                        "pass against decoding alone on the main clip and a 6 s one; workers, "
                        "one worker against two on a folder of clips")
    parser.add_argument("--figures", type=Path, default=None,
                        help="also write what it prints to this Markdown file (make bench: "
                        "docs/bench-figures.md, which docs/performance.md links)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    scale = QUICK if args.quick else FULL
    out: Path = args.out
    start = time.perf_counter()
    print_environment(scale, out)
    if args.only == "workers":
        bench_workers(out, scale)
        return
    clip, made_s = make_main_clip(out, scale)
    print(f"\nmain clip: {clip} " + (f"(rendered and encoded in {made_s:.1f} s)" if made_s
                                       else "(reused from an earlier run)"))
    if args.only == "pass":
        bench_pass(clip, out, scale)
        return
    bench_kept_frame(clip, out)
    if args.only == "kept-frame":
        return
    bench_pass(clip, out, scale)
    frames, _ = bench_throughput(clip, out)
    bench_shots(clip, frames)
    bench_mono(out)
    bench_memory(out, scale)
    bench_workers(out, scale)
    bench_ray(out, scale)
    bench_long_shot(out, scale)
    bench_accuracy(out, scale)
    bench_onnx_stereo(out)
    print(f"\nbenchmark finished in {time.perf_counter() - start:.0f} s")


class _Tee:
    """A stdout that also keeps what it is given."""

    def __init__(self, stream) -> None:
        self.stream, self.kept = stream, []

    def write(self, text: str) -> int:
        self.kept.append(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def main_keeping_figures(argv: Sequence[str] | None = None) -> None:
    """`main`, and with --figures what it printed written to that file, as a page includes it."""
    figures = parse_args(argv).figures
    if figures is None:
        main(argv)
        return
    import contextlib

    tee, load_before = _Tee(sys.stdout), os.getloadavg()[0]
    with contextlib.redirect_stdout(tee):
        main(argv)
    header = "<!-- Written by `make bench` (python -m wsvdcurate.bench --figures): do not edit. -->"
    # Other work on the machine slows every figure: say how busy it was.
    load = (f"Load average (1 min) {load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at "
            f"the end, on {os.cpu_count()} cores.")
    figures.write_text(f"{header}\n# Bench output\n\n{load}\n\n```\n"
                       + "".join(tee.kept).strip() + "\n```\n")


if __name__ == "__main__":
    main_keeping_figures()
