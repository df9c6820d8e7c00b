"""Peak memory of a run, on a clip and on the same clip with each shot four times as long: it
should not grow with the clip's length."""

from __future__ import annotations

from pathlib import Path

from wsvdcurate.video import probe

from .clips import FPS, ShotSpec, clip_frames, write_clip
from .common import Scale, curate, kept_summary, ratio, table, verdict

TARGET = 1.1  # peak RSS of the 4x clip over the 1x clip's, at most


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
          f"{verdict(growth, TARGET, higher_is_better=False)} (<= {TARGET:.2f}). Both clips: a "
          "pan, then a slow pan (static frames: decoded and flow-checked, not written); each "
          "shot of the 4x clip is 4x as long.")
