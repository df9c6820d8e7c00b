"""Workers: one against two on a folder of clips (`--only workers`), and one long shot shared
out between two workers in chunks."""

from __future__ import annotations

import os
from pathlib import Path

from wsvdcurate.executors.local import threads_per_worker

from .clips import FPS, ShotSpec, clip_frames, write_clip
from .common import FULL, Scale, curate, kept_summary, ratio, table, verdict
from .internals import CHUNK_FRAMES

TARGET = 1.8  # two workers' speedup over one with all the cores' threads
QUICK_CHUNK_FRAMES = 48  # --quick's long shot: two chunks of this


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
               two.cores_busy, speedup, f">= {TARGET}x", verdict(speedup, TARGET),
               kept_summary(out / "runs" / "workers_2")),
          ])
    print(f"on {cores} cores. Speedup is against `--workers 1`, which gives one worker all the "
          f"cores' threads. At one thread per worker, 2 workers are "
          f"{ratio(one_thread.seconds, two.seconds):.2f}x one. Cores busy = CPU seconds / wall "
          "seconds; each run includes process start, imports and one text-model load per worker.")


def bench_long_shot(out: Path, scale: Scale) -> None:
    """One long shot: its frames are work units (chunks), shared out between the workers."""
    chunk = CHUNK_FRAMES if scale is FULL else QUICK_CHUNK_FRAMES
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
