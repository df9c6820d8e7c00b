"""docs/ray-cluster.md's commands, run as written on 127.0.0.1: Ray 2.61's token made and shared,
a head and another node started with it, the driver's run through both; and the page's way
without tokens (RAY_AUTH_MODE=disabled).

Each "machine" is a bash shell with a home folder of its own (so ~/.ray is its own), all of them
in one network namespace with only the loopback interface, with Ray's files in a folder of the
cluster's instead of /tmp/ray (`executors.loopback_cluster`).
In the page's commands HEAD becomes 127.0.0.1 and /shared a folder of the test's. Step 6
(`ray stop`) is the one command not run: it stops every Ray process of the user on the machine,
other runs' included; the namespace's processes are killed instead.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import skimage.data as skdata
from conftest import RAY
from fixtures import mono_video

from wsvdcurate.executors.loopback_cluster import LoopbackCluster

pytestmark = [pytest.mark.slow, RAY]
pytest.importorskip("ray")

PAGE = Path(__file__).resolve().parents[1] / "docs" / "ray-cluster.md"


def page_steps() -> dict[int, str]:
    """The page's numbered shell blocks ("# 1. On the head machine ..."): {step: commands}."""
    blocks = re.findall(r"```sh\n# (\d+)\. [^\n]*\n(.*?)```", PAGE.read_text(), re.DOTALL)
    return {int(step): commands for step, commands in blocks}


def without_tokens() -> str:
    """The page's block that turns token authentication off."""
    section = PAGE.read_text().split("**Without tokens.**", 1)[1]
    return re.search(r"```sh\n(.*?)```", section, re.DOTALL).group(1)


class Machines:
    """Shells in the cluster's namespace, one home folder per machine name."""

    def __init__(self, cluster: LoopbackCluster, root: Path) -> None:
        self.cluster, self.root = cluster, root
        self.shared = root / "shared"

    def sh(self, machine: str, *blocks: str, timeout: float = 240) -> subprocess.CompletedProcess:
        home = self.root / machine
        home.mkdir(exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        env.update(HOME=str(home), RAY_USAGE_STATS_ENABLED="0",
                   RAY_TMPDIR=self.cluster.env["RAY_TMPDIR"],  # their /tmp, not the machine's
                   PATH=f"{Path(sys.executable).parent}:{env.get('PATH', '/usr/bin:/bin')}")
        script = "\n".join(blocks).replace("/shared", str(self.shared)).replace(
            "HEAD", "127.0.0.1")
        return subprocess.run(self.cluster.enter(["bash", "-euo", "pipefail", "-c", script]),
                              env=env, cwd=home, capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def machines(tmp_path: Path) -> Iterator[Machines]:
    cluster = LoopbackCluster(tmp_path)
    try:
        made = Machines(cluster, tmp_path)
        mono_video(made.shared / "videos" / "mono.mp4", skdata.coffee(), frames=8,
                   size=(320, 180))
        yield made
    finally:
        cluster.stop()


def _manifest(shared: Path) -> dict:
    [path] = (shared / "dataset" / "manifests").glob("*.json")
    return json.loads(path.read_text())


def test_the_page_s_token_steps_start_a_cluster_and_run_on_it(machines):
    steps = page_steps()
    assert sorted(steps) == [1, 2, 3, 4, 5, 6]
    done = machines.sh("head", steps[1])
    assert done.returncode == 0, done.stderr
    assert (machines.shared / "ray" / "auth_token").stat().st_size >= 32
    for machine, step in (("head", 3), ("worker", 4)):
        done = machines.sh(machine, steps[2], steps[step])
        assert done.returncode == 0, (step, done.stdout[-2000:], done.stderr[-2000:])

    run = machines.sh("driver", steps[2], steps[5])
    assert run.returncode == 0, run.stderr[-3000:]
    assert re.search(r"ray: 2 nodes", run.stderr), run.stderr[-3000:]
    assert _manifest(machines.shared)["reasons"][0]["code"] == "not_stereo"

    # A driver without the token stops at once, naming the setting that fixes it.
    refused = machines.sh("stranger", steps[5].replace("/dataset", "/dataset2"))
    assert refused.returncode == 2, refused.stderr[-2000:]
    assert "RAY_AUTH_TOKEN_PATH" in refused.stderr and "docs/ray-cluster.md" in refused.stderr


def test_the_page_s_way_without_tokens(machines):
    steps = page_steps()
    off = without_tokens()
    assert "RAY_AUTH_MODE=disabled" in off
    done = machines.sh("head", off, steps[3])
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-2000:])
    run = machines.sh("driver", off, steps[5])
    assert run.returncode == 0, run.stderr[-3000:]
    assert "ray: 1 node, " in run.stderr, run.stderr[-3000:]
    assert _manifest(machines.shared)["status"] == "rejected"
