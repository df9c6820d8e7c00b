"""Stereo that is not packed into one frame: MV-HEVC (Apple spatial video: both eyes in one coded
stream), H.264 MVC (3D Blu-ray: only its base view decodes here), and raw elementary streams
(no container, no timestamps)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import av
import numpy as np
import OpenImageIO as oiio
import pytest
from conftest import manifests, run_cli

from wsvdcurate import video
from wsvdcurate.video import iter_frames, probe, to_rgb


@pytest.fixture(scope="module")
def mvhevc(shared: Path) -> Path:
    """Apple VideoToolbox's MV-HEVC, 160x120 a view, 10 access units; the right view is the
    left's gradient moved about 6 px left (d = x_left - x_right = +6), in other colours."""
    return shared / "mvhevc" / "mp4ff_stereo_spatial.mp4"


def relaxed(tmp_path: Path) -> Path:
    """A recipe that keeps the shot's frames: the synthetic pair is a gradient with one edge,
    which the left-right check (70 %) and the static-frame check rightly find too weak, and
    whose right view is the left's moved 6 px, which the origin judgement rightly finds a
    copy (`converted`, score 1.0)."""
    recipe = tmp_path / "relaxed.toml"
    recipe.write_text("[stereo_checks]\nmin_lr_fraction = 0.3\n"
                      "[frames]\nstatic_max_flow_px = 0.0\n[origin]\nenabled = false\n")
    return recipe


def test_both_eyes_of_mv_hevc_decode_into_one_side_by_side_frame(mvhevc: Path) -> None:
    p = probe(mvhevc)
    assert (p.width, p.height, p.frame_count) == (320, 120, 10)  # a frame: both eyes
    frames = [(index, to_rgb(frame, (320, 120))) for index, frame in iter_frames(mvhevc)]
    assert [index for index, _ in frames] == list(range(10))
    left, right = frames[5][1][:, :160].mean(2), frames[5][1][:, 160:].mean(2)
    gl, gr = np.gradient(left, axis=1)[:, 20:140], np.gradient(right, axis=1)
    corr = {d: float((gl * gr[:, 20 - d:140 - d]).sum()) for d in range(-10, 11)}
    assert max(corr, key=corr.get) in (5, 6, 7)  # the right eye's edge, 6 px left of the left's
    # Seeking lands on the same frames as decoding from the start.
    seeked = next(iter_frames(mvhevc, start_frame=7))
    assert seeked[0] == 7
    assert np.array_equal(to_rgb(seeked[1], (320, 120)), frames[7][1])


@pytest.mark.slow
def test_mv_hevc_is_stereo_with_its_rig_in_the_manifest_and_exrs(
        mvhevc: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, output = run_cli("run", str(mvhevc), "--out", str(out), "--workers", "1",
                           "--recipe", str(relaxed(tmp_path)), "--chunk-frames", "4")
    assert code == 0, output
    (m,) = manifests(out).values()
    fmt = m["format"]
    assert (fmt["label"], fmt["source"]) == ("multiview", "container")
    assert fmt["container"]["baseline_mm"] == pytest.approx(19.24)
    assert fmt["container"]["hfov_deg"] == pytest.approx(63.4)
    assert fmt["eye_order"]["source"] == "container" and not fmt["layout"]["right_first"]
    assert fmt["eye_order"]["score"] > 0.3 and fmt["eye_order"]["warning"] is None
    assert m["disparity_scale"]["working_width"] == 160
    (shot,) = m["shots"]
    assert shot["status"] == "accepted" and len(shot["frames"]) >= 9
    kept = {f["frame"]: f for f in shot["frames"]}[5]
    exr = oiio.ImageBuf(str(out / kept["disparity"]))
    spec = exr.spec()
    focal = spec.getattribute("wsvd:focal_px")
    assert focal == pytest.approx(80 / math.tan(math.radians(63.4 / 2)), rel=1e-4)
    assert spec.getattribute("wsvd:baseline_mm") == pytest.approx(19.24)
    pixels = exr.get_pixels(oiio.FLOAT)
    names = list(spec.channelnames)
    disparity, valid = pixels[..., names.index("disparity")], pixels[..., names.index("valid")]
    # Along the one edge (where the gradient view has texture) the disparity is the shift.
    strong = _edge_mask(out / kept["image"]) & (valid > 0)
    assert strong.sum() > 100
    assert np.median(disparity[strong]) == pytest.approx(6.0, abs=1.0)

    code, shown = run_cli("inspect", str(out), "--video", m["video"]["id"])
    assert code == 0 and "format: multiview" in shown and "baseline 19.24 mm" in shown
    code, output = run_cli("review", str(out))
    assert code == 0, output
    thumbs = out / "review" / "thumbs" / m["video"]["id"]
    assert {"shot_0000.left.jpg", "shot_0000.disparity.jpg"} <= {p.name for p in thumbs.iterdir()}
    # The page's row of the video (id, path, status, format, ...), which its filters read
    assert f'"{m["video"]["path"]}","ok","multiview"' in (out / "review" / "index.html").read_text()


def _edge_mask(image: Path) -> np.ndarray:
    left = oiio.ImageBuf(str(image)).get_pixels(oiio.FLOAT).mean(2)
    return np.abs(np.gradient(left, axis=1)) > 0.05


@pytest.mark.slow
def test_the_eye_the_side_data_names_decides_and_the_content_checks_it(
        mvhevc: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The side data read the other way (the base view named the right eye), as in files whose
    base view is the right eye: the manifest follows it, and the content vote warns."""
    read = video._eye_view

    def other_way(frame: av.VideoFrame) -> video.EyeView | None:
        view = read(frame)
        return None if view is None else video.EyeView(3 - view.eye, view.baseline_um,
                                                       view.hfov_deg)

    monkeypatch.setattr(video, "_eye_view", other_way)
    quiet = tmp_path / "container_only.toml"
    quiet.write_text("[stereo_format]\neye_order_min_votes = 1000000\n")
    out = tmp_path / "declared"
    code, output = run_cli("run", str(mvhevc), "--out", str(out), "--workers", "1",
                           "--recipe", str(quiet))
    assert code == 0, output
    (m,) = manifests(out).values()
    assert m["format"]["container"]["right_first"] and m["format"]["layout"]["right_first"]
    assert m["format"]["eye_order"]["source"] == "container"

    out = tmp_path / "checked"
    code, output = run_cli("run", str(mvhevc), "--out", str(out), "--workers", "1")
    assert code == 0, output
    (m,) = manifests(out).values()
    order = m["format"]["eye_order"]
    assert m["format"]["container"]["right_first"]  # what the file says ...
    assert order["warning"] and "content" in order["warning"]  # ... and that the content differs
    assert order["score"] > 0.3  # the base view is the left eye by its occlusions


@pytest.mark.slow
def test_h264_mvc_is_named_not_misjudged(shared: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, output = run_cli("run", str(shared / "mvc" / "MVCSPS-1.264"), "--out", str(out),
                           "--workers", "1")
    assert code == 0, output
    (m,) = manifests(out).values()
    assert m["status"] == "rejected" and m["format"]["container"]["packing"] == "h264_mvc"
    (reason,) = m["reasons"]
    assert reason["code"] == "unsupported_format"
    assert "H.264 MVC" in reason["message"] and "base view" in reason["message"]
    assert "convert it to MV-HEVC or side-by-side" in reason["message"]
    # A raw stream: 9 coded frames found without timestamps, the rate assumed and said so.
    assert m["video"]["frame_count"] == 9 and m["video"]["fps"] == 25.0
    assert "no frame rate" in m["video"]["warnings"][0]


@pytest.mark.slow
def test_a_raw_elementary_stream_gives_what_its_mp4_gives(tmp_path: Path) -> None:
    """The embedded sample (real Middlebury content, H.264 in MP4) and its own stream copied out
    without a container: the same verdicts, frames and disparities."""
    code, output = run_cli("sample", str(tmp_path / "mp4" / "clip.mp4"))
    assert code == 0, output
    raw = tmp_path / "raw" / "clip.264"
    raw.parent.mkdir()
    with av.open(str(tmp_path / "mp4" / "clip.mp4")) as src, av.open(str(raw), "w",
                                                                       format="h264") as dst:
        stream = dst.add_stream_from_template(src.streams.video[0])
        for packet in src.demux(src.streams.video[0]):
            if packet.dts is not None:
                packet.stream = stream
                dst.mux(packet)
    p = probe(raw)
    assert (p.frame_count, p.fps, p.warnings) == (probe(tmp_path / "mp4" / "clip.mp4").frame_count,
                                                  24.0, ())
    out = tmp_path / "out"
    code, output = run_cli("run", str(tmp_path / "mp4"), str(tmp_path / "raw"), "--out", str(out),
                           "--workers", "1", "--chunk-frames", "8")
    assert code == 0, output
    got = manifests(out)
    a, b = got["clip.mp4"], got["clip.264"]

    def shots(m: dict) -> list:
        return [(s["status"], [r["code"] for r in s["reasons"]], s["start_frame"],
                 s["end_frame"], [(f["frame"], f["time"]) for f in s["frames"]])
                for s in m["shots"]]

    assert shots(a) == shots(b) and any(s["status"] == "accepted" for s in a["shots"])
    for fa, fb in zip(a["shots"][0]["frames"], b["shots"][0]["frames"], strict=True):
        da = oiio.ImageBuf(str(out / fa["disparity"])).get_pixels(oiio.FLOAT)
        db = oiio.ImageBuf(str(out / fb["disparity"])).get_pixels(oiio.FLOAT)
        assert np.array_equal(da, db)
    assert json.dumps(a["format"]["layout"]) == json.dumps(b["format"]["layout"])
