"""The whole-video pass (format, shots, letterbox, eye order): against decoding alone
(`--only pass`), against scenedetect's shot detection, and on a mono video it rejects."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import cv2

from wsvdcurate.recipe import load_recipe
from wsvdcurate.sample import Pair, render_views

from .clips import MAIN_SHOTS, make_main_clip, write_clip
from .common import (
    Scale,
    analysis_pass,
    console_script,
    curate,
    decode_only,
    manifests,
    process_cpu,
    ratio,
    run_child,
    span,
    table,
    verdict,
)

SHORT_PASS_S = 6.0  # the short clip the pass is also measured on
TARGET = 0.8  # the pass's frames/s over decoding alone's


def bench_pass(clip: Path, out: Path, scale: Scale, repeat: int = 2) -> None:
    """The whole-video pass (format, shots, letterbox, eye order) against decoding alone, on the
    main clip and on a 6 s one: each measured `repeat` times, the two alternating in one process
    so that both see the same minute of a machine whose speed drifts. The ratio is in frames of
    the video a second, whatever the pass decoded."""
    clips = [clip]
    if scale.main_s != SHORT_PASS_S:
        clips.append(make_main_clip(out, replace(scale, main_s=SHORT_PASS_S))[0])
    rows = []
    for clip in clips:
        decode_s, pass_s, decode_cpu, pass_cpu = [], [], [], []
        for _ in range(repeat):
            cpu = process_cpu()
            frames, seconds = decode_only(clip)
            decode_s.append(seconds)
            decode_cpu.append(process_cpu() - cpu)
            cpu = process_cpu()
            pass_s.append(analysis_pass(clip)[1])
            pass_cpu.append(process_cpu() - cpu)
        ratios = [ratio(d, a) for d, a in zip(decode_s, pass_s, strict=True)]
        rows.append((f"{clip.name} ({frames} frames)", span(decode_s), span(decode_cpu),
                     span(pass_s), span(pass_cpu), span(ratios), f">= {TARGET}x",
                     verdict(min(ratios), TARGET)))
    table("the whole-video pass against decoding alone (seconds, CPU s of every thread; "
          f"{repeat} alternating runs each)",
          ["clip", "decode only s", "decode CPU s", "pass s", "pass CPU s", "x decode-only",
           "target", "status"], rows)
    print("The pass decodes every frame (FFmpeg's threads), splits the left view of each "
          "candidate layout into shots, scores 8 format samples on a thread beside it and "
          "votes the eye order on them. Decoding alone keeps most of the cores busy, so what "
          "the pass adds shows in its CPU seconds.")


def scenedetect_cli(clip: Path) -> tuple[float, int | None]:
    """`scenedetect -i CLIP detect-hist list-scenes -n`: seconds and scenes it reports."""
    child = run_child([console_script("scenedetect"), "-i", str(clip), "detect-hist",
                       "list-scenes", "-n"])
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
    (manifest,) = manifests(out / "runs" / "mono")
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
