"""What the Ray executor costs: the workers section's folder through Ray on a two-node cluster
on this machine (one CPU a node), against the local pool at the same CPU count."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from wsvdcurate.executors.loopback_cluster import ADDRESS, LoopbackCluster

from .common import Scale, curate, kept_summary, table, verdict
from .workers import worker_clips

TARGET = 0.15  # Ray's wall time over the local pool's, at most this much more


def bench_ray(out: Path, scale: Scale) -> None:
    folder = worker_clips(out, scale)[0].parent
    local = curate([folder], out / "runs" / "ray_local_pool", 2, threads=1)
    root = Path(tempfile.mkdtemp(prefix="wsvd-bench-ray-"))  # the nodes' logs and token
    try:
        cluster = LoopbackCluster(root)
    except OSError as exc:  # not root, or no unshare: no namespaces for a loopback cluster
        shutil.rmtree(root, ignore_errors=True)
        print(f"\nray: skipped, no loopback cluster here ({exc})")
        return
    try:
        started = time.perf_counter()
        try:
            cluster.start_node(head=True)
            time.sleep(1)
            cluster.start_node()
            cluster.wait_for(2)
        except (AssertionError, subprocess.TimeoutExpired) as exc:  # a machine too busy for it
            why = (f"its nodes not counted within {exc.timeout:g} s"
                   if isinstance(exc, subprocess.TimeoutExpired) else str(exc))
            print(f"\nray: skipped, the loopback cluster did not come up ({why})")
            return
        up_s = time.perf_counter() - started
        ray = curate([folder], out / "runs" / "ray_cluster", 2, threads=1, cluster=cluster,
                     extra=["--executor", "ray", "--ray-address", ADDRESS])
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)
    overhead = ray.seconds / local.seconds - 1
    table(f"Ray on a folder of {scale.worker_clips} clips x {scale.worker_s:g} s, 2 CPUs",
          ["run", "seconds", "overhead", "target", "status", "result"], [
              ("local pool, --workers 2 --threads 1", local.seconds, "", "", "",
               kept_summary(out / "runs" / "ray_local_pool")),
              ("Ray, 2 nodes x 1 CPU, --workers 2 --threads 1", ray.seconds, f"{overhead:+.1%}",
               f"<= +{TARGET:.0%}", verdict(overhead, TARGET, higher_is_better=False),
               kept_summary(out / "runs" / "ray_cluster")),
          ])
    print(f"The cluster (two `ray start` on 127.0.0.1) was up in {up_s:.1f} s, not counted; the "
          "Ray run counts its driver's connection to it, and the shared-storage check.")
