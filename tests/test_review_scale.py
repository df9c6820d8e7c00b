"""The review page stays fast on 500 videos and 20,000 shots: made from `make dataset`'s output,
its manifest copied 500 times with 40 shots each (the sample's 4 shots over and over, their
metrics spread by a seeded generator so the histograms have shape) and their pictures linked;
and on 100,000 shots of tables alone (`review_tables`), where it loads one file of its cards'
data to open."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from browser import browser_page
from conftest import SERIAL, run_cli
from review_tables import write_tables

from wsvdcurate.out import LocalStore
from wsvdcurate.review.thumbs import ShotThumbs

pytestmark = [pytest.mark.slow, SERIAL]

VIDEOS, SHOTS = 500, 40


def _grow(made_dataset: Path, out: Path) -> None:
    made, grown = LocalStore(made_dataset), LocalStore(out)
    base = next(made.manifests())
    rng = np.random.default_rng(0)
    sources = [ShotThumbs.of(made, base.video.id, s.index) for s in base.shots]
    for v in range(VIDEOS):
        m = base.model_copy(deep=True)
        m.video.id, m.video.path = f"{v:016x}", f"videos/clip_{v:03d}.mp4"
        shots = []
        for i in range(SHOTS):
            shot = base.shots[i % len(base.shots)].model_copy(deep=True)
            shot.index, shot.start_frame, shot.end_frame = i, 100 * i, 100 * i + 99
            shot.frames = shot.frames[:2]
            shot.metrics = {k: float(x * rng.uniform(0.8, 1.2)) for k, x in shot.metrics.items()}
            shots.append(shot)
            source, target = sources[i % len(base.shots)], ShotThumbs.of(grown, m.video.id, i)
            grown.path(target.left).parent.mkdir(parents=True, exist_ok=True)
            for kind in ("left", "disparity", "valid", "meta", "strip"):
                a, b = getattr(source, kind), getattr(target, kind)
                if made.is_file(a):
                    os.link(made.path(a), grown.path(b))
        m.shots = shots
        grown.write_manifest(m)
    code, output = run_cli("tables", str(out))  # manifests made here, as if copied in
    assert code == 0, output


def test_the_page_stays_fast_on_500_videos_and_20000_shots(made_dataset, tmp_path, capsys):
    out = tmp_path / "big"
    _grow(made_dataset, out)
    started = time.perf_counter()
    code, output = run_cli("review", str(out))
    built = time.perf_counter() - started
    assert code == 0 and f"{VIDEOS * SHOTS} shots" in output, output
    size = (out / "review" / "index.html").stat().st_size
    cards = sum(p.stat().st_size for p in (out / "review" / "shots").iterdir())
    with browser_page() as (page, problems):
        started = time.perf_counter()
        page.goto((out / "review" / "index.html").as_uri())
        page.wait_for_selector("article.card")
        loaded = time.perf_counter() - started
        assert page.locator("article.card").count() == 50
        assert "page 1 of 400 · 20000 rows" in page.locator("#pager-top").text_content()
        timings = page.evaluate("""() => {
            const time = (f) => {
                const t = performance.now(); f(); return performance.now() - t; };
            const reason = document.getElementById("f-reason");
            const filter = time(() => { reason.value = "dark";
                document.getElementById("filters").dispatchEvent(new Event("input")); });
            const next = time(() => document.querySelector("#pager-top button:last-child").click());
            const slider = document.querySelector("input[aria-label='lr_fraction threshold']");
            const histogram = time(() => {
                slider.value = 0.5; slider.dispatchEvent(new Event("input")); });
            return { filter, next, histogram };
        }""")
        assert "page 2 of" in page.locator("#pager-top").text_content()
        images = page.evaluate(
            "() => [...document.images].filter(i => i.complete && i.naturalWidth).length")
        assert problems == []
    with capsys.disabled():
        print(f"\n500 videos / 20,000 shots: review {built:.1f} s, page {size / 1e6:.1f} MB "
              f"(+ {cards / 1e6:.1f} MB of cards' data), "
              f"opened in {loaded:.2f} s, filter {timings['filter']:.0f} ms, next page "
              f"{timings['next']:.0f} ms, threshold move {timings['histogram']:.0f} ms, "
              f"{images} pictures loaded on the page")
    assert loaded < 20 and max(timings.values()) < 3000


PAGED_VIDEOS, PAGED_SHOTS = 25_000, 4  # 100,000 shots
MAKE_PAGE = """
import json, resource, sys, time
from wsvdcurate.review.page import write_page
from wsvdcurate.out import LocalStore, OutStore
from wsvdcurate.tables import Tables
started, cpu = time.perf_counter(), time.process_time()
write_page(LocalStore(sys.argv[1]), Tables.open(sys.argv[1]))
print(json.dumps({"wall": time.perf_counter() - started, "cpu": time.process_time() - cpu,
                  "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def test_the_page_of_100000_shots_opens_with_one_file_of_cards(tmp_path, capsys):
    """25,000 videos of 4 shots, tables alone (`review_tables`: no pictures, nothing decoded):
    the page made from them in a process of its own, its size, and in Chromium the time to its
    first cards (one file of cards' data loaded), to a filter's first cards over all 100,000
    shots, to the next page and to a threshold's move."""
    out = tmp_path / "out"
    drawn = write_tables(out, PAGED_VIDEOS, PAGED_SHOTS)
    made = subprocess.run([sys.executable, "-c", MAKE_PAGE, str(out)], capture_output=True,
                          text=True, timeout=600)
    assert made.returncode == 0, made.stderr
    cost = json.loads(made.stdout)
    review = out / "review"
    size = (review / "index.html").stat().st_size
    files = sorted((review / "shots").iterdir())
    assert len(files) == 200 and size < 4e6, (len(files), size)
    rows = PAGED_VIDEOS * PAGED_SHOTS
    with browser_page() as (page, problems):
        loaded: list[str] = []
        page.on("request", lambda r: loaded.append(r.url) if "/shots/" in r.url else None)
        started = time.perf_counter()
        page.goto((review / "index.html").as_uri())
        page.wait_for_selector("article.card")
        opened = time.perf_counter() - started
        assert page.locator("article.card").count() == 50 and len(loaded) == 1
        assert f"page 1 of {rows // 50} · {rows} rows" in page.locator("#pager-top").text_content()
        started = time.perf_counter()
        page.select_option("#f-reason", "disparity_range")
        page.wait_for_selector("article.card .reasons li")
        filtered = time.perf_counter() - started
        matching = int((drawn["code"] == "disparity_range").sum())
        assert f"· {matching} rows" in page.locator("#pager-top").text_content()
        files_for_filter = len(loaded) - 1
        timings = page.evaluate("""() => {
            const time = (f) => { const t = performance.now(); f(); return performance.now() - t; };
            const next = time(() => document.querySelector("#pager-top button:last-child").click());
            const slider = document.querySelector("input[aria-label='lr_fraction threshold']");
            const histogram = time(() => {
                slider.value = 0.8; slider.dispatchEvent(new Event("input")); });
            const shot = document.getElementById("f-shot");
            const filter = time(() => {
                shot.value = "accepted"; document.getElementById("f-reason").value = "";
                document.getElementById("filters").dispatchEvent(new Event("input")); });
            return { next, histogram, filter };
        }""")
        assert "page 1 of" in page.locator("#pager-top").text_content()
        accepted = int((drawn["status"] == "accepted").sum())
        assert f"· {accepted} rows" in page.locator("#pager-top").text_content()
        page.wait_for_selector("article.card .badge[data-status=accepted]")
        assert problems == []
    files_mb = sum(p.stat().st_size for p in files) / 1e6
    with capsys.disabled():
        print(f"\n25,000 videos / 100,000 shots: page made in {cost['cpu']:.1f} CPU s "
              f"({cost['wall']:.1f} s wall, {cost['peak_mib']:.0f} MiB peak), index.html "
              f"{size / 1e6:.1f} MB + {len(files)} files of cards' data ({files_mb:.0f} MB); "
              f"opened to its first cards in {opened:.2f} s (1 file), a filter's first cards "
              f"in {filtered:.2f} s ({files_for_filter} files), next page "
              f"{timings['next']:.0f} ms, threshold move {timings['histogram']:.1f} ms, "
              f"a filter's rows counted in {timings['filter']:.0f} ms")
    assert opened < 10 and filtered < 10
