"""The shot split and frame numbers on real files: PySceneDetect's own test clips (real footage
with fades, a synthetic fade ramp, a frame counter) and the counter re-encoded with timestamps
that do not start at zero."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import manifests, run_cli
from fixtures import middlebury_sbs, reencode

from wsvdcurate.recipe import ShotsConfig
from wsvdcurate.stages.shots import ShotSplitter, shot_ranges
from wsvdcurate.units.analysis import ANALYSIS_SCALER
from wsvdcurate.video import decode_frames, iter_frames, probe, scaled_size, seek_frame, to_rgb

CLIPS = "pyscenedetect_resources"


def _split(path: Path, cfg: ShotsConfig | None = None) -> list[tuple[int, int]]:
    """Shots of a mono clip fed whole at the analysis width (the decode pass feeds a left view)."""
    cfg = cfg or ShotsConfig()
    info = probe(path)
    splitter = ShotSplitter(cfg, info.fps)
    size = scaled_size(info.width, info.height, cfg.analysis_width)
    for index, frame in iter_frames(path, fps=info.fps):
        splitter.feed(index, to_rgb(frame, size, ANALYSIS_SCALER))
    return splitter.finish()


def _means(path: Path) -> np.ndarray:
    """Each frame's mean over its pixels and channels (what `fade_luma` is compared with),
    measured apart from the split: at 160x90, bilinear."""
    return np.array([rgb.mean() for _, rgb in decode_frames(path, (160, 90))])


def _black_stretches(means: np.ndarray, fade_luma: float) -> list[tuple[int, int]]:
    """[start, stop) runs of frames under fade_luma."""
    black = np.concatenate([[False], means < fade_luma, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(black))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _check_cover(shots: list[tuple[int, int]], frames: int, min_len: int) -> None:
    assert shots[0][0] == 0 and shots[-1][1] == frames
    assert all(a[1] == b[0] for a, b in itertools.pairwise(shots))
    assert min(b - a for a, b in shots) >= min_len, shots


def _detect_hist(path: Path) -> list[int]:
    """PySceneDetect's own `detect-hist` (its decoding, its defaults): the cut frames."""
    from scenedetect import SceneManager, open_video
    from scenedetect.detectors import HistogramDetector

    manager = SceneManager()
    manager.add_detector(HistogramDetector())
    manager.detect_scenes(open_video(str(path)))
    return [start.frame_num for start, _ in manager.get_scene_list()[1:]]


def test_testvideo_cuts_are_pyscenedetects_or_fade_edges(shared):
    """testvideo.mp4, real footage: detect-hist cuts at 30, 180, 211, 360, 394, 691. Ours are
    those within a frame, or the edges of a black stretch, which is a shot of its own; the
    detect-hist cuts that are not ours fall inside those black shots (its detector fires on the
    fade's ramp)."""
    path = shared / CLIPS / "testvideo.mp4"
    cfg, frames = ShotsConfig(), probe(path).frame_count
    shots, reference = _split(path, cfg), _detect_hist(path)
    _check_cover(shots, frames, cfg.min_scene_len)
    black = [s for s in _black_stretches(_means(path), cfg.fade_luma)
             if s[1] - s[0] >= cfg.min_scene_len]
    edges = {e for s in black for e in s}
    for start, _ in shots[1:]:
        assert (min(abs(start - r) for r in reference) <= 1
                or min(abs(start - e) for e in edges) <= 1), (start, reference, black)
    black_shots = [(a, b) for a, b in shots if any(abs(a - s[0]) <= 1 for s in black)]
    assert len(black_shots) == len(black) >= 3
    starts = [a for a, _ in shots]
    for cut in reference:
        assert (min(abs(cut - s) for s in starts) <= 1
                or any(a <= cut < b for a, b in black_shots)), (cut, shots)


def test_fades_dips_are_cut_once_where_pyscenedetect_cuts_them(shared):
    """fades.mp4: grey ramps through black. Its black stretches are shorter than min_scene_len,
    so each dip is one cut in its middle: PySceneDetect's ThresholdDetector golden. (The ramps
    themselves are cut every 15 frames: a flat grey frame's histogram is a single bin that moves,
    and PySceneDetect's detect-hist cuts them the same way.)"""
    path = shared / CLIPS / "fades.mp4"
    golden = json.loads((shared / CLIPS / "goldens" /
                         "fades.mp4.ThresholdDetector.default.json").read_text())["cuts"]
    cfg = ShotsConfig()
    shots = _split(path, cfg)
    _check_cover(shots, probe(path).frame_count, cfg.min_scene_len)
    starts = {a for a, _ in shots}
    assert set(golden) <= starts
    inner = [s for s in _black_stretches(_means(path), cfg.fade_luma)
             if s[0] > 0 and s[1] < len(starts) * 0 + probe(path).frame_count]
    for start, stop in inner:  # exactly one boundary per dip, in its middle
        inside = [a for a in starts if start - 2 <= a <= stop + 2]
        assert len(inside) == 1 and abs(inside[0] - (start + stop) / 2) <= 1, (inside, start)


@pytest.mark.parametrize(("hard", "black", "expected"), [
    # testvideo.mp4 as the issue measured it: a histogram cut 3 frames before a fade-in's end
    ({30, 180, 395, 691}, [(0, 30), (180, 216), (355, 398)],
     [(0, 30), (30, 180), (180, 216), (216, 355), (355, 398), (398, 691), (691, 720)]),
    # a trailer's first frames: black 1-2 at the start, then content
    (set(), [(0, 2)], [(0, 720)]),
    # a 5-frame flash between two long black stretches joins the later one
    ({100}, [(80, 100), (105, 130)], [(0, 80), (80, 100), (100, 130), (130, 720)]),
])
def test_short_shots_merge_into_a_neighbour(hard, black, expected):
    assert shot_ranges(0, 720, hard, black, 15) == expected


@pytest.fixture(scope="module")
def read_label():
    """Reads the counter's labels ("Frame = 21", "PTS = 2.0s") with rapidocr's recogniser."""
    from rapidocr import RapidOCR

    engine = RapidOCR(params={"Global.use_det": False, "Global.use_cls": False,
                              "Global.log_level": "error"})

    def read(rgb: np.ndarray) -> tuple[int, float]:
        h, w = rgb.shape[:2]
        line = h * 70 // 540
        frame_text = engine(rgb[h * 390 // 540: h * 390 // 540 + line, w * 5 // 8:]).txts[0]
        pts_text = engine(rgb[h * 460 // 540: h * 460 // 540 + line, w * 5 // 8:]).txts[0]
        return (int(re.search(r"\d+", frame_text).group()),
                float(re.search(r"\d+(\.\d+)?", pts_text).group()))

    return read


def _counter_clips(shared: Path, folder: Path) -> dict[str, Path]:
    counter = shared / CLIPS / "counter.mp4"
    return {
        "counter.mp4": counter,
        # first frame pts 1, stream start 0: numbered from 1 before the fix
        "mpeg4_bframes.avi": reencode(counter, folder / "mpeg4_bframes.avi", "mpeg4", 0, 2),
        "offset_0.5s.mkv": reencode(counter, folder / "offset_0.5s.mkv", "libx264", 5, 3),
    }


@pytest.mark.parametrize("name", ["counter.mp4", "mpeg4_bframes.avi", "offset_0.5s.mkv"])
def test_frame_numbers_are_the_numbers_printed_on_the_frames(shared, tmp_path, read_label, name):
    """counter.mp4 prints its frame number (from 1) and PTS on every frame. Ours, from a decode
    and from seeks, are the printed number less one; `time` is the printed PTS."""
    path = _counter_clips(shared, tmp_path)[name]
    info = probe(path)
    numbers = []
    for index, rgb in decode_frames(path, (960, 540)):
        printed, pts = read_label(rgb)
        assert (printed - 1, pts) == (index, round(index / info.fps, 1)), (name, index)
        numbers.append(index)
    assert numbers == list(range(30))
    for target in (7, 21, 29):
        frame, index, _ = seek_frame(path, target, info.fps)
        assert index == target and read_label(to_rgb(frame, (960, 540)))[0] == target + 1


@pytest.mark.parametrize("name", ["counter.mp4", "mpeg4_bframes.avi", "offset_0.5s.mkv"])
def test_counter_cuts_fall_on_the_frames_whose_colour_changes(shared, tmp_path, name):
    """The counter's background changes colour every 10 frames; with min_scene_len 5 the cuts
    are on the first frames of a new colour, exactly, and the first shot starts at frame 0."""
    path = _counter_clips(shared, tmp_path)[name]
    backgrounds = np.array([rgb[:60, :60].reshape(-1, 3).mean(0)
                            for _, rgb in decode_frames(path, (320, 180))])
    changes = np.flatnonzero(np.abs(np.diff(backgrounds, axis=0)).max(1) > 10) + 1
    shots = _split(path, ShotsConfig(min_scene_len=5))
    assert shots[0][0] == 0 and shots[-1][1] == 30 and len(shots) >= 2
    assert {a for a, _ in shots[1:]} <= set(changes.tolist()), (shots, changes)


@pytest.mark.slow
def test_run_on_an_avi_whose_first_frame_has_pts_1(tmp_path):
    """A half-SBS MPEG-4 Part 2 AVI with B-frames (first pts 1): the manifest's shots start at
    frame 0 and end at the stream's frame count; kept frames are stream frames."""
    source = middlebury_sbs(tmp_path / "pan.mp4", frames=24)
    (tmp_path / "v").mkdir()
    reencode(source, tmp_path / "v" / "pan.avi", "mpeg4", 0, 2, size=(640, 360))
    (tmp_path / "r.toml").write_text("[text]\nenabled = false\n[frames]\nstride = 4\n")
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "1", "--recipe", str(tmp_path / "r.toml"))
    assert code == 0, output
    m = manifests(tmp_path / "o")["pan.avi"]
    assert [(s["start_frame"], s["end_frame"]) for s in m["shots"]] == [(0, 24)]
    assert m["shots"][0]["status"] == "accepted", m["shots"][0]["reasons"]
    kept = [f["frame"] for f in m["shots"][0]["frames"]]
    assert kept and kept == list(range(0, 23, 4))[: len(kept)]
