"""`wsvdcurate fetch` on lists of videos (a page of several, a search) with `--screen`, the site's
stereo evidence, a bot check, a server without range requests, two fetches into one folder and
the progress lines, against the tests' own site on 127.0.0.1 (tests/web_site.py) and yt-dlp
extractors whose info dicts are fixtures (a YouTube-like format list). No test reaches any other
address.

The stereo clip is a real VR180 side-by-side one (Stereo4D's, 960x540, 678,443 bytes); the mono
one a real slide talk (video2dataset's, 1080p, 122.7 s, 4,090,211 bytes), whose screen reads
a few seconds from its middle; the one-eye file a small clip of moving bars."""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import pytest
from conftest import run_cli
from web_site import Route, VideoSite, hls_routes, moving_clip, tube_extractors, tube_format

from wsvdcurate.fetch import FetchOptions, Pace, SourceLookup, fetch, read_list
from wsvdcurate.fetch.evidence import choose_format, says_stereo, site_evidence
from wsvdcurate.fetch.progress import FetchProgress
from wsvdcurate.fetch.sources import source_from_text
from wsvdcurate.recipe import StereoFormatConfig
from wsvdcurate.video import sha256_file

VR180 = "stereo4d_website/input_equirect_compressed.mp4"
TALK = "video2dataset/test_video.mp4"


@pytest.fixture(scope="module")
def site(shared: Path, tmp_path_factory: pytest.TempPathFactory) -> VideoSite:
    media = tmp_path_factory.mktemp("screen-site")
    bars = moving_clip(media / "bars.mp4", 3.0).read_bytes()  # mono, 320x180
    routes = {
        "/v/vr180.mp4": Route((shared / VR180).read_bytes()),
        "/v/talk.mp4": Route((shared / TALK).read_bytes()),
        "/v/bars.mp4": Route(bars),
        "/v/one-eye.mp4": Route(bars),
        "/v/after.mp4": Route(bars),
        "/plain/vr180.mp4": Route((shared / VR180).read_bytes(), ranges=False),
        "/plain/bars.mp4": Route(bars, ranges=False),
        **hls_routes(media / "hls", 12.0),  # mono bars, segments of about 2 s
    }
    routes["/3d.html"] = _page(["/v/vr180.mp4", "/v/talk.mp4"])
    server = VideoSite(routes).start()
    yield server
    server.stop()


def _page(videos: list[str]) -> Route:
    tags = "".join(f'<video src="{v}"></video>' for v in videos)
    return Route(f"<html><head><title>Stereo clips</title></head><body>{tags}</body></html>"
                 .encode(), "text/html")


def records(folder: Path) -> dict[str, dict]:
    """sources.jsonl by the URL's path."""
    lines = [json.loads(line) for line in (folder / "sources.jsonl").read_text().splitlines()]
    return {r["url"].split("/", 3)[-1]: r for r in lines}


def test_a_page_of_videos_is_expanded_and_screened_on_a_few_seconds(
        site: VideoSite, tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    recipe = tmp_path / "quick.toml"  # the screen judges with the recipe: 4 samples, not 8
    recipe.write_text("[stereo_format]\nsample_frames = 4\n")
    code, output = run_cli("fetch", site.url("/3d.html"), "--to", str(folder), "--screen",
                           "--recipe", str(recipe), "--retries", "0")
    assert code == 0, output
    got = records(folder)
    assert set(got) == {"v/vr180.mp4", "v/talk.mp4"}
    for path, position in (("v/vr180.mp4", 1), ("v/talk.mp4", 2)):
        assert got[path]["from"] == site.url("/3d.html")
        assert got[path]["position"] == position

    stereo, mono = got["v/vr180.mp4"], got["v/talk.mp4"]
    assert stereo["status"] == "ok" and stereo["screen"]["label"] == "sbs"
    assert stereo["screen"]["frames_sampled"] == 4
    assert stereo["screen"]["scores"]["sbs"] >= 0.06  # the recipe's min_stereo_score
    # The screen read all of this short clip: it is kept, not transferred twice.
    assert site.bytes_sent("/v/vr180.mp4") == len(site.routes["/v/vr180.mp4"].body)
    assert (folder / stereo["file"]).read_bytes() == site.routes["/v/vr180.mp4"].body

    size = len(site.routes["/v/talk.mp4"].body)
    assert mono["status"] == "not_stereo" and "file" not in mono
    screen = mono["screen"]
    assert screen["label"] == "mono" and screen["method"] == "range"
    assert screen["scores"]["sbs"] < 0.06 and set(screen["scores"]) >= {"sbs", "top_bottom"}
    assert screen["file_bytes"] == size and 50 < screen["start_s"] < 70  # its middle
    assert screen["bytes_read"] == site.bytes_sent("/v/talk.mp4") < 0.2 * size
    # The page's title says "Stereo": the site says so, and the message says what to do.
    assert mono["site_says_stereo"] is True and "try another" in mono["error"]

    asked = len(site.requests)
    code, output = run_cli("fetch", site.url("/3d.html"), "--to", str(folder), "--screen",
                           "--recipe", str(recipe))
    assert code == 0, output
    assert [r.path for r in site.requests[asked:]] == ["/3d.html"], "only the page again"

    site.routes["/3d.html"] = _page(["/v/vr180.mp4", "/v/talk.mp4", "/v/bars.mp4"])
    try:
        asked = len(site.requests)
        code, output = run_cli("fetch", site.url("/3d.html"), "--to", str(folder), "--screen",
                               "--recipe", str(recipe))
        assert code == 0, output
        assert {r.path for r in site.requests[asked:]} == {"/3d.html", "/v/bars.mp4"}
        assert records(folder)["v/bars.mp4"]["position"] == 3

        capped = tmp_path / "capped"
        code, output = run_cli("fetch", site.url("/3d.html"), "--to", str(capped),
                               "--max-per-source", "1")
        assert code == 0, output
        assert set(records(capped)) == {"v/vr180.mp4"}
    finally:
        site.routes["/3d.html"] = _page(["/v/vr180.mp4", "/v/talk.mp4"])


def tube_videos(site: VideoSite) -> dict[str, dict | str]:
    """A search's results, as YouTube gives them: a VR180 video whose stereo format is marked
    `720s, mesh` beside a taller one-eye `1080p`; a 3D video offered one eye only; a bot check;
    one more that is never asked for once the bot check came."""
    return {
        "vr180street": {"title": "Hong Kong street walk", "tags": ["VR180", "travel"],
                        "description": "Shot on a VR180 camera.", "formats": [
                            tube_format("137", "/v/one-eye.mp4", site, 1080, "1080p"),
                            tube_format("398", "/v/vr180.mp4", site, 720, "720s, mesh"),
                            tube_format("401", "/v/none.mp4", site, 2160, "2160s, mesh")]},
        "oneeye3d": {"title": "Concert in 3D SBS", "formats": [
            tube_format("137", "/v/one-eye.mp4", site, 1080, "1080p")]},
        "blocked": "bot_check",
        "after": {"title": "Later video", "formats": [
            tube_format("137", "/v/after.mp4", site, 1080, "1080p")]},
        "beyondcap": {"title": "Not reached", "formats": []},
    }


def test_a_search_with_site_evidence_a_bot_check_and_one_eye_formats(
        site: VideoSite, tmp_path: Path) -> None:
    tube, search = tube_extractors(site, tube_videos(site))
    cookies = tmp_path / "cookies.txt"
    cookies.write_text("# Netscape HTTP Cookie File\n")
    options = FetchOptions(screen=True, extractors=(tube, search), max_per_source=4,
                           cookies=cookies, sleep_s=0.01, retries=0,
                           stereo_format=StereoFormatConfig(sample_frames=4))
    folder = tmp_path / "videos"
    before = len(site.requests)
    summary = fetch([source_from_text("tubesearch10:vr180 3d")], folder, options, jobs=1)
    got = {r.id or r.url.rsplit("=", 1)[-1]: r for r in summary.records}
    assert list(got) == ["vr180street", "oneeye3d", "blocked", "after"]  # capped at 4
    assert [r.position for r in summary.records] == [1, 2, 3, 4]
    assert all(r.from_ == "tubesearch10:vr180 3d" for r in summary.records)

    street = got["vr180street"]
    # Both eyes, up to --max-height, over a taller one-eye format.
    assert street.status == "ok" and street.format.format_id == "398"
    assert street.screen.label == "sbs" and street.site_says_stereo
    assert {"tag: VR180", "description: VR180", "format 398: 720s", "format 398: mesh",
            "format 401: 2160s"} <= set(street.site_evidence)
    one_eye = got["oneeye3d"]
    assert one_eye.status == "not_stereo" and one_eye.site_says_stereo
    assert "title: 3D" in one_eye.site_evidence and "try another" in one_eye.error
    blocked = got["blocked"]
    assert blocked.status == "blocked" and "not a bot" in blocked.error
    assert "--cookies" in blocked.error and "--max-per-hour" in blocked.error
    after = got["after"]
    assert after.status == "blocked" and after.error.startswith("not asked")
    asked = {r.path for r in site.requests[before:]}
    assert "/v/after.mp4" not in asked and "/v/none.mp4" not in asked
    assert summary.retryable == [blocked, after]
    assert tube.seen and all(p["cookiefile"] == str(cookies) and p["sleep_interval"] == 0.01
                             for p in tube.seen)

    # Without --screen, the one-eye file is fetched; the run's manifest then names the site's
    # claim beside its own mono verdict (SourceLookup: how the run reads sources.jsonl).
    plain = FetchOptions(extractors=(tube, search), retries=0)
    folder = tmp_path / "unscreened"
    (record,) = fetch([source_from_text(site.url("/watch?v=oneeye3d"))], folder, plain).records
    assert record.status == "ok" and record.site_says_stereo
    path = folder / record.file
    source = SourceLookup().of(path, sha256_file(path))
    assert source is not None and source.site_says_stereo is True


def test_http_429_blocks_the_site_for_the_rest_of_the_run(site: VideoSite, tmp_path: Path
                                                          ) -> None:
    site.routes["/busy.mp4"] = Route(b"Too Many Requests", "text/plain", 429)
    before = len(site.requests)
    code, output = run_cli("fetch", site.url("/busy.mp4"), site.url("/v/after.mp4"),
                           "--to", str(tmp_path / "v"), "--jobs", "1", "--retries", "0")
    assert code == 1, output  # a rerun may fix it
    got = records(tmp_path / "v")
    assert got["busy.mp4"]["status"] == "blocked" and "429" in got["busy.mp4"]["error"]
    assert "--cookies" in got["busy.mp4"]["error"]
    assert got["v/after.mp4"]["status"] == "blocked"
    assert got["v/after.mp4"]["error"].startswith("not asked: 127.0.0.1")
    assert "/v/after.mp4" not in {r.path for r in site.requests[before:]}


def test_a_server_without_range_requests_gets_the_read_from_the_start_path(
        site: VideoSite, tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    code, output = run_cli("fetch", site.url("/plain/vr180.mp4"), site.url("/plain/bars.mp4"),
                           "--to", str(folder), "--screen", "--retries", "0")
    assert code == 0, output
    got = records(folder)
    mono, stereo = got["plain/bars.mp4"], got["plain/vr180.mp4"]
    # An MP4 with its index first: its first seconds, read as a stream.
    assert mono["status"] == "not_stereo" and mono["screen"]["method"] == "from_start"
    assert mono["screen"]["start_s"] == 0 and mono["screen"]["label"] == "mono"
    # One with its index at the end cannot be read from its start: judged once fetched.
    assert stereo["status"] == "ok" and stereo["screen"]["method"] == "whole_file"
    assert stereo["screen"]["label"] == "sbs" and (folder / stereo["file"]).exists()

    # A clip range from such a server: downloaded whole and cut here, and the record says so.
    listing = tmp_path / "clips.txt"
    listing.write_text(f"{site.url('/plain/bars.mp4')} 1 2\n")
    code, output = run_cli("fetch", str(listing), "--to", str(folder), "--retries", "0")
    assert code == 0, output
    clip = records(folder)["plain/bars.mp4"]
    assert clip["status"] == "ok" and clip["section"] == "local", clip
    assert clip["clip_start_s"] <= 1.0


def test_an_hls_stream_and_a_clip_are_screened_where_they_are_wanted(
        site: VideoSite, tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    listing = tmp_path / "list.txt"
    listing.write_text(f"{site.url('/hls/playlist.m3u8')}\n{site.url('/v/bars.mp4')} 1.5 2.5\n")
    recipe = tmp_path / "quick.toml"
    recipe.write_text("[stereo_format]\nsample_frames = 2\n")
    code, output = run_cli("fetch", str(listing), "--to", str(folder), "--screen",
                           "--screen-seconds", "1", "--recipe", str(recipe), "--retries", "0")
    assert code == 0, output
    got = records(folder)
    hls = got["hls/playlist.m3u8"]["screen"]
    assert got["hls/playlist.m3u8"]["status"] == "not_stereo"
    assert hls["method"] == "hls_segments" and 3 < hls["start_s"] < 6  # the middle segments
    segments = sum(len(r.body) for path, r in site.routes.items()
                   if path.startswith("/hls/") and path.endswith(".ts"))
    assert hls["bytes_read"] < 0.5 * segments
    clip = got["v/bars.mp4"]["screen"]  # a clip is screened on its own middle
    assert clip["start_s"] >= 1.5 and clip["start_s"] + clip["seconds"] <= 2.6


def test_two_fetches_into_one_folder_keep_every_record(site: VideoSite, tmp_path: Path) -> None:
    """Two fetches at once (two threads: each its own records, as two processes have; the lock
    is a flock, which two opens of the file contend for in one process as in two)."""
    for name in ("a", "b"):
        for i in range(4):
            site.routes[f"/{name}/{i}.mp4"] = Route(site.routes["/v/bars.mp4"].body,
                                                    pace_s=0.05)
    folder = tmp_path / "videos"
    summaries = {}

    def one(name: str) -> None:
        sources = [source_from_text(site.url(f"/{name}/{i}.mp4")) for i in range(4)]
        summaries[name] = fetch(sources, folder, FetchOptions(retries=0), jobs=2)

    threads = [threading.Thread(target=one, args=(name,)) for name in ("a", "b")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert all(s.counts == {"ok": 4} for s in summaries.values()), summaries
    got = records(folder)
    assert sorted(got) == sorted(f"{n}/{i}.mp4" for n in "ab" for i in range(4))
    assert all((folder / r["file"]).exists() for r in got.values())


def test_progress_shows_a_line_every_few_seconds_in_a_log(site: VideoSite, tmp_path: Path
                                                          ) -> None:
    site.routes["/slow/vr180.mp4"] = Route(site.routes["/v/vr180.mp4"].body)
    lines: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: lines.append(record.getMessage())  # type: ignore[method-assign]
    log = logging.getLogger("wsvdcurate")
    log.addHandler(handler)
    level = log.level
    log.setLevel(logging.INFO)
    try:
        with FetchProgress(1, live=False, log_every_s=0.2) as progress:
            options = FetchOptions(retries=0, on_bytes=progress.bytes, rate_bytes_s=600_000)
            summary = fetch([source_from_text(site.url("/slow/vr180.mp4"))], tmp_path / "v",
                            options, on_record=progress.ended)
            time.sleep(0.3)
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
    assert summary.records[0].status == "ok"
    assert any("downloading" in line and "MB" in line for line in lines), lines
    assert lines[-1].startswith("fetch: 1 of 1 sources done (1 ok, 0 failed, 0 screened out)")


def test_max_per_hour_spaces_the_sources_evenly() -> None:
    pace, stop = Pace(7200), threading.Event()  # one every 0.5 s
    started = time.monotonic()
    for _ in range(3):
        pace.wait(stop)
    assert 0.95 <= time.monotonic() - started < 2.0


def test_searches_are_sources_and_bad_cookie_browsers_are_refused(tmp_path: Path) -> None:
    (tmp_path / "candidates.txt").write_text("ytsearch50:vr180 3d  # fifty results\n"
                                             "ytsearchdate20:sbs 3d\n")
    first, second = read_list(tmp_path / "candidates.txt")
    assert (first.url, first.problem, first.site) == ("ytsearch50:vr180 3d", None, "youtube.com")
    assert second.url == "ytsearchdate20:sbs 3d" and second.is_search
    code, output = run_cli("fetch", "ytsearch5:x", "--to", str(tmp_path / "v"),
                           "--cookies-from-browser", "netscape")
    assert code == 2 and "BROWSER one of" in output
    assert not (tmp_path / "v").exists()


@pytest.mark.parametrize(("notes", "chosen"), [
    ([("137", 1080, "1080p"), ("398", 720, "720s, mesh")], "398"),      # stereo first
    ([("137", 1080, "1080p"), ("401", 2160, "2160s60, mesh")], "401"),  # even above the cap
    ([("136", 720, "720p"), ("137", 1080, "1080p"), ("138", 2160, "2160p")], "137"),
    ([("300", 720, "720p, equi_threed_top_bottom")], "300"),
])
def test_the_format_carrying_both_eyes_is_preferred(notes: list, chosen: str) -> None:
    formats = [{"format_id": i, "height": h, "vcodec": "avc1", "format_note": n}
               for i, h, n in notes]
    assert choose_format(formats, max_height=1080)["format_id"] == chosen
    assert says_stereo(site_evidence({"formats": formats})) == (chosen != "137")
