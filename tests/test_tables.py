"""OUT/tables: what a run keeps there, the rebuild from manifests, a killed run's parts, the
readers that use them, and --what-if against the rerun it stands in for."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import manifests, run_cli

from wsvdcurate.out import LocalStore
from wsvdcurate.outputs import read_exr
from wsvdcurate.tables import COLUMNS, NAMES, Tables, compact, write_parts

ROOT = Path(__file__).resolve().parents[1]



def _tables(out: Path) -> dict[str, object]:
    return {name: pq.read_table(out / "tables" / f"{name}.parquet") for name in NAMES}


def test_the_tables_hold_what_the_manifests_say(sample_run):
    _, out = sample_run
    (m,) = manifests(out).values()
    assert not (out / "tables" / "parts").exists()  # the run compacted them
    shots = pq.read_table(out / "tables" / "shots.parquet").to_pylist()
    assert [(s["shot"], s["status"], s["reason_codes"]) for s in shots] == [
        (s["index"], s["status"], [r["code"] for r in s["reasons"]]) for s in m["shots"]]
    assert [s["lr_fraction"] for s in shots] == [s["metrics"].get("lr_fraction")
                                                for s in m["shots"]]
    # A user's query: the frames of accepted shots with more valid pixels than a share
    kept = [f for s in m["shots"] if s["status"] == "accepted" for f in s["frames"]]
    share = float(np.median([f["valid_fraction"] for f in kept]))
    frames = str(out / "tables" / "frames.parquet")
    shots_file = str(out / "tables" / "shots.parquet")
    [(count,)] = duckdb.sql(
        f"select count(*) from '{frames}' f join '{shots_file}' s using (video_id, shot) "
        f"where s.status = 'accepted' and f.valid_fraction > {share}").fetchall()
    assert count == sum(f["valid_fraction"] > share for f in kept) > 0
    # A frame's statistics are its EXR's: the median disparity of its valid pixels
    row = pq.read_table(frames).to_pylist()[5]
    channels, _ = read_exr(out / row["disparity"])
    valid = channels["valid"] > 0.5
    assert row["valid_fraction"] == pytest.approx(valid.mean(), abs=1e-4)
    assert row["disparity_median"] == pytest.approx(
        float(np.median(channels["disparity"][valid])), abs=0.05)  # half floats in the EXR
    (video,) = pq.read_table(out / "tables" / "videos.parquet").to_pylist()
    assert (video["video_id"], video["status"], video["format"], video["kept_frames"]) == (
        m["video"]["id"], "ok", "sbs", sum(len(s["frames"]) for s in m["shots"]))


def test_tables_rebuilds_them_from_the_manifests_alone(sample_run, tmp_path):
    _, made = sample_run
    out = tmp_path / "out"
    shutil.copytree(made, out)  # keeps the manifests' times, which the videos table records
    before = _tables(out)
    shutil.rmtree(out / "tables")
    (out / "manifests" / "0000broken000000.json").write_text('{"schema_version": "1", ')
    (out / "manifests" / "0000foreign00000.json").write_text('{"hello": "world"}')
    code, output = run_cli("tables", str(out))
    assert code == 0, output
    assert "0000broken000000.json" in output and "0000foreign00000.json" in output
    assert "tables of 1 videos" in output and "2 manifests skipped" in output
    after = _tables(out)
    for name in NAMES:
        assert after[name].equals(before[name]), name


def test_a_rebuild_in_many_row_groups_has_each_row_once(sample_run, tmp_path, monkeypatch):
    """A large OUT's rebuild writes its rows a group at a time: none twice, none lost."""
    from wsvdcurate.tables import build

    _, made = sample_run
    out = tmp_path / "out"
    shutil.copytree(made, out)
    store = LocalStore(out)
    (m,) = store.manifests()
    for n in range(6):
        copy = m.model_copy(deep=True)
        copy.video.id = f"{n:016x}"
        store.write_manifest(copy)
    monkeypatch.setattr(build, "ROW_GROUP_ROWS", 7)
    monkeypatch.setattr(build, "DICT_ROWS", 5)
    build.rebuild(store)
    frames = pq.read_table(out / "tables" / "frames.parquet")
    keys = list(zip(*(frames.column(c).to_pylist() for c in ("video_id", "shot", "frame")),
                    strict=True))
    assert len(keys) == len(set(keys)) == 7 * sum(len(s.frames) for s in m.shots)
    assert keys == sorted(keys)
    assert pq.ParquetFile(out / "tables" / "frames.parquet").metadata.num_row_groups > 1


def test_a_killed_run_leaves_readable_tables_and_a_rerun_no_duplicates(sample_run, tmp_path):
    """A second video finished by a run killed before its end: its rows are parts, read with
    the compacted tables; the next run compacts them, with one row per video and shot."""
    videos, made = sample_run
    out = tmp_path / "out"
    shutil.copytree(made, out)
    store = LocalStore(out)
    (m,) = store.manifests()
    other = m.model_copy(deep=True)
    other.video.id, other.video.path = "ffff0000ffff0000", "elsewhere/other.mp4"
    store.write_manifest(other)
    write_parts(store, other)
    summary = json.loads(run_cli("inspect", str(out), "--json")[1])
    assert summary["videos"] == 2 and summary["frames"] == 2 * sum(len(s.frames) for s in m.shots)
    lines = run_cli("frames", str(out))[1].splitlines()
    assert {json.loads(line)["video"] for line in lines} == {m.video.id, other.video.id}
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1")
    assert code == 0, output
    assert not (out / "tables" / "parts").exists()
    shots = pq.read_table(out / "tables" / "shots.parquet").to_pylist()
    keys = [(s["video_id"], s["shot"]) for s in shots]
    assert len(keys) == len(set(keys)) == 2 * len(m.shots)
    assert keys == sorted(keys)
    # A manifest the tables lack (copied in, or an older version's) is brought in when they are
    # compacted; one that is gone takes its rows with it.
    (out / "manifests" / f"{other.video.id}.json").unlink()
    third = m.model_copy(deep=True)
    third.video.id = "0000aaaa0000aaaa"
    store.write_manifest(third)
    compact(store)
    assert {v["video_id"] for v in pq.read_table(out / "tables" / "videos.parquet").to_pylist()
            } == {m.video.id, third.video.id}


def test_the_readers_say_how_to_build_missing_tables(run_copy):
    _, out = run_copy
    shutil.rmtree(out / "tables")
    for args in (["inspect", str(out)], ["frames", str(out)],
                 ["inspect", str(out), "--reason", "dark"]):
        code, output = run_cli(*args)
        assert code == 2 and f"wsvdcurate tables {out}" in output, (args, output)


def test_what_if_says_what_the_rerun_does(sample_run, tmp_path):
    """--what-if's shots and frames, against a rerun with those thresholds."""
    videos, made = sample_run
    out = tmp_path / "out"
    shutil.copytree(made, out)
    (before,) = manifests(out).values()
    # A static threshold that drops about half of the accepted shot's frames; the zero-baseline
    # shot (the left view in both halves) is a copy, judged converted unless the origin's
    # threshold is its highest
    static = float(np.median([f["max_flow"] for s in before["shots"] for f in s["frames"]]))
    code, raw = run_cli("inspect", str(out), "--json",
                        "--what-if", "stereo_checks.min_range_px=0",
                        "--what-if", "origin.threshold=1",
                        "--what-if", f"frames.static_max_flow_px={static}")
    assert code == 0, raw
    predicted = json.loads(raw)
    recipe = tmp_path / "what-if.toml"
    recipe.write_text("[stereo_checks]\nmin_range_px = 0.0\n[origin]\nthreshold = 1.0\n"
                      f"[frames]\nstatic_max_flow_px = {static}\n")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe))
    assert code == 0, output
    (after,) = manifests(out).values()

    def accepted(m: dict) -> dict[int, int]:
        return {s["index"]: len(s["frames"]) for s in m["shots"] if s["status"] == "accepted"}

    was, now = accepted(before), accepted(after)
    # The rerun replaced the video's rows: no duplicates, the new verdicts
    shots = pq.read_table(out / "tables" / "shots.parquet").to_pylist()
    assert [(s["shot"], s["status"]) for s in shots] == [
        (s["index"], s["status"]) for s in after["shots"]]
    assert pq.read_table(out / "tables" / "frames.parquet").num_rows == sum(now.values())
    assert predicted["shots_rejected_to_accepted"] == len(now.keys() - was.keys()) == 1
    assert predicted["shots_accepted_to_rejected"] == len(was.keys() - now.keys())
    stayed = was.keys() & now.keys()
    assert predicted["frames_lost"] == sum(was[i] - now[i] for i in stayed) > 0
    assert predicted["shots_to_make"] == 1 and predicted["shots_unknown"] == 0
    text = run_cli("inspect", str(out), "--what-if", "stereo_checks.min_lr_fraction=0.99")[1]
    assert re.search(r"0 rejected now would be accepted, \d+ accepted now would be rejected",
                     text), text


def test_what_if_refuses_what_the_tables_cannot_answer(sample_run):
    _, out = sample_run
    code, output = run_cli("inspect", str(out), "--what-if", "stereo_checks.working_width=320")
    assert code == 2 and "needs a rerun" in output and "stereo_checks.min_lr_fraction" in output


def test_manifests_readme_documents_every_column():
    text = (ROOT / "manifests" / "README.md").read_text()
    for name, columns in COLUMNS.items():
        section = text.split(f"### `{name}`", 1)
        assert len(section) == 2, f"manifests/README.md has no ### `{name}` section"
        body = section[1].split("\n### ", 1)[0]
        for column, kind, _ in columns:
            assert f"| `{column}` | {kind} |" in body or f"| `{column}` | `{kind}` |" in body, (
                name, column)


def test_tables_reader_reads_parts_over_the_compacted_rows(run_copy):
    _, out = run_copy
    store = LocalStore(out)
    (m,) = store.manifests()
    m.shots[0].metrics["lr_fraction"] = 0.123
    store.write_manifest(m)
    write_parts(store, m)  # the video written again, not yet compacted
    shots = Tables(store).read("shots", ["video_id", "shot", "lr_fraction"]).to_pylist()
    assert len(shots) == len(m.shots) and shots[0]["lr_fraction"] == 0.123


def test_tables_an_older_version_wrote_are_read_and_made_again(run_copy):
    """A table without a column this version has (written before it): readers see nulls there,
    and the next compaction makes the tables again from the manifests."""
    _, out = run_copy
    path = out / "tables" / "frames.parquet"
    full = pq.read_table(path)
    pq.write_table(full.drop_columns(["shard", "matched_fraction"]), path)
    frames = Tables(LocalStore(out)).read("frames", ["video_id", "matched_fraction"])
    assert frames.num_rows == full.num_rows
    assert frames.column("matched_fraction").null_count == full.num_rows
    compact(LocalStore(out))
    assert pq.read_table(path).equals(full)


def test_the_checks_map_says_what_the_stages_decide():
    """`stages.checks.SHOT_CHECKS`, which --what-if and the review page work verdicts out from,
    names real recipe settings, and a metric just either side of the default threshold gives
    the stage's reason exactly where the map says it fails."""
    from wsvdcurate.recipe import Recipe
    from wsvdcurate.stages.brightness import check_brightness
    from wsvdcurate.stages.checks import SHOT_CHECKS
    from wsvdcurate.stages.rectify import misaligned_reason
    from wsvdcurate.stages.stereo_checks import stereo_reasons

    recipe = Recipe()
    passing = {"vertical_fraction": 0.0, "disparity_range": 50.0, "lr_fraction": 1.0}
    for check in SHOT_CHECKS:
        threshold = getattr(getattr(recipe, check.section), check.setting)
        if check.enabled:
            section, name = check.enabled.split(".")
            assert isinstance(getattr(getattr(recipe, section), name), bool), check
        for value in (threshold * 0.9 - 1, threshold * 1.1 + 1):
            expected = bool(check.fails(np.array(value), np.array(threshold)))
            if check.section == "stereo_checks":
                codes = [r.code for r in stereo_reasons(passing | {check.metric: value},
                                                        recipe.stereo_checks)]
                assert (check.code in codes) == expected, (check, value, codes)
            elif check.section == "rectify":
                reason = misaligned_reason({check.metric: value}, recipe.rectify)
                assert (reason is not None and reason.code == check.code) == expected, check
            elif check.section == "brightness":
                grey = np.full((8, 8, 3), round(value), np.uint8)
                _, reason = check_brightness(grey, recipe.brightness)
                assert (reason is not None and reason.code == check.code) == expected, check
