"""A real multi-node Ray cluster on this machine, for the `--executor ray` tests and bench
(root only: it needs network and mount namespaces).

Every node is a `ray start --block` process of its own (so it can be killed as a machine dies:
its whole session at once), and all of them, and the runs driving them, live in one network
namespace that has nothing but the loopback interface: they bind to 127.0.0.1 and there is no
route to anything else, whatever Ray tries. A node can also be given its own mount namespace,
with a folder hidden under an empty tmpfs: a node that cannot see the inputs.
Token authentication is on, with the token in a file of the test's own (RAY_AUTH_TOKEN_PATH).
Ray's own files are the cluster's too (RAY_TMPDIR): the namespace hides the ports, not the
processes nor /tmp/ray, and there `ray start --head` takes another cluster's GCS at
127.0.0.1:6379 (a second test run, a bench) for one already running here and refuses to start.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
PORT = 6379  # free: nothing else lives in the namespace
ADDRESS = f"127.0.0.1:{PORT}"
COUNT_NODES = (
    "import sys, ray\n"
    "ray.init(address=sys.argv[1], logging_level='ERROR', log_to_driver=False)\n"
    "print('alive nodes:', sum(n['Alive'] for n in ray.nodes()))\n"
)


def sessions(sid: int) -> list[int]:
    """Every process of the session `sid` (a node: its raylet, agents and task workers)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid:
            found.append(int(stat.parent.name))
    return found


class LoopbackCluster:
    def __init__(self, root: Path) -> None:
        """Nodes' logs and the token go to `root`; no node yet (`start_node`)."""
        self.root = root
        token = root / "auth_token"
        token.write_text(secrets.token_hex(32))
        self.env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN_PATH=str(token),
                        RAY_AUTH_MODE="token")
        self.env.pop("RAY_ADDRESS", None)
        self.holder = subprocess.Popen(
            ["unshare", "--net", "--", "sh", "-c", "ip link set lo up && exec sleep infinity"],
            start_new_session=True)
        self.nodes: list[subprocess.Popen] = []
        deadline = time.monotonic() + 10
        while not self._loopback_up():
            if self.holder.poll() is not None or time.monotonic() > deadline:
                raise OSError("cannot make a network namespace (unshare --net needs root)")
            time.sleep(0.05)
        # Short, not under `root`: a node's socket paths (RAY_TMPDIR/ray/session_.../sockets/...)
        # must fit in the 107 bytes of a Unix socket address.
        self.ray_tmp = Path(tempfile.mkdtemp(prefix="wsvd-ray-"))
        self.env["RAY_TMPDIR"] = str(self.ray_tmp)

    def _loopback_up(self) -> bool:
        probe = subprocess.run(self.enter(["ip", "-brief", "link", "show", "lo"]),
                               capture_output=True, text=True)
        return "UP" in probe.stdout or "UNKNOWN" in probe.stdout

    def enter(self, command: list[str]) -> list[str]:
        """`command` run inside the cluster's network namespace."""
        return ["nsenter", f"--net=/proc/{self.holder.pid}/ns/net", "--", *command]

    def start_node(self, head: bool = False, hide: Path | None = None, cwd: Path | None = None,
                   env: dict[str, str] | None = None) -> subprocess.Popen:
        """A node with one CPU (the first: `head`); `hide`: a folder this node sees empty;
        `cwd`, `env`: its working folder and what it adds to the cluster's environment (its
        own TMPDIR, a store's endpoint)."""
        where = ["--head", "--port", str(PORT), "--include-dashboard=false"] if head else [
            "--address", ADDRESS]
        command = [str(BIN / "ray"), "start", *where, "--node-ip-address", "127.0.0.1",
                   "--num-cpus", "1", "--block"]
        if hide is not None:
            command = ["unshare", "--mount", "--propagation", "private", "--", "sh", "-c",
                       'mount -t tmpfs tmpfs "$0" && exec "$@"', str(hide), *command]
        log = (self.root / f"node{len(self.nodes)}.log").open("w")
        node = subprocess.Popen(self.enter(command), env={**self.env, **(env or {})},
                                cwd=cwd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.nodes.append(node)
        return node

    def alive(self) -> int:
        """Nodes the cluster counts as alive (0 while it cannot be reached)."""
        counted = subprocess.run(self.enter([sys.executable, "-c", COUNT_NODES, ADDRESS]),
                                 env=self.env, capture_output=True, text=True, timeout=120)
        counts = [line.split(":")[1] for line in counted.stdout.splitlines()
                  if line.startswith("alive nodes:")]
        return int(counts[-1]) if counts else 0

    def wait_for(self, nodes: int, within_s: float = 90) -> None:
        deadline = time.monotonic() + within_s
        while self.alive() != nodes:
            assert time.monotonic() < deadline, f"the cluster did not get to {nodes} nodes"
            time.sleep(0.5)

    def kill_node(self, node: subprocess.Popen) -> None:
        """As a machine dies: every process of the node at once, no goodbye."""
        for pid in sessions(node.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        node.wait()
        self.nodes.remove(node)

    def driver(self, *args: str) -> list[str]:
        """A `wsvdcurate` command line run in the namespace."""
        return self.enter([sys.executable, "-m", "wsvdcurate.cli", *args])

    def inside(self) -> list[int]:
        """Every process in the cluster's network namespace but its holder, including nodes a
        `ray start` without --block left running (they are no session of ours)."""
        ours, found = os.readlink(f"/proc/{self.holder.pid}/ns/net"), []
        for process in Path("/proc").glob("[0-9]*"):
            with contextlib.suppress(OSError):
                if int(process.name) != self.holder.pid and os.readlink(process / "ns/net") == ours:
                    found.append(int(process.name))
        return found

    def stop(self) -> None:
        """Every node killed, and the namespace gone: nothing of the cluster is left."""
        for node in list(self.nodes):
            self.kill_node(node)
        for pid in self.inside():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.holder.kill()
        self.holder.wait()
        shutil.rmtree(self.ray_tmp, ignore_errors=True)
