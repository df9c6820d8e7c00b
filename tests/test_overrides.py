"""Verdicts by hand: `wsvdcurate override`, OUT/overrides.json, and a rerun that honours them and
redoes only what they change. On the embedded sample: shot 0 accepted, 1 dark, 2 text, 3 a
zero-baseline shot rejected for disparity_range."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import SAMPLE, manifests, run_cli

from wsvdcurate.train.clips import manual_rejects

pytestmark = pytest.mark.slow
STEM = Path(SAMPLE).stem  # a video named without its suffix



def _rerun(videos: Path, out: Path) -> dict:
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1")
    assert code == 0, output
    return manifests(out)[SAMPLE]


def _shots(m: dict) -> list[tuple]:
    return [(s["index"], s["status"], s["override"], [r["code"] for r in s["reasons"]],
             len(s["frames"])) for s in m["shots"]]


def _checks(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (out / "cache").glob("*/shot_*.check.json")}


def test_reject_and_accept_by_hand_redo_only_those_shots(run_copy):
    videos, out = run_copy
    before = manifests(out)[SAMPLE]
    assert _shots(before) == [(0, "accepted", None, [], 34), (1, "rejected", None, ["dark"], 0),
                              (2, "rejected", None, ["text"], 0),
                              (3, "rejected", None, ["disparity_range"], 0)]
    checks = _checks(out)
    for args in (["--shot", "0", "--reject", "--note", "warped <b>edges</b>"],
                 ["--shot", "3", "--accept"]):
        code, output = run_cli("override", str(out), SAMPLE, *args)
        assert code == 0, output
    entries = json.loads((out / "overrides.json").read_text())["overrides"]
    video_id = before["video"]["id"]
    assert [(e["video"], e["shot"], e["verdict"], e["note"]) for e in entries] == [
        (video_id, 0, "reject", "warped <b>edges</b>"), (video_id, 3, "accept", "")]
    assert manual_rejects(out) == {(video_id, 0)}  # wsvdcurate.train reads the same file

    after = _rerun(videos, out)
    assert _shots(after) == [(0, "rejected", "reject", ["manual"], 0),
                             (1, "rejected", None, ["dark"], 0), (2, "rejected", None, ["text"], 0),
                             (3, "accepted", "accept", ["disparity_range"], 21)]
    reason = after["shots"][0]["reasons"][0]
    assert (reason["stage"], reason["message"]) == (
        "review", "rejected by hand: warped <b>edges</b>")
    assert not (out / "frames" / video_id / "shot_0000").exists()
    assert all((out / f["disparity"]).is_file() for f in after["shots"][3]["frames"])
    assert _checks(out) == checks  # no shot's checks were run again
    assert [e["shot"] for e in after["overrides"]] == [0, 3]

    code, output = run_cli("inspect", str(out), "--video", video_id[:6])
    assert "by hand: shot 0 reject (warped <b>edges</b>)" in output
    assert "disparity_range" in output and "(overruled by hand)" in output
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1")
    assert "1 ok" in output and _rerun(videos, out)["timing"] == after["timing"]  # skipped


def test_not_stereo_rejects_the_video_and_clearing_it_restores_the_run(run_copy):
    videos, out = run_copy
    reference = manifests(out)[SAMPLE]
    code, output = run_cli("override", str(out), STEM, "--not-stereo", "--note", "2D")
    assert code == 0, output
    rejected = _rerun(videos, out)
    assert rejected["status"] == "rejected" and rejected["shots"] == []
    assert [(r["code"], r["stage"], r["message"]) for r in rejected["reasons"]] == [
        ("manual", "review", "not stereo, by hand: 2D")]
    assert not list((out / "frames").rglob("*.exr"))
    code, output = run_cli("inspect", str(out))
    assert "rejected 1" in output and "manual 1" in output

    code, output = run_cli("override", str(out), STEM, "--clear")
    assert code == 0, output
    restored = _rerun(videos, out)
    assert restored["shots"] == reference["shots"] and restored["status"] == "ok"
    assert all((out / f["disparity"]).is_file() for s in restored["shots"] for f in s["frames"])


def test_swap_eyes_flips_the_eye_order_and_redoes_the_shots(run_copy):
    videos, out = run_copy
    reference = manifests(out)[SAMPLE]
    code, output = run_cli("override", str(out), STEM, "--swap-eyes")
    assert code == 0, output
    swapped = _rerun(videos, out)
    assert swapped["format"]["layout"]["right_first"] is True
    assert reference["format"]["layout"]["right_first"] is False
    ref, new = reference["shots"][0]["metrics"], swapped["shots"][0]["metrics"]
    assert ref["disparity_min"] > 5 and new["disparity_max"] < -5  # d = x_left - x_right flips
    assert new["disparity_min"] == pytest.approx(-ref["disparity_max"], abs=2.0)
    assert [s["status"] for s in swapped["shots"]] == [s["status"] for s in reference["shots"]]


def test_overrides_that_make_no_sense_are_refused(run_copy):
    videos, out = run_copy
    for args, message in ((["nope", "--reject"], "no video match"),
                          ([STEM, "--shot", "9", "--reject"], "has no shot 9"),
                          ([STEM, "--shot", "1", "--swap-eyes"], "about a whole video"),
                          ([STEM, "--accept"], "about one shot"),
                          ([STEM], "give one of")):
        code, output = run_cli("override", str(out), *args)
        assert code == 2 and message in output, (args, output)
    assert not (out / "overrides.json").exists()
    (out / "overrides.json").write_text('{"overrides": [{"video": "x", "verdict": "maybe"}]}')
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1")
    assert code == 2 and "overrides.json" in output and "fix or move" in output
