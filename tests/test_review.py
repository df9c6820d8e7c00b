"""`wsvdcurate review`: the static page, its pictures, the server's limits, and a person's clicks
in a real browser. The video is the embedded sample under a name that is also markup."""

from __future__ import annotations

import http.client
import json
import re
import shutil
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from browser import browser_page, nonblank
from conftest import manifests, run_cli, sample_run_in
from review_tables import write_tables

from wsvdcurate.out import open_out
from wsvdcurate.review.server import TOKEN_HEADER, ReviewServer
from wsvdcurate.stages.checks import SHOT_CHECKS
from wsvdcurate.tables import Tables

pytestmark = pytest.mark.slow

NAME = "<img src=x onerror=alert(1)>.mp4"


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return sample_run_in(tmp_path_factory.mktemp("review"), NAME)


def test_the_static_page_shows_every_shot_and_runs_nothing_from_files(run_copy):
    _, out = run_copy
    code, output = run_cli("review", str(out))
    assert code == 0, output
    assert "4 shots" in output and "0 decoded again" in output  # the checks made the pictures
    html = (out / "review" / "index.html").read_text()
    assert "<img src=x" not in html and "\\u003cimg src=x onerror=alert(1)\\u003e.mp4" in html
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", html) and "<link" not in html
    thumbs = [p for p in (out / "review" / "thumbs").rglob("*") if p.suffix in (".jpg", ".png")]
    assert len(thumbs) == 4 + 2 * 2 + 1  # 4 left views, 2 disparities + masks, 1 strip
    assert all(p.stat().st_size < 60_000 for p in thumbs)

    with browser_page() as (page, problems):
        page.goto((out / "review" / "index.html").as_uri())
        page.wait_for_selector("article.card")
        assert page.locator("article.card").count() == 4
        assert page.locator("section.video h2 span").first.text_content() == str(
            Path(manifests(out)[NAME]["video"]["path"]))
        assert page.locator("img[src='x']").count() == 0
        page.select_option("#f-reason", "text")
        assert page.locator("article.card").count() == 1
        page.select_option("#f-reason", "")
        page.evaluate("() => window.scrollTo(0, document.body.scrollHeight)")
        page.wait_for_function("() => [...document.images].every(i => i.complete)")
        broken = page.evaluate("() => [...document.images].filter(i => !i.naturalWidth)"
                               ".map(i => i.getAttribute('src'))")
        assert broken == [] and page.locator("img").count() == len(thumbs)
        assert page.locator(".controls").count() == 0  # static: no buttons
        # one histogram a threshold check (stages/checks.py)
        assert page.locator(".histogram").count() == len(SHOT_CHECKS)
        counts = page.locator(".histogram p[data-metric=disparity_range]")
            # shots 0 and 3 were measured, and the title card (its stereo side is kept)
        assert "1 of 3 shots pass" in counts.text_content()
        page.locator("input[aria-label='disparity_range threshold']").evaluate(
            "s => { s.value = 0.2; s.dispatchEvent(new Event('input')); }")
        assert "2 of 3 shots pass; moving it here wins 1 shot(s)" in counts.text_content()
        assert nonblank(page.screenshot())
        assert problems == []


def _masks(out: Path) -> dict[str, np.ndarray]:
    return {str(p.relative_to(out)): cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127
            for p in sorted((out / "review" / "thumbs").rglob("*.valid.png"))}


def test_review_makes_the_pictures_a_run_did_not(run_copy):
    _, out = run_copy
    by_the_checks = _masks(out)
    shutil.rmtree(out / "review")
    code, output = run_cli("review", str(out))
    assert code == 0, output
    # Shot 0's middle frame was kept: read back from its EXR; the others decoded again.
    assert "1 from kept frames, 3 decoded again, 1 strips" in output
    # 4 left views, the disparities of the 3 shots the stereo checks measured, 1 strip
    assert len(list((out / "review" / "thumbs").rglob("*.jpg"))) == 4 + 3 + 1
    # Shot 0's mask, pictured by its check and read back from the kept frame's EXR, is the one
    # the EXR holds both times: 1.7 % of the pixels differ (the check and the frame search
    # different windows); 7.2 % did when the check pictured the left-right check alone
    [(name, checked)] = [(k, v) for k, v in by_the_checks.items() if "shot_0000" in k]
    agree = float((_masks(out)[name] == checked).mean())
    assert agree >= 0.98, agree
    code, output = run_cli("review", str(out))
    assert "0 from kept frames, 0 decoded again, 0 strips" in output


@pytest.fixture
def server(run_copy) -> Iterator[ReviewServer]:
    _, out = run_copy
    run_cli("review", str(out))
    server = ReviewServer(out, Tables.open(out), 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


def _request(server: ReviewServer, method: str, path: str, body: object = None,
             headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    connection = http.client.HTTPConnection("127.0.0.1", server.server_address[1], timeout=10)
    data = None if body is None else json.dumps(body).encode()
    connection.request(method, path, data, headers or {})
    response = connection.getresponse()
    result = response.status, response.read()
    connection.close()
    return result


def test_the_server_serves_only_the_page_and_pictures(server):
    out = server.out
    assert server.server_address[0] == "127.0.0.1"
    m = next(open_out(out).manifests())
    frame = m.shots[0].frames[0]
    status, page = _request(server, "GET", "/review/index.html")
    assert status == 200 and server.token.encode() in page
    assert _request(server, "GET", "/")[0] == 302
    assert _request(server, "GET", "/" + frame.image)[0] == 200
    status, cards = _request(server, "GET", "/review/shots/page-0000.js")
    stamp = re.search(rb'"stamp":"(\w+)"', page).group(0)  # the page's: its files' too
    assert status == 200 and cards.startswith(b"wsvdShots(") and stamp in cards
    for path in ("/review/shots/page-0001.js", "/review/shots/../index.html",
                 "/../" + frame.image, "/review/../" + frame.image, "/review/../../etc/passwd",
                 "/%2e%2e/%2e%2e/etc/passwd", "/review/thumbs/..%2f..%2f" + frame.image,
                 f"/manifests/{m.video.id}.json", "/" + frame.disparity, "/overrides.json",
                 "/cache/hashes.json", "/etc/passwd"):
        assert _request(server, "GET", path)[0] == 404, path


def test_a_verdict_changes_only_with_the_page_token(server):
    out, token = server.out.path(), server.token
    video = next(open_out(out).manifests()).video.id
    entry = {"video": video, "shot": 0, "verdict": "reject", "note": "no"}
    host = f"127.0.0.1:{server.server_address[1]}"
    json_type = {"Content-Type": "application/json", "Host": host}
    for headers in (json_type, {**json_type, TOKEN_HEADER: "forged"},
                    {"Content-Type": "text/plain", TOKEN_HEADER: token, "Host": host},
                    {**json_type, TOKEN_HEADER: token, "Host": "evil.example:80"}):
        assert _request(server, "POST", "/api/overrides", entry, headers)[0] == 403, headers
    assert not (out / "overrides.json").exists()
    good = {**json_type, TOKEN_HEADER: token}
    assert _request(server, "POST", "/api/overrides", {**entry, "shot": 9}, good)[0] == 400
    status, body = _request(server, "POST", "/api/overrides", entry, good)
    assert status == 200 and json.loads(body)["overrides"][0]["verdict"] == "reject"
    saved = json.loads((out / "overrides.json").read_text())["overrides"]
    assert [(e["video"], e["shot"], e["verdict"], e["note"]) for e in saved] == [
        (video, 0, "reject", "no")]


def _serve(out: Path) -> tuple[subprocess.Popen, str]:
    process = subprocess.Popen(
        [sys.executable, "-m", "wsvdcurate.cli", "review", str(out), "--serve", "--port", "0"],
        stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None
    for line in process.stdout:
        found = re.search(r"serving (http://127\.0\.0\.1:\d+/\S+)", line)
        if found:
            return process, found.group(1)
    raise AssertionError("the server did not start")


def test_a_person_rejects_a_shot_in_the_browser_and_the_rerun_honours_it(run_copy):
    videos, out = run_copy
    process, url = _serve(out)
    try:
        with browser_page() as (page, problems):
            page.goto(url)
            card = "article.card[data-shot='0']"
            page.fill(f"{card} .controls input", "blurry")
            page.click(f"{card} button[data-verdict=reject]")
            page.wait_for_selector(f"{card} .badge.hand[data-override=reject]")
            assert "saved" in page.locator("#message").text_content()
            page.reload()
            badge = page.locator(f"{card} .badge.hand[data-override=reject]")
            assert "rerun to apply" in badge.text_content()
            assert page.locator(f"{card} .controls input").input_value() == "blurry"
            assert nonblank(page.screenshot(full_page=True))
            assert problems == []
    finally:
        process.terminate()
        process.wait(timeout=10)
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1")
    assert code == 0, output
    shot = manifests(out)[NAME]["shots"][0]
    assert (shot["status"], shot["override"], shot["frames"]) == ("rejected", "reject", [])
    assert shot["reasons"][0]["message"] == "rejected by hand: blurry"
    run_cli("review", str(out))
    with browser_page() as (page, problems):
        page.goto((out / "review" / "index.html").as_uri())
        assert page.locator(
            "article.card[data-shot='0'] .badge[data-status=rejected]").count() == 1
        assert "rerun" not in page.locator("article.card[data-shot='0'] .badge.hand").text_content()
        assert problems == []


def test_the_figure_is_the_page_s_pictures_of_an_accepted_shot(run_copy, tmp_path):
    """`make figure`'s last step: the first accepted shot's left view, disparity with its
    scale and valid mask, side by side, each as the page shows it."""
    import cv2

    _, out = run_copy
    code, output = run_cli("review", str(out))
    assert code == 0, output
    png = tmp_path / "figure.png"
    done = subprocess.run([sys.executable, "-m", "wsvdcurate.review.figure", str(out), str(png)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "shot 0" in done.stdout
    figure = cv2.imread(str(png))
    [video] = (out / "review" / "thumbs").iterdir()
    left = cv2.imread(str(video / "shot_0000.left.jpg"))
    disparity = cv2.imread(str(video / "shot_0000.disparity.jpg"))
    height, width = left.shape[:2]
    assert figure.shape[1] == 3 * width + 2 * 8
    from wsvdcurate.review.figure import CAPTION

    np = pytest.importorskip("numpy")
    middle = figure[CAPTION:CAPTION + height, width + 8:2 * width + 8]
    assert np.abs(middle.astype(int) - disparity.astype(int)).mean() < 3  # PNG of the JPEG


def _page(out: Path) -> dict:
    """The page's data as its script puts it together: the summary in the page, each video's
    shots from the files of cards' data beside it."""
    html = (out / "review" / "index.html").read_text()
    found = re.search(r'<script id="wsvd-data" type="application/json">(.*?)</script>', html,
                      re.S)
    page = json.loads(found.group(1))
    rows = []
    for number in range(page["files"]):
        text = (out / "review" / "shots" / f"page-{number:04d}.js").read_text()
        part = json.loads(text.removeprefix("wsvdShots(").removesuffix(");\n"))
        assert part["stamp"] == page["stamp"]
        rows += part["shots"]
    videos = []
    for video_id, _, _, _, _, shots in page["videos"]:
        videos.append({"id": video_id, "shots": rows[:shots]})
        rows = rows[max(1, shots):]
    return page | {"videos": videos}


def test_a_page_of_the_shots_selected_makes_only_their_pictures(run_copy):
    """`review --reason text` holds the title card's shot alone and decodes only its picture
    again; `--status accepted --sample 1` draws one accepted shot, the same for the same seed;
    a --video that matches nothing exits 2 saying what does."""
    _, out = run_copy
    shutil.rmtree(out / "review")
    code, output = run_cli("review", str(out), "--reason", "text")
    assert code == 0 and "1 shots (shots, rejected text)" in output, output
    assert "0 from kept frames, 1 decoded again, 0 strips" in output, output
    page = _page(out)
    [video] = page["videos"]
    [shot] = video["shots"]
    assert shot["s"] == "rejected" and [r[0] for r in shot["r"]] == ["text"]
    assert page["title"].endswith(": shots, rejected text")
    made = {p.name.split(".")[0] for p in (out / "review" / "thumbs").rglob("*.jpg")}
    assert made == {f"shot_{shot['i']:04d}"}, made  # of the 4 shots, this one's pictures alone

    drawn = []
    for _ in range(2):
        code, output = run_cli("review", str(out), "--status", "accepted", "--sample", "1",
                               "--seed", "3")
        assert code == 0 and "1 shots (accepted shots, 1 at random (seed 3))" in output, output
        [video] = _page(out)["videos"]
        drawn += [(video["id"], s["i"], s["s"]) for s in video["shots"]]
    assert len(drawn) == 2 and drawn[0] == drawn[1] and drawn[0][2] == "accepted"

    code, output = run_cli("review", str(out), "--video", "no-such-video")
    assert code == 2 and "no video match 'no-such-video'" in output, output


def _counted(page, metric: str) -> str:
    return page.locator(f".histogram p[data-metric={metric}]").text_content()


def _rows(page) -> int:
    return int(re.search(r"· (\d+) rows", page.locator("#pager-top").text_content()).group(1))


def test_a_page_of_1200_shots_loads_the_cards_it_shows_and_counts_over_all(tmp_path):
    """300 videos of 4 shots and one failed video (tables alone, drawn by `review_tables`): the
    page shows its first 50 cards from the first of its three files of cards' data, loads
    another only when a card of it is shown, from disk and from --serve, and its filters and
    histograms count over all 1200 shots; a review of one video leaves one file."""
    out = tmp_path / "out"
    drawn = write_tables(out, 300, 4, failed=1)
    code, output = run_cli("review", str(out))
    assert code == 0 and "1200 shots" in output, output
    files = sorted(p.name for p in (out / "review" / "shots").iterdir())
    assert files == ["page-0000.js", "page-0001.js", "page-0002.js"]
    lr = drawn["lr_fraction"]
    measured = lr[~np.isnan(lr)]
    last_video = drawn["video_id"][-1]
    with browser_page() as (page, problems):
        loaded: list[str] = []
        page.on("request", lambda r: loaded.append(r.url.rsplit("/", 1)[-1])
                if "/shots/" in r.url else None)
        page.goto((out / "review" / "index.html").as_uri())
        page.wait_for_selector("article.card")
        assert page.locator("article.card").count() == 50
        assert "page 1 of 25 · 1201 rows" in page.locator("#pager-top").text_content()
        assert loaded == ["page-0000.js"]
        assert f"{(measured >= 0.7).sum()} of {len(measured)} shots pass" in _counted(
            page, "lr_fraction")
        for value in (0.65, 0.75):  # wins the shots rejected for it alone; loses accepted ones
            t = page.locator("input[aria-label='lr_fraction threshold']").evaluate(
                "(s, v) => { s.value = v; s.dispatchEvent(new Event('input')); "
                "return Number(s.value); }", value)
            alone = (drawn["code"] == "lr_consistency") & (lr >= t)
            lost = (drawn["status"] == "accepted") & (lr < t)
            assert (f"{(measured >= t).sum()} of {len(measured)} shots pass; moving it here "
                    f"wins {alone.sum()} shot(s) rejected for lr_consistency alone, loses "
                    f"{lost.sum()} accepted") in _counted(page, "lr_fraction")
        page.select_option("#f-shot", "accepted")
        assert _rows(page) == (drawn["status"] == "accepted").sum()
        page.select_option("#f-reason", "lr_consistency")
        assert _rows(page) == 0
        page.select_option("#f-shot", "")
        assert _rows(page) == (drawn["code"] == "lr_consistency").sum()
        page.wait_for_selector("article.card")
        reasons = page.locator("article.card .reasons li").all_text_contents()
        assert reasons and all(r.startswith("lr_consistency (stereo_checks)") for r in reasons)
        page.select_option("#f-reason", "")
        page.select_option("#f-status", "failed")  # the last row: the video without shots
        page.wait_for_selector("section.video[data-video='000000000000012c']")
        assert _rows(page) == 1 and page.locator("article.card").count() == 0
        failed = page.locator("section.video").text_content()
        assert "error: decode_error: no frame decodes" in failed and "0 shots" in failed
        page.select_option("#f-status", "")
        page.fill("#f-text", last_video)
        page.wait_for_selector(f"article.card[data-video='{last_video}']")
        assert page.locator("article.card").count() == 4 and _rows(page) == 4
        assert "page-0002.js" in loaded and "clip_00299.mp4" in page.locator(
            "section.video h2").text_content()
        assert problems == []

    server = ReviewServer(out, Tables.open(out), 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with browser_page() as (page, problems):
            page.goto(server.url)
            page.fill("#f-text", last_video)
            page.wait_for_selector(f"article.card[data-video='{last_video}'] .controls button")
            assert page.locator("article.card").count() == 4
            assert problems == []
    finally:
        server.shutdown()
        server.server_close()

    code, output = run_cli("review", str(out), "--video", last_video)
    assert code == 0 and "4 shots" in output, output
    assert [p.name for p in (out / "review" / "shots").iterdir()] == ["page-0000.js"]
