"""The review page stays fast on 500 videos and 20,000 shots: made from `make dataset`'s output,
its manifest copied 500 times with 40 shots each (the sample's 4 shots over and over, their
metrics spread by a seeded generator so the histograms have shape) and their pictures linked."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
from browser import browser_page
from conftest import SERIAL, run_cli

from wsvdcurate.review.thumbs import ShotThumbs
from wsvdcurate.store import OutStore

pytestmark = [pytest.mark.slow, SERIAL]

VIDEOS, SHOTS = 500, 40


def _grow(made_dataset: Path, out: Path) -> None:
    made, grown = OutStore(made_dataset), OutStore(out)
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
        print(f"\n500 videos / 20,000 shots: review {built:.1f} s, page {size / 1e6:.1f} MB, "
              f"opened in {loaded:.2f} s, filter {timings['filter']:.0f} ms, next page "
              f"{timings['next']:.0f} ms, threshold move {timings['histogram']:.0f} ms, "
              f"{images} pictures loaded on the page")
    assert loaded < 20 and max(timings.values()) < 3000
