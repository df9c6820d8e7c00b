"""`wsvdcurate report`: its numbers against the sample run's manifests (whose four shots are
known: a good shot, a black stretch, a title card, a zero-baseline shot) and against
`inspect --json` and `--what-if`; its page in Chromium; an OUT on a store with --to."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import fsspec
import numpy as np
import pyarrow as pa
import pytest
from browser import browser_page
from conftest import manifests, run_cli

from wsvdcurate.report.build import report_numbers
from wsvdcurate.report.numbers import dataset_figures, dataset_numbers, funnel, shot_columns
from wsvdcurate.report.page import render
from wsvdcurate.stages.checks import SHOT_CHECKS
from wsvdcurate.tables import Tables

FIGURES = {"funnel", "reasons", "disparity-range", "clip-length", "per-format", "per-site",
           "check-static", *(f"check-{c.metric}" for c in SHOT_CHECKS)}


@pytest.fixture(scope="module")
def numbers(made_dataset: Path) -> dict:
    return report_numbers(Tables.open(made_dataset))


@pytest.fixture(scope="module")
def manifest(made_dataset: Path) -> dict:
    (m,) = manifests(made_dataset).values()
    return m


def test_the_funnel_follows_each_shot_through_the_checks(numbers, manifest):
    steps = {s["step"]: s for s in numbers["funnel"]}
    kept = sum(len(s["frames"]) for s in manifest["shots"])
    assert [(s["step"], s["count"]) for s in numbers["funnel"]] == [
        ("videos", 1), ("stereo (processed)", 1), ("shots", 4), ("past dark", 3),
        ("past text", 2), ("past disparity_range", 1), ("accepted", 1), ("frames kept", kept)]
    assert steps["past text"]["share_of_previous"] == pytest.approx(2 / 3, abs=1e-4)
    assert "share_of_previous" not in steps["shots"]  # (shots of videos: no share)
    assert [(r["stage"], r["code"], r["count"]) for r in numbers["reasons"]] == [
        (r["stage"], r["code"], 1) for s in manifest["shots"] for r in s["reasons"]]


def test_the_funnel_starts_at_the_sources_run_fetched_into_out(made_dataset, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(made_dataset, out, ignore=shutil.ignore_patterns("frames"))
    lines = [{"source": "a", "status": "ok"}, {"source": "b", "status": "unavailable"},
             {"source": "c", "status": "ok"}, {"source": "d", "status": "timeout"}]
    (out / "videos").mkdir(exist_ok=True)
    (out / "videos" / "sources.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    steps = dataset_numbers(Tables.open(out))["funnel"]
    assert [(s["step"], s["count"]) for s in steps[:3]] == [
        ("sources listed", 4), ("fetched", 2), ("videos", 1)]
    assert steps[0]["by"] == {"ok": 2, "timeout": 1, "unavailable": 1}
    assert steps[1]["share_of_previous"] == 0.5 and "share_of_previous" not in steps[2]


def test_the_overview_is_inspect_s(numbers, made_dataset):
    code, output = run_cli("inspect", str(made_dataset), "--json")
    assert code == 0, output
    summary = json.loads(output)
    assert numbers["overview"] == {k: summary[k] for k in numbers["overview"]}


def test_the_dataset_table_gives_clips_frames_and_hours(numbers, manifest):
    fps = manifest["video"]["fps"]
    clips = [s for s in manifest["shots"] if s["status"] == "accepted"]
    seconds = [(s["end_frame"] - s["start_frame"]) / fps for s in clips]
    d = numbers["dataset"]
    assert (d["videos"], d["clips"], d["frames"]) == (1, 1, len(clips[0]["frames"]))
    assert d["hours_of_clips"] == pytest.approx(sum(seconds) / 3600, abs=1e-4)
    assert d["clip_seconds_median"] == pytest.approx(np.median(seconds), abs=1e-3)
    assert d["resolutions"] == {f"{manifest['video']['width']}x{manifest['video']['height']}": 1}
    assert d["formats"] == {"sbs": 1}
    assert d["disparity_range"]["median"] == pytest.approx(
        clips[0]["metrics"]["disparity_range"], abs=1e-3)
    assert d["origin"] == {"native": 1}  # the accepted shot's origin
    rectified = clips[0]["rectification"]  # aligned views: estimated, not applied
    assert (d["rectification"]["applied"], d["rectification"]["not_applied"]) == (0, 1)
    assert d["rectification"]["rectification_offset_y_px"]["median"] == pytest.approx(
        abs(rectified["offset_y_px"]))
    assert numbers["per_format"][0] == {
        "group": "sbs", "videos": 1, "stereo": 1, "shots": 4, "accepted": 1,
        "frames": d["frames"], "acceptance": 0.25}
    assert numbers["per_source"]["site"][0]["group"] == "local files"
    assert [r["what"] for r in numbers["cost"]["by"]] == ["wall"]


def test_each_check_s_distribution_counts_either_side_of_its_threshold(numbers, manifest):
    checks = {c["metric"]: c for c in numbers["checks"]}
    # (the origin's score is the shot's `origin`, where it is not unknown)
    by_shot = [s["metrics"] | ({"origin_score": s["origin"]["score"]}
                               if s.get("origin") and s["origin"]["label"] != "unknown" else {})
               for s in manifest["shots"]]
    for check in SHOT_CHECKS:
        found = checks[check.metric]
        values = [m[check.metric] for m in by_shot if check.metric in m]
        threshold = manifest["recipe"][check.section][check.setting]
        failing = [v for v in values if (v < threshold if check.below else v > threshold)]
        assert found["threshold"] == threshold
        assert (found["fail"], found["pass"]) == (len(failing), len(values) - len(failing))
        assert found["not_measured"] == 4 - len(values)  # the dark shot: only its brightness
        assert sum(found["histogram"]["counts"]) == len(values)
    assert (checks["disparity_range"]["fail"], checks["middle_mean_luma"]["fail"]) == (2, 1)


def test_the_curves_are_what_if_s_answers(numbers, made_dataset):
    """Each curve's point is what `--what-if` says that threshold would do."""
    kept = numbers["overview"]["frames"]
    for check in [*numbers["checks"], numbers["static"]]:
        at = {p["threshold"]: p for p in check["curve"]["points"]}
        here = at[check["threshold"]]  # the recipe's own: the dataset as it is
        assert (here["accepted"], here["unknown"], here["frames"]) == (1, 0, kept)
        for t, point in list(at.items())[::8]:
            code, raw = run_cli("inspect", str(made_dataset), "--json",
                                "--what-if", f"{check['key']}={t}")
            assert code == 0, raw
            answer = json.loads(raw)
            # (the accepted shot was measured by every check: it never becomes unknown)
            assert point["accepted"] == 1 + answer["shots_rejected_to_accepted"] - answer[
                "shots_accepted_to_rejected"], (t, answer)
            assert point["unknown"] == answer["shots_unknown"]
            assert point["shots_to_make"] == answer["shots_to_make"]
    low = numbers["checks"][[c.code for c in SHOT_CHECKS].index("disparity_range")]["curve"]
    first = low["points"][0]  # the smallest range measured: the zero-baseline shot passes it,
    # and is then rejected converted (the left view in both halves is a copy)
    assert (first["accepted"], first["shots_to_make"]) == (1, 0)
    dark = numbers["checks"][0]["curve"]["points"][0]  # no brightness threshold: the dark
    assert dark["unknown"] == 1  # shot would reach checks that never measured it


def test_the_origin_is_shown_where_the_shots_table_has_it(made_dataset):
    tables = Tables.open(made_dataset)
    videos = tables.read("videos")
    shots = tables.read("shots", shot_columns())
    labels = ["native", "unknown", "converted", "native"]
    shots = shots.set_column(shots.schema.get_field_index("origin_label"), "origin_label",
                             pa.array(labels))
    reasons = tables.read("reasons", ["video_id", "shot", "code", "stage"])
    steps = funnel(videos, shots, reasons, None)
    assert next(s for s in steps if s["step"] == "shots")["by"] == {
        "native": 2, "converted": 1, "unknown": 1}
    assert dataset_figures(videos, shots)["origin"] == {"native": 1}  # the accepted shot's


def test_names_taken_from_the_sources_stay_text_on_the_page(numbers):
    """An uploader, a site or a stereo format is the web's text: the page never parses it."""
    evil = "<img src=x onerror=alert(1)>"
    changed = json.loads(json.dumps(numbers))
    changed["per_source"]["uploader"] = [dict(changed["per_source"]["site"][0], group=evil)]
    changed["funnel"][0]["by"] = {evil: 1}
    html = render(evil, "now", changed)
    assert evil not in html and html.count("&lt;img src=x onerror=alert(1)&gt;") == 4


@pytest.mark.slow
def test_the_page_shows_every_figure_and_inspect_s_numbers(made_dataset, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(made_dataset, out)
    code, output = run_cli("report", str(out))
    assert code == 0 and f"{len(FIGURES)} figures" in output, output
    folder = out / "report"
    assert {p.stem for p in folder.glob("*.png")} == FIGURES == {
        p.stem for p in folder.glob("*.svg")}
    html = (folder / "index.html").read_text()
    assert "http://" not in html and "https://" not in html and "<script" not in html
    summary = json.loads(run_cli("inspect", str(out), "--json")[1])
    with browser_page() as (page, problems):
        page.goto((folder / "index.html").as_uri())
        page.wait_for_function("() => [...document.images].every(i => i.complete)")
        shown = page.evaluate("() => [...document.images].filter(i => i.naturalWidth > 0)"
                              ".map(i => i.getAttribute('src'))")
        assert sorted(shown) == sorted(f"{name}.svg" for name in FIGURES)
        found = page.evaluate("() => Object.fromEntries([...document.querySelectorAll("
                              "'[data-number]')].map(e => [e.dataset.number, e.textContent]))")
        assert problems == []
    expected = {f"overview.{k}": summary[k] for k in ("videos", "shots", "shots_accepted",
                                                       "frames", "overrides")}
    for group in ("by_status", "by_format", "reasons", "errors"):
        expected |= {f"overview.{group}.{k}": v for k, v in summary[group].items()}
    assert {k: int(v.replace(",", "")) for k, v in found.items()} == expected


@pytest.mark.slow  # (it draws every figure: 5 s)
def test_an_out_on_a_store_gets_its_report_there_and_in_to(made_dataset, tmp_path):
    fs = fsspec.filesystem("memory")
    for path in made_dataset.rglob("*"):
        if path.is_file() and "frames" not in path.parts:
            fs.pipe_file(f"/report-test/ds/{path.relative_to(made_dataset).as_posix()}",
                         path.read_bytes())
    try:
        code, output = run_cli("report", "memory://report-test/ds", "--to", str(tmp_path / "r"))
        assert code == 0, output
        assert (tmp_path / "r" / "index.html").is_file()
        local = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}
        stored = {k.rsplit("/", 1)[-1]: fs.cat_file(k) for k in fs.find("/report-test/ds/report")}
        assert local == stored and len(local) == 2 * len(FIGURES) + 2  # + page, numbers.json
    finally:
        fs.rm("/report-test", recursive=True)
