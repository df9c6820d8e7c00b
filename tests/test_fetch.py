"""`wsvdcurate fetch` against a video site of the tests' own on 127.0.0.1 (tests/web_site.py):
a direct MP4, an HLS stream, 404/410/403, a page without a video, a stalling server, one that
drops the connection halfway, clip ranges; then `run` on what was fetched. No test reaches any
other address."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import get_args

import av
import numpy as np
import pytest
from browser import browser_page
from conftest import SERIAL, manifests, run_cli
from fixtures import middlebury_sbs, pan, side_by_side
from web_site import Route, VideoSite, hls_master_routes, hls_routes, moving_clip

from wsvdcurate.fetch import read_list
from wsvdcurate.fetch.download import file_stem
from wsvdcurate.fetch.records import (
    PERMANENT,
    RETRYABLE,
    STATUS_MEANING,
    FetchStatus,
    read_records,
)
from wsvdcurate.fetch.sources import Source, parse_time
from wsvdcurate.sample import Pair, encode, render_views
from wsvdcurate.video import sha256_file

HTML = b"<html><head><title>About us</title></head><body><p>No video here.</p></body></html>"


def noisy_clip(path: Path, seconds: float) -> Path:
    """A 640x360 clip of moving noise (about 1 MB for 12 s: big enough that a clip of it is
    visibly less than the whole), a key frame a second."""
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 255, (360, 1400, 3), dtype=np.uint8)
    with av.open(str(path), "w", format="mp4", options={"movflags": "faststart"}) as out:
        stream = out.add_stream("libx264", rate=24)
        stream.width, stream.height, stream.pix_fmt = 640, 360, "yuv420p"
        stream.options = {"g": "24", "keyint_min": "24", "crf": "30", "preset": "veryfast"}
        for i in range(round(seconds * 24)):
            frame = av.VideoFrame.from_ndarray(texture[:, 2 * i:2 * i + 640].copy(), "rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> VideoSite:
    media = tmp_path_factory.mktemp("site")
    code, output = run_cli("sample", str(media / "stereo.mp4"))
    assert code == 0, output
    short = moving_clip(media / "short.mp4", 2.0).read_bytes()
    routes = {
        "/videos/stereo.mp4": Route((media / "stereo.mp4").read_bytes()),
        "/videos/short.mp4": Route(short),
        "/videos/long.mp4": Route(noisy_clip(media / "long.mp4", 12.0).read_bytes(),
                                  pace_s=0.005),
        "/videos/removed.mp4": Route(b"gone", "text/plain", 410),
        "/videos/private.mp4": Route(b"<html>Forbidden</html>", "text/html", 403),
        "/about.html": Route(HTML, "text/html"),
        "/videos/stall.mp4": Route(short, stall_s=4.0),
        "/videos/drop.mp4": Route(short, drop_after=len(short) // 2),
        "/videos/slow.mp4": Route(noisy_clip(media / "slow.mp4", 4.0).read_bytes()),
        **hls_routes(media / "hls", 6.0),
        **hls_master_routes(media / "multi", 2.0, [180, 360]),
    }
    server = VideoSite(routes).start()
    yield server
    server.stop()


def fetch(*args: str) -> tuple[int, str]:
    return run_cli("fetch", *args, "--retries", "0")


def records(folder: Path) -> dict[str, dict]:
    """The lines of sources.jsonl with a URL, by the URL's path."""
    lines = [json.loads(line) for line in (folder / "sources.jsonl").read_text().splitlines()]
    return {r["url"].split(":", 2)[-1].split("/", 1)[-1]: r for r in lines if r["url"]}


def test_every_source_ends_with_a_status_and_a_rerun_keeps_what_is_done(
        site: VideoSite, tmp_path: Path) -> None:
    listing = tmp_path / "list.txt"
    listing.write_text("\n".join([
        "# released list: one URL a line",
        site.url("/videos/short.mp4"),
        site.url("/hls/playlist.m3u8"),
        site.url("/videos/missing.mp4") + "   # 404",
        site.url("/videos/removed.mp4"),
        site.url("/videos/private.mp4"),
        site.url("/about.html"),
        "file:///etc/passwd",
        "this is not a url",
    ]) + "\n")
    folder = tmp_path / "videos"
    code, output = fetch(str(listing), "--to", str(folder), "--jobs", "2")
    assert code == 0, output  # every failure is one a rerun will not change
    got = records(folder)
    statuses = {path: r["status"] for path, r in got.items()}
    assert statuses == {
        "videos/short.mp4": "ok", "hls/playlist.m3u8": "ok",
        "videos/missing.mp4": "unavailable", "videos/removed.mp4": "unavailable",
        "videos/private.mp4": "forbidden", "about.html": "not_video",
    }
    assert "404" in got["videos/missing.mp4"]["error"]
    assert "410" in got["videos/removed.mp4"]["error"]
    assert "403" in got["videos/private.mp4"]["error"]
    all_lines = read_records(folder / "sources.jsonl")
    refused = [r for r in all_lines if r.status == "refused"]
    invalid = [r for r in all_lines if r.status == "invalid"]
    assert len(refused) == 1 and "file://" in refused[0].error
    assert len(invalid) == 1 and "list.txt line 9" in invalid[0].error

    direct = got["videos/short.mp4"]
    path = folder / direct["file"]
    assert path.parent == folder and path.read_bytes() == site.routes["/videos/short.mp4"].body
    assert direct["sha256"] == sha256_file(path) and direct["bytes"] == path.stat().st_size
    assert direct["format"]["protocol"] == "http" and direct["title"] == "short"
    for key in ("source", "url", "status", "file", "sha256", "bytes", "duration_s", "title",
                "fetched_at"):
        assert key in direct
    hls = got["hls/playlist.m3u8"]
    with av.open(str(folder / hls["file"])) as container:  # a real MP4 of the whole stream
        assert container.format.name.startswith("mov")
        assert sum(1 for _ in container.decode(video=0)) == 6 * 24
    assert [p.name for p in folder.iterdir() if p.is_file()] and not any(
        (folder / ".partial").iterdir())

    asked = len(site.requests)
    code, output = fetch(str(listing), "--to", str(folder))
    assert code == 0, output
    assert len(site.requests) == asked, "a rerun asks for nothing that is done or gone"
    assert output.count("already fetched") == 2

    code, output = fetch(site.url("/videos/removed.mp4"), "--to", str(folder),
                         "--retry-unavailable")
    assert code == 0 and len(site.requests) > asked
    assert records(folder)["videos/removed.mp4"]["attempts"] == 2

    path.write_bytes(b"damaged")  # a finished file that changed is fetched again
    code, output = fetch(site.url("/videos/short.mp4"), "--to", str(folder))
    assert code == 0 and path.read_bytes() == site.routes["/videos/short.mp4"].body


@SERIAL  # timed by the clock
def test_a_stalled_server_times_out_and_a_rerun_may_fix_it(site: VideoSite,
                                                           tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    start = time.monotonic()
    code, output = fetch(site.url("/videos/stall.mp4"), "--to", str(folder), "--timeout", "1")
    assert code == 1, output
    assert time.monotonic() - start < 30
    record = records(folder)["videos/stall.mp4"]
    assert record["status"] == "timeout" and "timed out" in record["error"]
    assert not [p for p in folder.iterdir() if p.is_file() and p.suffix == ".mp4"]


def test_a_dropped_transfer_is_truncated_then_resumed_by_a_rerun(site: VideoSite,
                                                                tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    route = site.routes["/videos/drop.mp4"]
    code, output = fetch(site.url("/videos/drop.mp4"), "--to", str(folder))
    assert code == 1, output
    assert records(folder)["videos/drop.mp4"]["status"] == "truncated"
    partial = list((folder / ".partial").iterdir())
    assert partial and all(p.name.endswith(".part") for p in partial)
    assert not list(folder.glob("*.mp4")), "nothing half-written has a final name"

    route.drop_after = None  # the server is well again
    try:
        code, output = fetch(site.url("/videos/drop.mp4"), "--to", str(folder))
    finally:
        route.drop_after = len(route.body) // 2
    assert code == 0, output
    record = records(folder)["videos/drop.mp4"]
    assert record["status"] == "ok" and record["attempts"] == 2
    assert (folder / record["file"]).read_bytes() == route.body
    resumed = [r for r in site.requests if r.path == "/videos/drop.mp4" and r.range]
    assert resumed and int(resumed[-1].range.split("=")[1].split("-")[0]) > 0


def test_clip_ranges_download_only_their_section(site: VideoSite, tmp_path: Path) -> None:
    listing = tmp_path / "clips.csv"
    listing.write_text("video_id,start_time,end_time\n"
                       f"{site.url('/videos/long.mp4')},00:00:09.000,10.5\n"
                       f"{site.url('/hls/playlist.m3u8')},1.0,3.0\n")
    folder = tmp_path / "videos"
    before = site.bytes_sent("/videos/long.mp4")
    code, output = fetch(str(listing), "--to", str(folder))
    assert code == 0, output
    got = records(folder)
    for path, start, end in (("videos/long.mp4", 9.0, 10.5), ("hls/playlist.m3u8", 1.0, 3.0)):
        record = got[path]
        assert record["status"] == "ok" and record["section"] == "remote"
        assert (record["start"], record["end"]) == (start, end)
        assert start - 1.0 <= record["clip_start_s"] <= start  # the key frame before it
        with av.open(str(folder / record["file"])) as container:
            frames = [f.time for f in container.decode(video=0)]
        assert frames[0] == 0.0
        assert end - record["clip_start_s"] - 0.1 <= len(frames) / 24 <= (
            end - record["clip_start_s"] + 0.1)
    whole = len(site.routes["/videos/long.mp4"].body)
    assert site.bytes_sent("/videos/long.mp4") - before < 0.5 * whole


@pytest.mark.parametrize(("max_height", "chosen"), [(None, 360), ("200", 180), ("100", 180)])
def test_the_format_is_the_tallest_single_file_up_to_max_height(
        site: VideoSite, tmp_path: Path, max_height: str | None, chosen: int) -> None:
    folder = tmp_path / "videos"
    cap = ["--max-height", max_height] if max_height else []
    code, output = fetch(site.url("/multi/master.m3u8"), "--to", str(folder), *cap)
    assert code == 0, output
    record = records(folder)["multi/master.m3u8"]
    assert record["format"]["height"] == chosen and record["format"]["protocol"].startswith(
        "m3u8")
    with av.open(str(folder / record["file"])) as container:
        assert container.streams.video[0].height == chosen
        assert not container.streams.audio


def test_bad_arguments_exit_2_and_say_what_to_pass(tmp_path: Path) -> None:
    video = moving_clip(tmp_path / "clip.mp4", 0.5)
    for argument, said in ((str(video), "not a source list"),
                           ("ftp://example.invalid/v.mp4", "only http(s)"),
                           ("not an id!", "nor a yt-dlp search (ytsearch50:QUERY)")):
        code, output = run_cli("fetch", argument, "--to", str(tmp_path / "v"))
        assert code == 2 and said in output, output
    assert not (tmp_path / "v").exists()


def test_every_status_is_documented_and_either_permanent_or_retryable() -> None:
    statuses = set(get_args(FetchStatus))
    assert statuses == PERMANENT | RETRYABLE and not PERMANENT & RETRYABLE
    assert set(STATUS_MEANING) == statuses
    documented = (Path(__file__).parents[1] / "docs" / "fetch.md").read_text()
    assert all(f"| `{status}` |" in documented for status in statuses)


def test_lists_of_released_datasets_are_read() -> None:
    assert parse_time("00:01:15.500") == 75.5 and parse_time("75") == 75.0
    assert parse_time("01:15") == 75.0 and parse_time("") is None


@pytest.mark.parametrize(("name", "text"), [
    ("vdw.csv", "id,start,end\ndQw4w9WgXcQ,12.5,00:00:20\n#comment,,\nbad id,1,2\n"),
    ("stereo4d.jsonl", '{"video_id": "dQw4w9WgXcQ", "start_time": 12.5, "end_time": 20}\n'
                       '{"url": "gopher://x"}\nnot json\n'),
    ("wsvd.txt", "dQw4w9WgXcQ 12.5 20  # a clip\nhttps://v.example/a.mp4#t=3\n"),
])
def test_list_formats(tmp_path: Path, name: str, text: str) -> None:
    (tmp_path / name).write_text(text)
    sources = read_list(tmp_path / name)
    first = sources[0]
    assert first.url == "https://www.youtube.com/watch?v=dQw4w9WgXcQ"
    assert (first.start, first.end, first.problem) == (12.5, 20.0, None)
    if name == "wsvd.txt":
        assert sources[1].url == "https://v.example/a.mp4#t=3"
    else:
        problems = [s.problem[0] for s in sources[1:]]
        assert problems == (["invalid"] if name == "vdw.csv" else ["refused", "invalid"])
        assert all(f"{name} line" in s.problem[1] for s in sources[1:])


def test_file_names_come_from_the_id_and_stay_inside_the_folder() -> None:
    source = Source("x", "http://127.0.0.1/a/../../b", 1.5, 3.0)
    stem = file_stem({"id": "../../etc/passwd", "extractor_key": "Generic",
                      "title": "/root/.ssh/id_rsa"}, source)
    assert "/" not in stem and not stem.startswith(".") and "ssh" not in stem
    assert stem.startswith("generic_etc_passwd_") and stem.endswith("_1.5-3")
    assert file_stem({"id": "dQw4w9WgXcQ", "extractor_key": "Youtube"},
                     Source("dQw4w9WgXcQ", "u")) == "youtube_dQw4w9WgXcQ"


@SERIAL
def test_ctrl_c_leaves_a_state_that_a_rerun_completes(site: VideoSite, tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    command = [sys.executable, "-m", "wsvdcurate.cli", "fetch", site.url("/videos/slow.mp4"),
               "--to", str(folder), "--rate", "40K"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    deadline = time.monotonic() + 60
    while not list((folder / ".partial").glob("*.part")) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=30)
    assert process.returncode == 130, output
    assert "run the same command again" in output
    assert not list(folder.glob("*.mp4"))
    part = next((folder / ".partial").glob("*.part"))
    assert 0 < part.stat().st_size < len(site.routes["/videos/slow.mp4"].body)

    done = subprocess.run(command[:-2], capture_output=True, text=True, timeout=120,
                          env={**os.environ})
    assert done.returncode == 0, done.stdout + done.stderr
    record = records(folder)["videos/slow.mp4"]
    assert (folder / record["file"]).read_bytes() == site.routes["/videos/slow.mp4"].body
    resumed = [r for r in site.requests if r.path == "/videos/slow.mp4" and r.range]
    assert resumed and int(resumed[-1].range.split("=")[1].split("-")[0]) > 0


@pytest.mark.slow
def test_run_on_a_list_fetches_then_names_each_source(site: VideoSite, tmp_path: Path) -> None:
    listing = tmp_path / "list.txt"
    listing.write_text(site.url("/videos/stereo.mp4") + "\n")
    out = tmp_path / "out"
    code, output = run_cli("run", str(listing), "--out", str(out), "--workers", "1")
    assert code == 0, output
    (manifest,) = manifests(out).values()
    assert manifest["status"] == "ok"
    assert any(s["status"] == "accepted" for s in manifest["shots"])
    source = manifest["video"]["source"]
    assert source["url"] == site.url("/videos/stereo.mp4") and source["title"] == "stereo"
    assert source["site_says_stereo"] is True  # its title is a stereo word; the run agrees
    assert Path(manifest["video"]["path"]).parent == out / "videos"

    code, shown = run_cli("inspect", str(out), "--video", manifest["video"]["id"])
    assert code == 0 and f"source: {site.url('/videos/stereo.mp4')}" in shown
    code, output = run_cli("review", str(out))
    assert code == 0, output
    # The fetch folder is a folder of videos like any other: its partial files are not taken.
    (out / "videos" / ".partial" / "half.mp4.part").write_bytes(b"\0" * 100)
    code, output = run_cli("run", str(out / "videos"), "--out", str(tmp_path / "again"),
                           "--workers", "1")
    assert code == 0, output
    (again,) = manifests(tmp_path / "again").values()
    assert again["video"]["source"] == source

    with browser_page() as (page, problems):
        page.goto((out / "review" / "index.html").as_uri())
        link = page.locator("section.video .source a")
        assert link.get_attribute("href") == site.url("/videos/stereo.mp4")
        assert '"stereo"' in page.locator("section.video .source").text_content()
        assert problems == []


CLIP_FPS, CLIP_GOP = 12, 36  # a key frame every 3 s: a clip asked from 5 s starts at 3 s


def two_shots(path: Path) -> Path:
    """Half SBS, 11 s at 12 frames/s, cut at 7 s: 7 s of the panned Middlebury pair, then 4 s of
    a pan over a photograph with the same view in both halves (zero baseline)."""
    from skimage.data import astronaut

    pair = Pair.middlebury()
    frames = [side_by_side(v.left, v.right) for v in render_views(pair, frames=7 * CLIP_FPS)]
    frames += [side_by_side(f, f) for f in pan(astronaut(), 4 * CLIP_FPS)]
    return encode(path, frames, CLIP_FPS, gop=CLIP_GOP)


@pytest.mark.slow
@pytest.mark.parametrize("ranges", [True, False], ids=["range_server", "plain_server"])
def test_run_on_a_clip_uses_only_the_frames_of_its_range(site: VideoSite, tmp_path: Path,
                                                          ranges: bool) -> None:
    """A list asks for 5-9 s of a video whose key frames are seconds apart: the clip fetched
    starts at the key frame before 5 s (cut remotely, or downloaded whole and cut here where
    the server ignores range requests), and the run's shots, checks and kept frames keep to
    5-9 s."""
    route = f"/clips/{'ranged' if ranges else 'plain'}.mp4"
    site.routes[route] = Route(two_shots(tmp_path / "two.mp4").read_bytes(), ranges=ranges)
    listing = tmp_path / "list.csv"
    listing.write_text(f"url,start,end\n{site.url(route)},5,9\n")
    out = tmp_path / "out"
    code, output = run_cli("run", str(listing), "--out", str(out), "--workers", "1")
    assert code == 0, output
    (manifest,) = manifests(out).values()
    source = manifest["video"]["source"]
    # From a key frame a second or more before 5 s.
    assert (source["start"], source["end"]) == (5.0, 9.0) and source["clip_start_s"] <= 4.0
    fps = manifest["video"]["fps"]
    assert fps == CLIP_FPS
    assert manifest["video"]["frame_count"] >= (9.0 - source["clip_start_s"]) * fps

    def source_time(frame: int) -> float:
        return source["clip_start_s"] + frame / fps

    shots = manifest["shots"]
    assert [(source_time(s["start_frame"]), source_time(s["end_frame"])) for s in shots] == [
        (5.0, 7.0), (7.0, 9.0)]  # the cut at 7 s
    assert [s["status"] for s in shots] == ["accepted", "rejected"]
    assert [r["code"] for r in shots[1]["reasons"]] == ["disparity_range"]
    kept = shots[0]["frames"]
    assert kept
    assert all(5.0 <= source["clip_start_s"] + f["time"] < 9.0 for f in kept)
    assert all(f["time"] == round(f["frame"] / fps, 6) for f in kept)  # the file's own


def test_a_clip_uses_the_frames_whose_source_time_is_in_its_range() -> None:
    """Frame n's source time is clip_start_s + n / fps; a clip keeps [start, end) of it, to the
    frame, whatever the float rounding of a key frame's time (149 / 30 s here)."""
    from wsvdcurate.manifest import SourceInfo
    from wsvdcurate.run.jobs import clip_frames

    def frames(start, end, clip_start_s, count=300):
        source = SourceInfo(url="u", start=start, end=end, clip_start_s=clip_start_s)
        return clip_frames(source, 30.0, count)

    assert frames(5.0, 9.0, 149 / 30) == range(1, 121)  # 5 s is frame 1; 9 s, frame 121, is out
    assert frames(5.0, None, 3.0) == range(60, 300)
    assert frames(None, 2.0, None) == range(0, 60)
    assert frames(5.0, 20.0, 5.0, count=150) is None  # the file is the clip: every frame
    assert frames(None, None, None) is None and clip_frames(None, 30.0, 300) is None
    assert frames(20.0, 25.0, 3.0, count=150) == range(150, 150)  # none: `no_frames`


def test_run_fetches_searches_and_ids_and_reads_what_exists_here(tmp_path: Path, monkeypatch,
                                                                 site: VideoSite) -> None:
    """`run` hands a yt-dlp search, a YouTube id and a URL to the fetch step (checked without
    asking any site: the fetch is replaced), and reads a folder of its own whose name looks
    like an id as the folder it is."""
    import wsvdcurate.cli.acquire as acquire
    from wsvdcurate.fetch import FetchSummary

    asked: list[list[str]] = []
    monkeypatch.setattr(acquire, "_fetch", lambda sources, *_: asked.append(sources)
                        or FetchSummary())
    local = tmp_path / "abcdefghijk"  # 11 letters: an id's shape
    middlebury_sbs(local / "pan.mp4", frames=4)
    code, output = run_cli("run", "ytsearch3:vr180 3d", "dQw4w9WgXcQ",
                           site.url("/videos/stereo.mp4"), str(local), "--out",
                           str(tmp_path / "out"), "--workers", "1", "--log-level", "warning")
    assert asked == [["ytsearch3:vr180 3d", "dQw4w9WgXcQ", site.url("/videos/stereo.mp4")]]
    assert code == 0 and "does not exist" not in output, output
    (manifest,) = manifests(tmp_path / "out").values()
    assert Path(manifest["video"]["path"]) == local / "pan.mp4"
