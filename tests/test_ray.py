"""`--executor ray` on a real two-node Ray cluster on this machine (`executors.loopback_cluster`):
the local pool's results, a node that dies mid-run, a unit that keeps killing its worker, a node
that cannot see the inputs, Ctrl-C and a killed driver."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import RAY, manifests, run_cli
from fixtures import middlebury_sbs, mono_video

from wsvdcurate.executors.loopback_cluster import ADDRESS, LoopbackCluster, sessions
from wsvdcurate.outputs import read_exr

pytestmark = [pytest.mark.slow, RAY]
pytest.importorskip("ray")

FINISHED_SHOTS = "*/shot_[0-9][0-9][0-9][0-9].json"
RECIPE = "[text]\nenabled = false\n[frames]\nstride = 2\n"  # quicker: no OCR model, half the frames


def _stable(found: dict[str, dict]) -> dict[str, dict]:
    return {name: {k: v for k, v in m.items() if k != "timing"} for name, m in found.items()}


def _exrs(out: Path) -> dict[str, dict[str, np.ndarray]]:
    return {str(p.relative_to(out)): read_exr(p)[0] for p in sorted(out.rglob("*.exr"))}


def assert_same_results(got: Path, want: Path) -> None:
    """Manifests (verdicts, reasons, kept frames, metrics) and every EXR value."""
    assert _stable(manifests(got)) == _stable(manifests(want))
    exrs, expected = _exrs(got), _exrs(want)
    assert exrs.keys() == expected.keys() and exrs
    for name, channels in expected.items():
        for channel, values in channels.items():
            np.testing.assert_array_equal(exrs[name][channel], values, err_msg=name)


@pytest.fixture(scope="module")
def videos(cuts_clip: tuple[Path, list[int]], tmp_path_factory: pytest.TempPathFactory) -> Path:
    import skimage.data as skdata

    folder = tmp_path_factory.mktemp("videos")
    shutil.copy(cuts_clip[0], folder / "cuts.mp4")
    middlebury_sbs(folder / "pan.mp4", frames=16, offset_px=-20.0)
    mono_video(folder / "mono.mp4", skdata.astronaut(), frames=12, size=(640, 360))
    (folder.parent / "recipe.toml").write_text(RECIPE)
    return folder


@pytest.fixture(scope="module")
def recipe(videos: Path) -> Path:
    return videos.parent / "recipe.toml"


@pytest.fixture(scope="module")
def booting(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoopbackCluster]:
    """A head and a worker node, one CPU each, started (not yet up); stopped afterwards,
    whatever happened."""
    made = LoopbackCluster(tmp_path_factory.mktemp("ray"))
    try:
        made.start_node(head=True)
        time.sleep(1)
        made.start_node()
        yield made
    finally:
        made.stop()


@pytest.fixture(scope="module")
def reference(videos: Path, recipe: Path, booting: LoopbackCluster,
              tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local pool's run, made while the cluster's nodes come up."""
    out = tmp_path_factory.mktemp("reference")
    code, output = run_cli("run", str(videos), "--out", str(out), "--recipe", str(recipe),
                           "--workers", "2")
    assert code == 0, output
    return out


@pytest.fixture(scope="module")
def cluster(booting: LoopbackCluster, reference: Path) -> LoopbackCluster:
    """The two nodes, up."""
    booting.wait_for(2)
    return booting


def _run(cluster: LoopbackCluster, videos: Path, out: Path, recipe: Path, *extra: str,
         address: bool = True) -> subprocess.CompletedProcess:
    args = ["run", str(videos), "--out", str(out), "--recipe", str(recipe), "--executor", "ray",
            *(["--ray-address", ADDRESS] if address else []), *extra]
    return subprocess.run(cluster.driver(*args), env=cluster.env, capture_output=True,
                          text=True, timeout=600)


def _start(cluster: LoopbackCluster, videos: Path, out: Path, recipe: Path, *extra: str
           ) -> subprocess.Popen:
    args = ["run", str(videos), "--out", str(out), "--recipe", str(recipe), "--executor", "ray",
            "--ray-address", ADDRESS, *extra]
    return subprocess.Popen(cluster.driver(*args), env=cluster.env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _wait_while_it_runs(process: subprocess.Popen, until: Callable[[], object], what: str
                        ) -> None:
    """Until `until()` holds, as long as the run goes on (300 s at most)."""
    deadline = time.monotonic() + 300
    while not until():
        assert process.poll() is None, process.communicate()[0]
        assert time.monotonic() < deadline, f"no {what}"
        time.sleep(0.05)


def _wait_for_a_finished_shot(out: Path, process: subprocess.Popen) -> None:
    _wait_while_it_runs(process, lambda: list((out / "cache").glob(FINISHED_SHOTS)),
                        "shot finished")


def _unit_workers(cluster: LoopbackCluster, video: str = "") -> list[int]:
    """The cluster's Ray worker processes running one of our units (named `wsvd NAME: what`).
    The cluster's only: another Ray on the machine (a second test run, a bench) has units of
    the same names, which no run of this cluster stops."""
    found = []
    for pid in cluster.inside():
        try:
            text = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if text.startswith(f"ray::wsvd {video}".encode()):
            found.append(pid)
    return found


def _wait_for_a_running_unit(cluster: LoopbackCluster, process: subprocess.Popen) -> None:
    _wait_while_it_runs(process, lambda: _unit_workers(cluster), "unit started")


def test_a_ray_cluster_gives_the_local_pools_results(cluster, videos, recipe, reference,
                                                     tmp_path):
    out = tmp_path / "out"
    done = _run(cluster, videos, out, recipe, "--chunk-frames", "6")
    assert done.returncode == 0, done.stderr
    assert "ray: 2 nodes, 2 CPUs, 0 GPUs (127.0.0.1:6379); up to 2 units at once" in done.stderr
    assert "progress: videos 3/3" in done.stderr
    assert_same_results(out, reference)
    statuses = {name: m["status"] for name, m in manifests(out).items()}
    assert statuses == {"cuts.mp4": "ok", "pan.mp4": "ok", "mono.mp4": "rejected"}


def test_without_an_address_a_local_instance_is_started(cluster, videos, recipe, reference,
                                                        tmp_path):
    out = tmp_path / "out"
    done = _run(cluster, videos / "pan.mp4", out, recipe, address=False)
    assert done.returncode == 0, done.stderr
    assert "ray: 1 node" in done.stderr and "(a local instance)" in done.stderr
    assert _stable(manifests(out)) == {"pan.mp4": _stable(manifests(reference))["pan.mp4"]}
    assert cluster.alive() == 2  # the run's own instance is gone, the cluster untouched


def test_a_unit_that_keeps_killing_its_worker_fails_its_video(cluster, videos, recipe,
                                                              tmp_path):
    out = tmp_path / "out"
    process = _start(cluster, videos, out, recipe)
    stop = threading.Event()

    def kill_pan_units() -> None:  # as an out-of-memory kill would, every time it runs
        while not stop.is_set():
            for pid in _unit_workers(cluster, "pan.mp4"):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.02)

    killer = threading.Thread(target=kill_pan_units, daemon=True)
    killer.start()
    try:
        output, _ = process.communicate(timeout=300)
    finally:
        stop.set()
        killer.join()
    assert process.returncode == 1, output
    found = manifests(out)
    assert found["pan.mp4"]["status"] == "failed", output
    assert found["pan.mp4"]["error"]["code"] == "worker_crashed"
    assert "run 4 times" in found["pan.mp4"]["error"]["message"]
    assert found["cuts.mp4"]["status"] == "ok" and found["mono.mp4"]["status"] == "rejected"


def test_ctrl_c_cancels_the_tasks_and_a_killed_driver_resumes(cluster, videos, recipe,
                                                              reference, tmp_path):
    out = tmp_path / "out"
    process = _start(cluster, videos, out, recipe, "--chunk-frames", "4")
    _wait_for_a_finished_shot(out, process)
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 130, output
    assert "interrupted: what finished is kept" in output
    assert _gone(lambda: _unit_workers(cluster), within_s=20)
    # Killed outright while its units run, the driver takes them with it (they are its own);
    # a rerun resumes.
    process = _start(cluster, videos, out, recipe, "--chunk-frames", "4")
    _wait_for_a_running_unit(cluster, process)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert _gone(lambda: _unit_workers(cluster), within_s=30)
    done = _run(cluster, videos, out, recipe, "--chunk-frames", "4")
    assert done.returncode == 0, done.stderr
    assert_same_results(out, reference)


def _gone(find, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if not find():
            return True
        time.sleep(0.2)
    return False


def test_a_node_that_cannot_see_the_inputs_stops_the_run_before_any_unit(cluster, videos,
                                                                         recipe, tmp_path):
    blind = cluster.start_node(hide=videos)
    try:
        cluster.wait_for(3)
        out = tmp_path / "out"
        done = _run(cluster, videos, out, recipe)
        assert done.returncode == 2, done.stderr
        assert "node 127.0.0.1" in done.stderr
        assert f"cannot read the input {videos}/" in done.stderr
        assert "same paths on every node (a shared filesystem)" in done.stderr
        assert not list((out / "manifests").glob("*.json"))
        assert not list(out.glob("frames/*/*/*"))
    finally:
        cluster.kill_node(blind)
    cluster.wait_for(2)


def test_a_node_that_dies_mid_run_costs_nothing(cluster, videos, recipe, reference, tmp_path):
    """Its tasks are rerun on the node that is left; the results are the same. (Last: the
    cluster is down to its head after it.)"""
    out = tmp_path / "out"
    process = _start(cluster, videos, out, recipe, "--chunk-frames", "4")
    _wait_for_a_finished_shot(out, process)
    worker = cluster.nodes[1]
    deadline = time.monotonic() + 60
    while not set(_unit_workers(cluster)) & set(sessions(worker.pid)):  # killed with a unit on it
        assert time.monotonic() < deadline and process.poll() is None, "no unit to lose"
        time.sleep(0.01)
    cluster.kill_node(worker)
    output, _ = process.communicate(timeout=300)
    assert process.returncode == 0, output
    assert_same_results(out, reference)
    assert json.loads((out / "index.json").read_text())
