"""Inputs and OUT on object storage (s3:// through s3fs against moto's server on 127.0.0.1, and
memory://): a run on the store gives what a local run gives, byte for byte; a rerun resumes from
the cache on the store; every reader takes an OUT URL; credentials are never written; a store
that cannot be used stops the command with exit 2 and one line that says why."""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
from pathlib import Path

import fsspec
import pytest
from conftest import SAMPLE, run_cli
from object_store import CREDENTIALS, clear_s3fs_instances, s3_server

from wsvdcurate.outputs import read_exr

BUCKET = "wsvd-test"


@pytest.fixture(scope="module")
def s3():
    with s3_server() as server:
        fsspec.filesystem("s3").mkdir(BUCKET)
        yield server


@pytest.fixture(scope="module")
def local_run(sample_run) -> tuple[Path, Path]:
    """The embedded sample run locally (the session's `sample_run`): the reference."""
    return sample_run


@pytest.fixture(scope="module")
def s3_run(s3, local_run) -> tuple[str, str]:
    """The same video under a nested prefix of the bucket, run into an OUT on the bucket, the
    endpoint and credentials given by --storage-options only (none in the environment)."""
    videos, _ = local_run
    fs = fsspec.filesystem("s3")
    fs.put_file(str(videos / SAMPLE), f"{BUCKET}/videos/nested/sample.mp4")
    fs.pipe_file(f"{BUCKET}/videos/notes.txt", b"not a video")
    options = json.dumps({"endpoint_url": s3.endpoint, "key": CREDENTIALS["AWS_ACCESS_KEY_ID"],
                          "secret": CREDENTIALS["AWS_SECRET_ACCESS_KEY"]})
    saved = {k: os.environ.pop(k) for k in ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID",
                                            "AWS_SECRET_ACCESS_KEY")}
    clear_s3fs_instances()
    s3.bytes_sent.clear()
    try:
        code, output = run_cli("run", f"s3://{BUCKET}/videos/", "--out", f"s3://{BUCKET}/ds",
                               "--workers", "1", "--storage-options", options)
    finally:
        os.environ.update(saved)
        clear_s3fs_instances()
    assert code == 0, output
    assert CREDENTIALS["AWS_SECRET_ACCESS_KEY"] not in output
    read = s3.bytes_sent[f"/{BUCKET}/videos/nested/sample.mp4"]
    return f"s3://{BUCKET}/ds", output, read / (videos / SAMPLE).stat().st_size


def _objects(fs: fsspec.AbstractFileSystem, root: str) -> dict[str, bytes]:
    root = root.rstrip("/")
    return {key[len(root) + 1:]: fs.cat_file(key) for key in fs.find(root)}


def _local_files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*")
            if p.is_file()}


def _exr_content(data: bytes, folder: Path) -> tuple[dict, dict]:
    (folder / "x.exr").write_bytes(data)
    channels, attributes = read_exr(folder / "x.exr")
    attributes.pop("DateTime", None)
    return {k: v.tobytes() for k, v in channels.items()}, attributes


def test_a_run_on_the_store_writes_what_a_local_run_writes(s3_run, local_run, tmp_path):
    _, local_out = local_run
    stored = _objects(fsspec.filesystem("s3"), f"{BUCKET}/ds")
    local = _local_files(local_out)
    assert ".wsvdcurate.lock" not in stored  # the run's lock object went with the run
    local.pop(".wsvdcurate.lock", None)
    assert sorted(stored) == sorted(local)
    images = [k for k in local if k.startswith("frames/") and k.endswith(".jpg")]
    assert images and all(stored[k] == local[k] for k in images)  # bit for bit
    for key in (k for k in local if k.endswith(".exr")):  # the same but for the time written
        assert _exr_content(stored[key], tmp_path) == _exr_content(local[key], tmp_path)
    (video_id,) = [k.split("/")[1].removesuffix(".json") for k in local
                   if k.startswith("manifests/")]
    ours = json.loads(stored[f"manifests/{video_id}.json"])
    theirs = json.loads(local[f"manifests/{video_id}.json"])
    assert ours["video"].pop("path") == f"s3://{BUCKET}/videos/nested/sample.mp4"
    theirs["video"].pop("path")
    for m in (ours, theirs):
        m.pop("created", None), m.pop("elapsed_s", None), m.pop("timing", None)
    assert ours["shots"] == theirs["shots"] and ours["format"] == theirs["format"]
    secret = CREDENTIALS["AWS_SECRET_ACCESS_KEY"].encode()
    assert not any(secret in data for data in stored.values())


def test_a_run_reads_its_input_object_about_once(s3_run):
    """The hash, the decode pass and the checks' and chunks' seeks share one read of the object
    (its scratch copy on this machine): the server sends its bytes once."""
    _, _, read = s3_run
    assert 0.99 < read <= 1.5


def test_a_rerun_resumes_from_the_cache_on_the_store(s3, s3_run):
    s3.bytes_sent.clear()
    code, output = run_cli("run", f"s3://{BUCKET}/videos/", "--out", s3_run[0], "--workers", "1")
    assert code == 0, output
    assert "done before" in output
    read = sum(n for path, n in s3.bytes_sent.items() if "/videos/" in path)
    assert read == 0  # the hash is known by the object's size and ETag: nothing is read


def test_every_reader_takes_an_out_url(s3_run, local_run, tmp_path):
    out = s3_run[0]
    _, local_out = local_run
    code, output = run_cli("inspect", out)
    assert code == 0 and "1 videos" in output, output
    code, output = run_cli("frames", out, "--absolute")
    assert code == 0, output
    rows = [json.loads(line) for line in output.splitlines()]
    assert rows and all(r["image"].startswith(f"{out}/frames/") for r in rows)
    code, local_rows = run_cli("frames", str(local_out))
    code, ours = run_cli("frames", out)
    strip = [{k: v for k, v in json.loads(line).items() if k != "source"}
             for text in (ours, local_rows) for line in text.splitlines()]
    assert strip[:len(rows)] == strip[len(rows):]
    code, output = run_cli("export", out, "--webdataset", str(tmp_path / "shards"))
    assert code == 0 and "samples in 1 shards" in output, output
    code, output = run_cli("review", out, "--page-dir", str(tmp_path / "page"))
    assert code == 0, output
    assert (tmp_path / "page" / "index.html").is_file()
    assert list((tmp_path / "page" / "thumbs").rglob("*.jpg"))
    assert [p.name for p in (tmp_path / "page" / "shots").iterdir()] == ["page-0000.js"]
    assert '"p":"ld' in (tmp_path / "page" / "shots" / "page-0000.js").read_text()  # pictures
    code, output = run_cli("override", out, "sample.mp4", "--shot", "0", "--reject")
    assert code == 0 and f"{out}/overrides.json" in output, output


def test_memory_out_resumes_from_its_cache(local_run):
    """A local OUT copied onto memory:// is an OUT there: a run of the same inputs into it
    reuses everything (the hashes, the manifests), and the readers read it."""
    videos, local_out = local_run
    fs = fsspec.filesystem("memory")
    for key, data in _local_files(local_out).items():
        fs.pipe_file(f"/copy/ds/{key}", data)
    code, output = run_cli("run", str(videos), "--out", "memory://copy/ds", "--workers", "1")
    assert code == 0 and "done before" in output, output
    code, output = run_cli("inspect", "memory://copy/ds", "--json")
    assert code == 0 and json.loads(output)["videos"] == 1, output
    fs.rm("/copy", recursive=True)


def _error_line(code: int, output: str) -> str:
    assert code == 2, output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in output, output
    return lines[0]


def test_a_store_that_cannot_be_used_is_named_with_what_to_check(s3, local_run, monkeypatch):
    videos, _ = local_run
    line = _error_line(*run_cli("run", "s3://no-such-bucket/videos/", "--out",
                                f"s3://{BUCKET}/other", "--workers", "1"))
    assert "s3://no-such-bucket/videos/" in line and "does not exist" in line
    line = _error_line(*run_cli("run", f"s3://{BUCKET}/empty/", "--out",
                                f"s3://{BUCKET}/other", "--workers", "1"))
    assert "no videos under" in line
    line = _error_line(*run_cli("run", str(videos), "--out", "s3://no-such-bucket/ds"))
    assert "bucket 'no-such-bucket' does not exist" in line and s3.endpoint in line
    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        closed = f"http://127.0.0.1:{sock.getsockname()[1]}"
    monkeypatch.setenv("AWS_ENDPOINT_URL", closed)
    clear_s3fs_instances()
    line = _error_line(*run_cli("inspect", f"s3://{BUCKET}/ds"))
    assert f"cannot reach the store of s3://{BUCKET}/ds at {closed}" in line
    assert "AWS_ENDPOINT_URL" in line
    assert CREDENTIALS["AWS_SECRET_ACCESS_KEY"] not in line
    code, output = run_cli("inspect", "memory://x", "--storage-options", "[1]")
    assert code == 2 and "--storage-options must be a JSON object" in output
    clear_s3fs_instances()


# ------------------------------------------------------------------ frames packed in shards

@pytest.fixture(scope="module")
def shards_run(local_run, tmp_path_factory) -> Path:
    """The same video run with `[output] frames = "shards"` into a local OUT."""
    videos, files_out = local_run
    root = tmp_path_factory.mktemp("shards")
    (root / "shards.toml").write_text('[output]\nframes = "shards"\n')
    shutil.copytree(files_out / "cache", root / "out" / "cache")  # the pass and checks: reused
    code, output = run_cli("run", str(videos), "--out", str(root / "out"), "--workers", "1",
                           "--recipe", str(root / "shards.toml"))
    assert code == 0, output
    return root / "out"


def _kept(out: Path) -> list[dict]:
    (path,) = (out / "manifests").glob("*.json")
    return [f for s in json.loads(path.read_text())["shots"] for f in s["frames"]]


def test_shards_hold_the_frames_the_files_layout_writes(shards_run, local_run, tmp_path):
    import webdataset

    _, files_out = local_run
    files, shards = _kept(files_out), _kept(shards_run)
    assert [f["frame"] for f in shards] == [f["frame"] for f in files]
    tars = sorted(shards_run.glob("frames/*/shot_*/*.tar"))
    assert tars and not list(shards_run.glob("frames/*/shot_*/*.jpg"))
    assert all("#" in f["image"] and f["image"].split("#")[0].endswith(".tar") for f in shards)
    samples = list(webdataset.WebDataset([str(t) for t in tars], shardshuffle=False))
    assert [int(s["__key__"]) for s in samples] == [f["frame"] for f in files]
    for sample, kept in zip(samples, files, strict=True):
        assert sorted(k for k in sample if not k.startswith("__")) == ["exr", "jpg", "json"]
        assert sample["jpg"] == (files_out / kept["image"]).read_bytes()
        assert (_exr_content(sample["exr"], tmp_path)
                == _exr_content((files_out / kept["disparity"]).read_bytes(), tmp_path))
        entry = json.loads(sample["json"])
        assert entry["frame"] == kept["frame"] and entry["valid_fraction"] == kept[
            "valid_fraction"]


def test_every_reader_reads_shards_locally_and_on_a_store(shards_run, local_run, tmp_path):
    from wsvdcurate.train import WSVDDataset

    _, files_out = local_run
    code, output = run_cli("run", str(local_run[0]), "--out", str(shards_run), "--workers", "1",
                           "--recipe", str(shards_run.parent / "shards.toml"))
    assert code == 0 and "done before" in output, output  # the members are found
    fs = fsspec.filesystem("memory")
    for key, data in _local_files(shards_run).items():
        fs.pipe_file(f"/shards/ds/{key}", data)
    exported = {}
    for name, out in (("files", str(files_out)), ("local", str(shards_run)),
                      ("store", "memory://shards/ds")):
        code, output = run_cli("frames", out)
        assert code == 0, output
        rows = [json.loads(line) for line in output.splitlines()]
        assert rows and all(("#" in r["image"]) == (name != "files") for r in rows)
        # A line names the shard, and the member within it
        assert all(r["shard"] is None if name == "files" else
                   r["shard"].endswith(".tar") and r["image"].startswith(r["shard"] + "#")
                   for r in rows)
        code, output = run_cli("export", out, "--webdataset", str(tmp_path / name))
        assert code == 0, output
        exported[name] = _tar_payloads(tmp_path / name)
        item = WSVDDataset(out)[0]
        assert item["disparity"].shape[1:] == item["image"].shape[1:]
    assert exported["files"] == exported["local"] == exported["store"]
    code, output = run_cli("review", "memory://shards/ds", "--page-dir", str(tmp_path / "page"))
    assert code == 0 and (tmp_path / "page" / "index.html").is_file(), output
    fs.rm("/shards", recursive=True)


def _tar_payloads(folder: Path) -> dict[str, bytes]:
    """Each member of an export's shards but the JSON (which names the files it came from)."""
    import tarfile

    found = {}
    for path in sorted(folder.glob("*.tar")):
        with tarfile.open(path) as tar:
            for member in tar:
                if not member.name.endswith(".json"):
                    found[member.name] = tar.extractfile(member).read()
    return found


# ------------------------------------------------------------------ the lock, and faults

def test_a_second_run_on_a_store_out_is_refused_by_its_conditional_put(s3, s3_run,
                                                                       monkeypatch):
    import subprocess
    import threading

    from wsvdcurate.out import RUN_LOCK, open_existing
    from wsvdcurate.out import remote as objectstore

    out = s3_run[0]
    store = open_existing(out)
    args = ("run", f"s3://{BUCKET}/videos/", "--out", out, "--workers", "1")
    fs, lock = fsspec.filesystem("s3"), f"{BUCKET}/ds/{RUN_LOCK}"
    monkeypatch.setattr(objectstore, "LOCK_REFRESH_S", 0.05)
    with store.run_lock():
        code, output = run_cli(*args)
        assert code == 2 and f"pid {os.getpid()} on {socket.gethostname()}" in output, output
        first = fs.info(lock, refresh=True)["LastModified"]
        time.sleep(1.2)  # S3's times are whole seconds
        assert fs.info(lock, refresh=True)["LastModified"] > first  # refreshed while held
    assert not fs.exists(lock)
    fs.pipe_file(lock, json.dumps({"pid": 1, "host": "elsewhere", "since": "x"}).encode())
    code, output = run_cli(*args)
    assert code == 2 and "on elsewhere" in output and f"{out}/{RUN_LOCK}" in output, output
    assert "taken over once not refreshed for 5 min" in output
    monkeypatch.setattr(objectstore, "LOCK_STALE_S", 0.0)  # as if 5 minutes went by
    code, output = run_cli(*args)
    assert code == 0, output
    monkeypatch.undo()
    dead = subprocess.Popen(["true"])
    dead.wait()
    fs.pipe_file(lock, json.dumps({"pid": dead.pid, "host": socket.gethostname()}).encode())
    code, output = run_cli(*args)  # a lock its own machine's dead process left is taken over
    assert code == 0 and "1 ok" in output, output
    won = []
    racers = [threading.Thread(target=lambda: won.append(store._create_lock("race.lock")))
              for _ in range(6)]
    for racer in racers:
        racer.start()
    for racer in racers:
        racer.join()
    assert sorted(won) == [False] * 5 + [True]  # If-None-Match: * lets one create it


def test_of_two_runs_taking_over_one_stale_lock_one_wins(s3, monkeypatch):
    """Both judged the same lock stale (a killed run's on another machine) before either acted:
    the first takes it over with a put conditional on that version (If-Match), and the second's
    put on the same version is refused. Removing it and creating it again, as before, let the
    second remove the first's new lock and both run."""
    from wsvdcurate.out import RUN_LOCK, open_for_run
    from wsvdcurate.out import remote as objectstore

    out = f"s3://{BUCKET}/takeover"
    fs, lock = fsspec.filesystem("s3"), f"{BUCKET}/takeover/{RUN_LOCK}"
    fs.pipe_file(lock, json.dumps({"pid": 1, "host": "elsewhere", "since": "x"}).encode())
    monkeypatch.setattr(objectstore, "LOCK_STALE_S", 0.0)  # as if 5 minutes went by
    first, second = open_for_run(out), open_for_run(out)
    judged = second._stale_version(RUN_LOCK)
    assert judged and judged == first._stale_version(RUN_LOCK)
    monkeypatch.setattr(second, "_stale_version", lambda key: judged)  # judged before: acts late
    assert first._create_lock(RUN_LOCK)
    assert not second._create_lock(RUN_LOCK)
    assert json.loads(fs.cat(lock))["pid"] == os.getpid()
    assert fs.info(lock, refresh=True)["ETag"] != judged


def test_a_run_whose_lock_another_took_over_stops_and_leaves_it(s3, monkeypatch):
    """The holder's refreshes are conditional on its own last version: where another run has
    put its lock since, the holder stops its run (`out.remote.stop_run`: as Ctrl-C does, in
    the main thread, which is not this test's under xdist) and leaves the other's lock."""
    import threading

    from wsvdcurate.out import RUN_LOCK, open_for_run
    from wsvdcurate.out import remote as objectstore

    out = f"s3://{BUCKET}/lost"
    fs, lock = fsspec.filesystem("s3"), f"{BUCKET}/lost/{RUN_LOCK}"
    monkeypatch.setattr(objectstore, "LOCK_REFRESH_S", 0.05)
    stopped = threading.Event()
    monkeypatch.setattr(objectstore, "stop_run", stopped.set)
    other = json.dumps({"pid": 1, "host": "elsewhere", "since": "now"}).encode()
    with open_for_run(out).run_lock():
        time.sleep(0.2)  # refreshed a few times: its own puts are no takeover
        assert not stopped.is_set()
        fs.pipe_file(lock, other)  # taken over, as if this run had stalled for 5 minutes
        assert stopped.wait(30)
    assert fs.cat(lock) == other
