"""Resume after kill -9, the run lock, skipping done videos, inspect."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import SERIAL, manifests, run_cli
from fixtures import cuts_video, middlebury_sbs

from wsvdcurate.out import LocalStore

VOLATILE = {"timing"}


def _stable(manifest: dict) -> dict:
    return {k: v for k, v in manifest.items() if k not in VOLATILE}


FINISHED_SHOTS = "*/shot_[0-9][0-9][0-9][0-9].json"
# The runs that are killed and resumed, and the run they must equal, on `small_videos` (resuming
# does not depend on what the units compute): 7.7 CPU s a run, against 11.3 s at full size and
# more with the text model. Their views are half as wide, so a frame's motion is too: the static
# check's threshold is lowered with it, and they keep the frames the full-size clips keep (37).
QUICK = "[text]\nenabled = false\n[frames]\nstride = 2\nstatic_max_flow_px = 3.0\n"


def _snapshot(out: Path) -> dict[Path, tuple[int, int]]:
    """(inode, mtime) of every finished unit's files: each finished shot's cached result and
    frame folder, and the frames each finished chunk of a shot in progress wrote."""
    paths: list[Path] = []
    for result in (out / "cache").glob(FINISHED_SHOTS):
        paths += [result, *(out / "frames" / result.parent.name / result.stem).glob("*")]
    for chunk in (out / "cache").glob("*/shot_*.frames_*.json"):
        for frame in json.loads(chunk.read_text())["value"]["frames"]:
            paths += [out / frame["image"], out / frame["disparity"]]
    return {p.relative_to(out): (p.stat().st_ino, p.stat().st_mtime_ns) for p in paths}


def _children(pid: int) -> list[int]:
    """The processes `pid` started, from any of its threads."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue  # a thread that has just ended
    return found


def _gone(pids: list[int], within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if not any(Path(f"/proc/{p}").exists() for p in pids):
            return True
        time.sleep(0.05)
    return False


def _workers(pid: int) -> list[int]:
    """The pool's worker processes of a run (not multiprocessing's resource tracker)."""
    found = []
    for child in _children(pid):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmdline and b"resource_tracker" not in cmdline:
            found.append(child)
    return found


def _kill_a_worker(process: subprocess.Popen, after: Callable[[], bool],
                   spare: frozenset[int] = frozenset()) -> set[int]:
    """Once `after()`, SIGKILL one worker not in `spare` (as the OOM killer would); returns
    the workers there were."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        workers = set(_workers(process.pid)) - spare
        if workers and after():
            os.kill(min(workers), signal.SIGKILL)
            return workers | spare
        time.sleep(0.01)
    raise AssertionError("no worker to kill")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "wsvdcurate.cli", *args]


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("videos")
    middlebury_sbs(folder / "pan.mp4", frames=20, offset_px=-20.0)
    return folder


@pytest.fixture(scope="module")
def small_videos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The cuts clip and a pan with views of 320x180: the clips that are killed and resumed."""
    folder = tmp_path_factory.mktemp("small_videos")
    cuts_video(folder / "cuts.mp4", size=(320, 180))
    middlebury_sbs(folder / "pan.mp4", frames=20, offset_px=-20.0, size=(320, 180))
    return folder


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """`--recipe` with QUICK, for the runs that are killed and resumed and their reference."""
    recipe = tmp_path_factory.mktemp("recipe") / "quick.toml"
    recipe.write_text(QUICK)
    return "--recipe", str(recipe)


@pytest.fixture(scope="module")
def reference(small_videos: Path, quick: tuple[str, str],
              tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run of `small_videos` in this process."""
    out = tmp_path_factory.mktemp("reference")
    code, output = run_cli("run", str(small_videos), "--out", str(out), "--workers", "1",
                           *quick)
    assert code == 0, output
    return out


@pytest.mark.slow
@SERIAL
def test_killed_run_resumes_to_identical_manifests(small_videos, quick, reference, tmp_path):
    killed = tmp_path / "killed"
    # Killed and resumed in chunks of 4 frames; the reference is unchunked: the same result.
    chunked = ("--workers", "2", "--chunk-frames", "4", *quick)
    process = subprocess.Popen(_cli("run", str(small_videos), "--out", str(killed), *chunked),
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list((killed / "cache").glob(FINISHED_SHOTS)):
        time.sleep(0.05)
    workers = _children(process.pid)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    finished = _snapshot(killed)  # shots whose results were in before the kill
    assert finished
    # The workers die with the run: none goes on writing into OUT beside the resumed run.
    assert workers and _gone(workers, within_s=10), workers
    code, output = run_cli("run", str(small_videos), "--out", str(killed), *chunked)
    assert code == 0, output
    # Nothing finished is redone: each cached shot result and its frames are the same files.
    after = _snapshot(killed)
    assert {p: after.get(p) for p in finished} == finished
    want, got = manifests(reference), manifests(killed)
    assert {k: _stable(v) for k, v in got.items()} == {k: _stable(v) for k, v in want.items()}
    assert not [p for p in killed.rglob("*") if ".tmp" in p.name]
    frames = sorted(p.relative_to(killed) for p in (killed / "frames").rglob("*.exr"))
    assert frames == sorted(p.relative_to(reference) for p in (reference / "frames").rglob("*.exr"))


@pytest.mark.slow
@SERIAL
def test_a_worker_killed_mid_run_costs_nothing(small_videos, quick, reference, tmp_path):
    """The pool is replaced and the units the dead worker took down are run again."""
    out = tmp_path / "out"
    process = subprocess.Popen(_cli("run", str(small_videos), "--out", str(out), "--workers", "2",
                                    "--chunk-frames", "4", *quick),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _kill_a_worker(process, after=lambda: bool(list((out / "cache").glob(FINISHED_SHOTS))))
    output, _ = process.communicate(timeout=300)
    assert process.returncode == 0, output
    assert "a worker died" in output
    want, got = manifests(reference), manifests(out)
    assert {k: _stable(v) for k, v in got.items()} == {k: _stable(v) for k, v in want.items()}


@pytest.mark.slow
@SERIAL
def test_a_unit_that_kills_its_worker_fails_its_video_only(small_videos, quick, tmp_path):
    """Killed again when run alone, a unit is the culprit: its video fails, the rest go on."""
    out = tmp_path / "out"
    process = subprocess.Popen(_cli("run", str(small_videos), "--out", str(out), "--workers", "2",
                                    *quick),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    rerunning = threading.Event()

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            lines.append(line)
            if "took down one at a time" in line:
                rerunning.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    first_pool = _kill_a_worker(process, after=lambda: len(_workers(process.pid)) == 2)
    # Then the worker of the pool that replaces the broken one, which reruns its units alone.
    assert rerunning.wait(120), "".join(lines)
    _kill_a_worker(process, after=lambda: True, spare=frozenset(first_pool))
    process.wait(timeout=300)
    reader.join(timeout=10)
    output = "".join(lines)
    assert process.returncode == 1, output
    found = manifests(out)
    failed = {name: m for name, m in found.items() if m["status"] == "failed"}
    assert len(failed) == 1, output
    (m,) = failed.values()
    assert m["error"]["code"] == "worker_crashed"
    assert "died" in m["error"]["message"] and "--workers 1" in m["error"]["message"]
    assert all(m["status"] == "ok" for name, m in found.items() if name not in failed)


@pytest.mark.slow
def test_finished_video_is_skipped_unless_forced(videos, quick, tmp_path):
    out = tmp_path / "out"
    run = ("run", str(videos / "pan.mp4"), "--out", str(out), "--workers", "1", *quick)
    assert run_cli(*run)[0] == 0
    path = next((out / "manifests").glob("*.json"))
    before = path.stat().st_mtime_ns
    assert run_cli(*run)[0] == 0
    assert path.stat().st_mtime_ns == before
    assert run_cli(*run, "--force")[0] == 0
    assert path.stat().st_mtime_ns != before


def test_second_run_on_same_out_is_refused(videos, tmp_path):
    with LocalStore(tmp_path).run_lock():
        second = subprocess.run(_cli("run", str(videos / "pan.mp4"), "--out", str(tmp_path)),
                                capture_output=True, text=True)
    assert second.returncode == 2
    assert "in use by another wsvdcurate run" in second.stderr
    assert not (tmp_path / "manifests").exists()


@pytest.mark.slow
def test_inspect_counts_reasons(cuts_run):
    out, _ = cuts_run
    code, text = run_cli("inspect", str(out))
    assert code == 0
    assert "dark 1" in text and "text 1" in text and "disparity_range 1" in text
    code, raw = run_cli("inspect", str(out), "--json")
    summary = json.loads(raw)
    assert summary["by_status"] == {"ok": 1}
    assert summary["reasons"] == {"dark": 1, "text": 1, "disparity_range": 1}
    assert summary["per_video"][0]["accepted"] == 2
    # One video in detail: each shot's verdict, with the measured value and the threshold.
    code, text = run_cli("inspect", str(out), "--video", "cuts.mp4")
    assert code == 0, text
    lines = text.splitlines()
    assert lines[1] == "status: ok" and lines[2].startswith("format: sbs")
    assert sum("accepted" in line and "frames kept" in line for line in lines) == 2
    (dark,) = [line for line in lines if " dark (brightness): " in line]
    assert "< 20" in dark
    video_id = summary["per_video"][0]["id"]
    code, raw = run_cli("inspect", str(out), "--video", video_id[:6], "--json")
    assert code == 0 and json.loads(raw)["video"]["id"] == video_id
    code, text = run_cli("inspect", str(out), "--video", "nothing.mp4")
    assert code == 2 and "no video match" in text
    assert run_cli("inspect", str(out), "--video", "cuts")[1] == run_cli(
        "inspect", str(out), "--video", "cuts.mp4")[1]
    # One reason across the dataset: each rejected shot with its value and threshold.
    code, raw = run_cli("inspect", str(out), "--reason", "dark", "--json")
    (row,) = json.loads(raw)
    assert code == 0 and row["video"] == video_id and row["threshold"] == 20
    assert row["value"] < 20 and row["frames"][1] > row["frames"][0]
    code, text = run_cli("inspect", str(out), "--reason", "static")
    assert code == 0 and "no video or shot was rejected for static" in text


def test_inspect_reason_lists_the_nearest_misses_first(tmp_path):
    """A threshold's near misses come first, whichever side of it failing lies."""
    from wsvdcurate.inspect import reason_rows
    from wsvdcurate.manifest import Manifest, Reason, Shot, VideoInfo
    from wsvdcurate.out import LocalStore
    from wsvdcurate.tables import Tables, write_parts

    def shot(index: int, value: float) -> Shot:
        return Shot(index=index, start_frame=10 * index, end_frame=10 * index + 10,
                    status="rejected", reasons=[Reason(
                        code="lr_consistency", stage="stereo_checks", value=value,
                        threshold=0.7, message="")])

    m = Manifest(video=VideoInfo(path="v.mp4", id="abc", sha256="", size_bytes=1),
                 status="ok", recipe_hash="", tool_version="test",
                 shots=[shot(0, 0.2), shot(1, 0.69), shot(2, 0.5)])
    store = LocalStore(tmp_path)
    store.write_manifest(m)
    write_parts(store, m)
    rows = reason_rows(Tables(store), "lr_consistency")
    assert [r["shot"] for r in rows] == [1, 2, 0]
    assert rows[0]["margin"] == pytest.approx(0.01 / 0.7)
    assert rows[0]["frames"] == [10, 20] and rows[0]["path"] == "v.mp4"
    assert reason_rows(Tables(store), "dark") == []


@pytest.mark.slow
def test_progress_lines_count_videos_shots_and_source_frames(cuts_run):
    out, output = cuts_run
    (m,) = manifests(out).values()
    total = m["video"]["frame_count"]
    kept = sum(len(s["frames"]) for s in m["shots"])
    shots = len(m["shots"])
    assert (f"progress: videos 1/1, shots {shots}/{shots}, frames {total}/{total}"
            in output), output
    assert f"kept {kept}, ETA 0:00:00" in output


def test_progress_eta_from_source_frames(capsys):
    from wsvdcurate.progress import Progress

    now = [100.0]
    with Progress(live=False, log_every_s=0, clock=lambda: now[0]) as progress:
        progress.update("videos_total", 2)
        progress.update("frames_total", 300)
        progress.update("frames_total", 100)
        assert progress.eta_s() is None
        progress.update("shots_total", 4)
        now[0] += 10.0  # 100 of 400 source frames in 10 s: 300 left at 10 frames/s
        progress.update("shot_done", 1, frames=100, kept=90)
        assert progress.eta_s() == pytest.approx(30.0)
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "videos 0/2, shots 1/4, frames 100/400 (10.0/s), kept 90, ETA 0:00:30" in line


@pytest.mark.slow
def test_chunked_frames_equal_one_unit_per_shot(videos, tmp_path):
    """Chunks of 3 frames with a stride of 2 (chunks and stride out of step) give the shot that
    one unit would: the same kept frames, metrics and static count."""
    recipe = tmp_path / "stride.toml"
    recipe.write_text("[frames]\nstride = 2\n[text]\nenabled = false\n")
    runs = {}
    for chunk in ("3", "1000"):
        out = tmp_path / chunk
        code, output = run_cli("run", str(videos / "pan.mp4"), "--out", str(out), "--workers",
                               "1", "--recipe", str(recipe), "--chunk-frames", chunk)
        assert code == 0, output
        (runs[chunk],) = (_stable(m) for m in manifests(out).values())
    assert runs["3"] == runs["1000"]
    (shot,) = runs["3"]["shots"]
    assert shot["status"] == "accepted"
    kept = [f["frame"] for f in shot["frames"]]
    assert set(kept) <= set(range(0, 19, 2)) and len(kept) >= 8  # every 2nd; 19 has no next
    assert shot["metrics"]["frames_kept"] + shot["metrics"]["frames_static"] == 10


@pytest.mark.slow
def test_a_dataset_grows_run_by_run_and_drops_replaced_content(tmp_path):
    """Two runs into one OUT with different inputs: the index and inspect hold both. A file
    whose content then changes (re-downloaded, re-encoded) is redone, and the results of its old
    content (manifest, frames, cache) are removed, not counted beside the new ones."""
    import skimage.data as skdata
    from fixtures import mono_video

    first, second, out = tmp_path / "first", tmp_path / "second", tmp_path / "out"
    recipe = tmp_path / "r.toml"
    recipe.write_text("[text]\nenabled = false\n[frames]\nstride = 5\n")
    middlebury_sbs(first / "clip.mp4", frames=12)
    mono_video(second / "mono.mp4", skdata.coffee(), frames=12, size=(320, 180))
    for folder in (first, second):
        code, output = run_cli("run", str(folder), "--out", str(out), "--workers", "1",
                               "--recipe", str(recipe))
        assert code == 0, output
    index = {Path(r["path"]).name: r for r in json.loads((out / "index.json").read_text())}
    assert set(index) == {"clip.mp4", "mono.mp4"}
    old_id = index["clip.mp4"]["id"]
    assert list((out / "frames" / old_id).rglob("*.exr"))
    summary = json.loads(run_cli("inspect", str(out), "--json")[1])
    assert summary["videos"] == 2

    middlebury_sbs(first / "clip.mp4", frames=12, offset_px=-20.0)  # new content, same path
    code, output = run_cli("run", str(first), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe))
    assert code == 0, output
    index = {Path(r["path"]).name: r for r in json.loads((out / "index.json").read_text())}
    new_id = index["clip.mp4"]["id"]
    assert new_id != old_id and set(index) == {"clip.mp4", "mono.mp4"}
    assert sorted(p.stem for p in (out / "manifests").glob("*.json")) == sorted(
        [new_id, index["mono.mp4"]["id"]])
    assert not (out / "frames" / old_id).exists() and not (out / "cache" / old_id).exists()
    assert list((out / "frames" / new_id).rglob("*.exr"))
    assert json.loads(run_cli("inspect", str(out), "--json")[1])["videos"] == 2


@pytest.mark.slow
@SERIAL
@pytest.mark.parametrize(("signum", "group"), [(signal.SIGINT, True), (signal.SIGTERM, False)],
                         ids=["ctrl-c on a terminal", "sigterm"])
def test_interrupted_run_stops_at_once_and_resumes(small_videos, quick, reference, tmp_path,
                                                   signum, group):
    """Ctrl-C (SIGINT to the whole process group, workers included) or SIGTERM: the run stops
    without waiting for the units in flight, says how to resume, exits 128 + the signal, and
    fails no video for it; the rerun finishes as an uninterrupted run would."""
    out = tmp_path / "out"
    process = subprocess.Popen(_cli("run", str(small_videos), "--out", str(out), "--workers", "2",
                                    "--chunk-frames", "4", *quick),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list((out / "cache").glob("*/*.check.json")):
        time.sleep(0.05)
    workers = _workers(process.pid)
    assert workers, "no worker started"
    (os.killpg if group else os.kill)(process.pid, signum)
    output, _ = process.communicate(timeout=15)
    assert process.returncode == 128 + signum, output
    assert "interrupted" in output and "run the same command again to resume" in output
    assert _gone(workers, within_s=5)
    assert all(m["status"] != "failed" for m in manifests(out).values())
    code, output = run_cli("run", str(small_videos), "--out", str(out), "--workers", "2", *quick)
    assert code == 0, output
    want, got = manifests(reference), manifests(out)
    assert {k: _stable(v) for k, v in got.items()} == {k: _stable(v) for k, v in want.items()}


@pytest.mark.slow
def test_a_long_decode_pass_reports_how_far_it_is(tmp_path, monkeypatch):
    """The decode pass of one video holds its shots back: the run logs where it is (here every
    poll; by default every 30 s), from the worker's progress file."""
    import re

    import skimage.data as skdata
    from fixtures import mono_video

    from wsvdcurate.run import schedule, watch

    monkeypatch.setattr(schedule, "POLL_S", 0.02)
    monkeypatch.setattr(watch, "PROGRESS_LOG_S", 0.0)
    mono_video(tmp_path / "v" / "long.mp4", skdata.coffee(), frames=300, size=(320, 180))
    recipe = tmp_path / "quick.toml"
    recipe.write_text(QUICK)  # the pass alone: its worker loads no text model first
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "2", "--recipe", str(recipe))
    assert code == 0, output
    seen = [int(n) for n in re.findall(r"long\.mp4: decode pass at frame (\d+) of 300", output)]
    assert seen and all(n % 100 == 0 and 0 < n <= 300 for n in seen), output
    assert not list((tmp_path / "o" / "cache").rglob("analysis.progress"))


def test_a_changed_model_file_redoes_what_it_made_and_only_that(tmp_path):
    """A model's path says nothing of its weights: the cache keys hash the file. The static
    check's flow (a frame's motion) decides which frames are kept, not the format or the checks."""
    from wsvdcurate.recipe import Recipe
    from wsvdcurate.run.keys import Keys

    model = tmp_path / "flow.onnx"
    model.write_bytes(b"weights, first version")

    def keys(**frames: object) -> Keys:
        return Keys.of(Recipe.model_validate({"frames": frames}))

    dis, onnx = keys(), keys(temporal_flow={"backend": f"onnx:{model}"})
    assert (onnx.analysis, onnx.checks) == (dis.analysis, dis.checks)
    assert onnx.shots != dis.shots
    model.write_bytes(b"weights, second version")
    retrained = keys(temporal_flow={"backend": f"onnx:{model}"})
    assert (retrained.analysis, retrained.checks) == (onnx.analysis, onnx.checks)
    assert retrained.shots != onnx.shots and retrained.video == retrained.shots
    assert keys() == dis  # a recipe without a model file keeps its keys
