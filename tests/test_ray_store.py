"""`--executor ray` with the inputs and OUT on object storage, on a two-node cluster whose nodes
and driver share no folder of ours: each has its own working folder and temporary folder, and
all of them reach moto's S3 server (inside the cluster's loopback-only network namespace, on
127.0.0.1) by the standard AWS_* variables. The results are a local run's."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import RAY, manifests, run_cli
from fixtures import middlebury_sbs
from test_ray import RECIPE, _exrs

from wsvdcurate.executors.loopback_cluster import ADDRESS, LoopbackCluster

pytestmark = [pytest.mark.slow, RAY]
pytest.importorskip("ray")

PORT = 9000  # free: nothing else lives in the cluster's namespace
S3_ENV = {"AWS_ENDPOINT_URL": f"http://127.0.0.1:{PORT}", "AWS_ACCESS_KEY_ID": "wsvdtestkeyid",
          "AWS_SECRET_ACCESS_KEY": "wsvdtestsecret", "AWS_DEFAULT_REGION": "us-east-1"}
MOTO = (
    "import sys, time\n"
    "from moto.server import ThreadedMotoServer\n"
    "ThreadedMotoServer(ip_address='127.0.0.1', port=int(sys.argv[1]), verbose=False).start()\n"
    "print('up', flush=True)\n"
    "time.sleep(3600)\n"
)
COPY = (  # copy FROM TO with fsspec, inside the namespace (only there is the server reached)
    "import sys, fsspec\n"
    "source, target = sys.argv[1:]\n"
    "if target.startswith('s3://'):\n"
    "    fsspec.filesystem('s3').mkdir(target[5:].split('/')[0])\n"
    "    fsspec.filesystem('s3').put_file(source, target[5:])\n"
    "else:\n"
    "    fsspec.filesystem('s3').get(source[5:], target, recursive=True)\n"
)


def _stable(found: dict[str, dict]) -> dict[str, dict]:
    """Manifests but for their time and the input's place (a file here, an object there)."""
    stable = {}
    for name, m in found.items():
        m = {k: v for k, v in m.items() if k != "timing"}
        m["video"] = {k: v for k, v in m["video"].items() if k != "path"}
        stable[name] = m
    return stable


def test_a_cluster_sharing_no_folder_runs_from_and_into_the_store(tmp_path):
    videos, recipe = tmp_path / "videos", tmp_path / "recipe.toml"
    middlebury_sbs(videos / "pan.mp4", frames=16, offset_px=-20.0)
    recipe.write_text(RECIPE)
    code, output = run_cli("run", str(videos), "--out", str(tmp_path / "reference"), "--recipe",
                           str(recipe), "--workers", "1")
    assert code == 0, output
    (tmp_path / "ray").mkdir()
    cluster = LoopbackCluster(tmp_path / "ray")
    moto = subprocess.Popen(cluster.enter([sys.executable, "-c", MOTO, str(PORT)]),
                            env=cluster.env, stdout=subprocess.PIPE, text=True)
    try:
        assert moto.stdout.readline().strip() == "up"
        env = {**cluster.env, **S3_ENV}
        copy = subprocess.run(cluster.enter([sys.executable, "-c", COPY, str(videos / "pan.mp4"),
                                             "s3://wsvd-ray/in/pan.mp4"]), env=env)
        assert copy.returncode == 0
        folders = {}
        for name in ("head", "worker", "driver"):
            folders[name] = tmp_path / name
            (folders[name] / "tmp").mkdir(parents=True)
        for name in ("head", "worker"):
            cluster.start_node(head=name == "head", cwd=folders[name],
                               env={**S3_ENV, "TMPDIR": str(folders[name] / "tmp")})
        cluster.wait_for(2)
        done = subprocess.run(
            cluster.driver("run", "s3://wsvd-ray/in/", "--out", "s3://wsvd-ray/ds", "--recipe",
                           str(recipe), "--executor", "ray", "--ray-address", ADDRESS,
                           "--chunk-frames", "6"),
            env={**env, "TMPDIR": str(folders["driver"] / "tmp")}, cwd=folders["driver"],
            capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        assert "ray: 2 nodes" in done.stderr
        got = tmp_path / "got"
        copy = subprocess.run(cluster.enter([sys.executable, "-c", COPY, "s3://wsvd-ray/ds",
                                             str(got)]), env=env)
        assert copy.returncode == 0
    finally:
        moto.kill()
        moto.wait()
        cluster.stop()
    reference = tmp_path / "reference"
    assert _stable(manifests(got)) == _stable(manifests(reference))
    exrs, expected = _exrs(got), _exrs(reference)
    assert exrs.keys() == expected.keys() and exrs
    for name, channels in expected.items():
        for channel, values in channels.items():
            assert (exrs[name][channel] == values).all(), (name, channel)
    # Nothing of the run in any folder of theirs but the nodes' scratch copies of the input, each
    # in its own temporary folder (the driver's is removed with its manifest written).
    left = {name: sorted(p.relative_to(folders[name]).parts[:2] for p in folders[name].rglob("*")
                         if p.is_file()) for name in folders}
    assert not left["driver"], left
    assert {part for name in ("head", "worker") for part in left[name]} == {
        ("tmp", "wsvd-scratch")}, left
    assert json.loads(next((got / "manifests").glob("*.json")).read_text())["video"][
        "path"] == "s3://wsvd-ray/in/pan.mp4"
