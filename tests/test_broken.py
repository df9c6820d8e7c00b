"""Broken inputs fail with a clear error in their manifest; the run goes on with the others."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import manifests, run_cli
from fixtures import middlebury_sbs


@pytest.fixture(scope="module")
def broken_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, str, dict[str, dict]]:
    videos = tmp_path_factory.mktemp("broken")
    good = middlebury_sbs(videos / "good.mp4", frames=12)
    (videos / "empty.mp4").write_bytes(b"")
    (videos / "notes.mp4").write_text("this is a text file, not a video\n" * 20)
    data = good.read_bytes()
    (videos / "truncated.mp4").write_bytes(data[: len(data) // 3])
    (videos / "random.mkv").write_bytes(os.urandom(50_000))
    (videos / "README.txt").write_text("not a video, and not named like one: ignored")
    (videos / "copy_of_good.mp4").write_bytes(data)
    damaged = bytearray(middlebury_sbs(videos.parent / "for_damage.mp4", frames=30).read_bytes())
    third = len(damaged) // 3
    damaged[third : 2 * third] = os.urandom(third)  # garbage in the middle of the stream
    (videos / "damaged_middle.mp4").write_bytes(bytes(damaged))
    (videos / "x ..; rm -rf ~ ünïcode 'quoted'.mp4").write_bytes(data[: len(data) // 2])
    out = tmp_path_factory.mktemp("out")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--log-level", "warning", "--recipe", str(_no_text(videos.parent)))
    return code, output, manifests(out)


def _no_text(folder: Path) -> Path:
    recipe = folder / "no_text.toml"
    recipe.write_text("[text]\nenabled = false\n")
    return recipe


@pytest.mark.slow
@pytest.mark.parametrize(("name", "code", "words"), [
    ("empty.mp4", "empty_file", "empty"),
    ("notes.mp4", "not_a_video", "not a video"),
    ("truncated.mp4", "not_a_video", "truncated"),
    ("random.mkv", "not_a_video", "not a video"),
    ("damaged_middle.mp4", "decode_error", "fails to decode at frame"),
])
def test_broken_file_fails_with_code_and_message(broken_run, name, code, words):
    _, _, found = broken_run
    m = found[name]
    assert m["status"] == "failed"
    assert m["error"]["code"] == code
    assert words in m["error"]["message"]
    assert m["shots"] == []


@pytest.mark.slow
def test_run_goes_on_and_exit_status_says_some_failed(broken_run):
    exit_code, output, found = broken_run
    assert exit_code == 1, output
    good = found.get("good.mp4") or found["copy_of_good.mp4"]
    assert good["status"] == "ok"
    assert good["format"]["label"] == "sbs"
    assert "README.txt" not in found
    # The run ends with what failed and why, even at --log-level warning.
    failures = [line for line in output.splitlines() if line.startswith("failed: ")]
    assert len(failures) == sum(m["status"] == "failed" for m in found.values()) >= 6
    assert any("empty.mp4: empty_file: " in line for line in failures), failures


@pytest.mark.slow
def test_duplicate_content_is_processed_once_and_recorded(broken_run):
    _, _, found = broken_run
    names = {"good.mp4", "copy_of_good.mp4"}
    (kept,) = names & found.keys()
    (duplicate,) = names - {kept}
    assert [Path(p).name for p in found[kept]["video"]["duplicates"]] == [duplicate]


def test_help_documents_exit_status():
    code, output = run_cli("run", "--help")
    assert code == 0
    assert "Exit status" in output and "failed" in output


@pytest.mark.slow
def test_nothing_is_written_outside_out_whatever_the_names(broken_run, tmp_path):
    _, _, found = broken_run
    odd = found["x ..; rm -rf ~ ünïcode 'quoted'.mp4"]
    assert odd["status"] == "failed"
    folder = Path(odd["video"]["path"]).parent
    inputs = {"empty.mp4", "notes.mp4", "truncated.mp4", "random.mkv", "README.txt",
              "copy_of_good.mp4", "good.mp4", "damaged_middle.mp4", Path(odd["video"]["path"]).name}
    assert {p.name for p in folder.iterdir()} == inputs


def _without_dac_override() -> None:
    """In the child, before exec: drop root's power to read any file whatever its mode.

    Removing CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from the bounding set keeps them out of
    the executed program too, so a file of mode 000 gives it EACCES like any user.
    """
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    pr_capbset_drop, cap_dac_override, cap_dac_read_search = 24, 1, 2
    for cap in (cap_dac_override, cap_dac_read_search):
        if libc.prctl(pr_capbset_drop, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


@pytest.mark.slow
def test_unreadable_file_fails_and_the_run_goes_on(tmp_path):
    """A file without read permission: `unreadable`, and the other video is still processed.

    Root reads any file whatever its mode, so as root the run is made without that privilege.
    """
    import subprocess
    import sys

    from fixtures import mono_video
    from skimage import data

    videos, out = tmp_path / "videos", tmp_path / "out"
    mono_video(videos / "fine.mp4", data.astronaut(), frames=8, size=(320, 180))
    secret = mono_video(videos / "secret.mp4", data.coffee(), frames=8, size=(320, 180))
    secret.chmod(0)
    args = ["run", str(videos), "--out", str(out), "--workers", "1", "--log-level", "warning"]
    if os.geteuid() != 0:
        code, output = run_cli(*args)
    else:
        try:
            done = subprocess.run([sys.executable, "-m", "wsvdcurate.cli", *args],
                                  preexec_fn=_without_dac_override, capture_output=True,
                                  text=True, timeout=300, check=False)
        except subprocess.SubprocessError as exc:  # a container that forbids dropping caps
            pytest.skip(f"cannot drop root's file-access privilege here: {exc}")
        code, output = done.returncode, done.stdout + done.stderr
    found = manifests(out)
    assert code == 1, output
    m = found["secret.mp4"]
    assert m["status"] == "failed"
    assert m["error"]["code"] == "unreadable"
    assert "permission denied" in m["error"]["message"].lower()
    assert found["fine.mp4"]["status"] == "rejected"  # mono: processed, not stereo


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["1", "2"])  # in this process, and back from a worker
def test_output_that_cannot_be_written_fails_the_video_and_a_rerun_retries_it(tmp_path, workers):
    """A file where the frames folder should be: `write_error` naming it; once it is gone, the
    rerun tries the failed video again (a video that failed is never skipped as done)."""
    videos, out = tmp_path / "videos", tmp_path / "out"
    middlebury_sbs(videos / "pan.mp4", frames=8)
    out.mkdir()
    (out / "frames").write_text("in the way")
    args = ["run", str(videos), "--out", str(out), "--workers", workers, "--log-level",
            "warning", "--recipe", str(_no_text(tmp_path))]
    code, output = run_cli(*args)
    assert code == 1, output
    (m,) = manifests(out).values()
    assert m["status"] == "failed" and m["error"]["code"] == "write_error"
    assert str(out / "frames") in m["error"]["message"] and "rerun" in m["error"]["message"]
    assert "free space or fix the output folder" in m["error"]["message"]
    (out / "frames").unlink()
    code, output = run_cli(*args)
    assert code == 0, output
    (m,) = manifests(out).values()
    assert m["status"] == "ok" and m["shots"][0]["frames"]


@pytest.mark.parametrize(("backend", "words"), [
    ("onnx:/nowhere/raft.onnx", "ONNX flow model not found"),
    ("raft", "unknown flow backend 'raft'"),
])
def test_unusable_flow_backend_stops_the_run_before_any_video(tmp_path, backend, words):
    """A recipe error, not a failure per video: exit 2, the reason, nothing written."""
    middlebury_sbs(tmp_path / "videos" / "pan.mp4", frames=4)
    recipe = tmp_path / "flow.toml"
    recipe.write_text(f'[flow]\nbackend = "{backend}"\n')
    out = tmp_path / "out"
    code, output = run_cli("run", str(tmp_path / "videos"), "--out", str(out), "--recipe",
                           str(recipe))
    assert code == 2, output
    assert "[flow] cannot be used" in output and words in output
    assert not out.exists()


@pytest.mark.slow
def test_broken_inputs_fail_the_same_in_worker_processes(tmp_path):
    """The default is a pool of workers: errors come back from them with their codes."""
    videos = tmp_path / "videos"
    damaged = bytearray(middlebury_sbs(tmp_path / "for_damage.mp4", frames=30).read_bytes())
    third = len(damaged) // 3
    damaged[third : 2 * third] = os.urandom(third)
    videos.mkdir()
    (videos / "damaged_middle.mp4").write_bytes(bytes(damaged))
    (videos / "random.mkv").write_bytes(os.urandom(50_000))
    middlebury_sbs(videos / "good.mp4", frames=8)
    out = tmp_path / "out"
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "2",
                           "--log-level", "warning", "--recipe", str(_no_text(tmp_path)))
    assert code == 1, output
    found = manifests(out)
    assert found["damaged_middle.mp4"]["error"]["code"] == "decode_error"
    assert found["random.mkv"]["error"]["code"] == "not_a_video"
    assert found["good.mp4"]["status"] == "ok"
    assert "a worker died" not in output


def test_a_folder_yields_its_videos_not_its_photos_or_text(tmp_path, shared):
    """What FFmpeg can open is not all video: its image2 demuxer reads a JPEG or MPO stereo
    photo as a one-frame clip, and its tty demuxer renders a text file as ANSI art. Inside a
    folder only moving video is taken, named like one or not."""
    from wsvdcurate.ingest import discover

    for name in ("opencv_aloe_via_xytong/aloeL.jpg", "pillow/sugarshack.mpo",
                 "faldoi_sintel/clean_alley_1/frame_0001.png",
                 "pyscenedetect_resources/LICENSE-PySceneDetect-Resources.txt"):
        (tmp_path / Path(name).name).write_bytes((shared / name).read_bytes())
    (tmp_path / "notes").write_text("a long text file without an extension\n" * 200)
    (tmp_path / "recording").write_bytes(
        (shared / "pyscenedetect_resources" / "counter.mp4").read_bytes())  # no extension
    middlebury_sbs(tmp_path / "clip.mp4", frames=4)
    assert [p.name for p in discover([tmp_path])] == ["clip.mp4", "recording"]
    # An output folder among the inputs is not searched (nor its frames probed).
    middlebury_sbs(tmp_path / "out" / "frames" / "not_an_input.mp4", frames=4)
    assert [p.name for p in discover([tmp_path], exclude=tmp_path / "out")] == [
        "clip.mp4", "recording"]


@pytest.mark.slow
def test_a_rerun_hashes_only_the_inputs_that_changed(tmp_path, monkeypatch):
    """Content hashes (the video ids) are kept by path, size, mtime and inode: a rerun reads
    no unchanged input again; a changed one, or --force, is hashed anew."""
    import wsvdcurate.ingest as ingest

    hashed: list[str] = []
    real = ingest.sha256_file
    monkeypatch.setattr(ingest, "sha256_file", lambda path: hashed.append(path.name) or real(path))
    videos, out = tmp_path / "videos", tmp_path / "out"
    for name in ("a.mp4", "b.mp4"):
        middlebury_sbs(videos / name, frames=4, offset_px=-10.0 if name == "a.mp4" else 0.0)
    args = ("run", str(videos), "--out", str(out), "--workers", "1", "--recipe",
            str(_no_text(tmp_path)))
    assert run_cli(*args)[0] == 0 and sorted(hashed) == ["a.mp4", "b.mp4"]
    ids = {name: m["video"]["id"] for name, m in manifests(out).items()}
    hashed.clear()
    assert run_cli(*args)[0] == 0 and hashed == []
    middlebury_sbs(videos / "b.mp4", frames=5)  # new content
    assert run_cli(*args)[0] == 0 and hashed == ["b.mp4"]
    now = {name: m["video"]["id"] for name, m in manifests(out).items()}
    assert now["a.mp4"] == ids["a.mp4"] and now["b.mp4"] != ids["b.mp4"]
    hashed.clear()
    assert run_cli(*args, "--force")[0] == 0 and sorted(hashed) == ["a.mp4", "b.mp4"]
