"""The Ray executor: the run's units as Ray tasks, on a cluster or on a local Ray instance.

Each unit is one task that declares what it uses (CPUs: the unit's threads; a GPU where the flow
runs on one), at most `workers` in flight. The run itself does not change: units are plain
functions of picklable inputs, and their results land in OUT (a shared filesystem, at the same
path on every node) exactly as from the local pool.

Faults: a task whose worker or node dies is retried by Ray (`MAX_RETRIES`), elsewhere if its
node is gone; one that still dies fails its video with `worker_crashed`. A node that cannot read
the inputs or write to OUT stops the run before any unit has run there (`storage_problem`).
Tasks belong to the driver: killed, it takes them with it, and a rerun resumes from the cache.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..out import ObjectStore, OutStore
from ..remote import StoreFile
from ..units.worker import set_worker_threads
from .base import Backlog, ExecutorError, Job, Unit, internal_error, worker_crashed

log = logging.getLogger("wsvdcurate")

MAX_RETRIES = 3  # deaths of a unit's worker or node it survives, each rerun on a live node
PROBE_TIMEOUT_S = 120.0  # for every node to answer the storage check at the start
SHARED_STORAGE_HINT = (
    "inputs and --out must be at the same paths on every node (a shared filesystem): mount "
    "them there, or take that node out of the cluster"
)
STORE_HINT = (
    "every node reads the inputs and writes --out on the store itself: give each node the "
    "store's endpoint and credentials (AWS_ENDPOINT_URL, AWS_* variables or a profile, "
    "GOOGLE_APPLICATION_CREDENTIALS), or put what --storage-options has in them"
)


# ---------------------------------------------------------------- on the nodes


@dataclass(frozen=True)
class StorageProblem:
    """What a node cannot see: returned by a unit instead of its result."""

    message: str


_WRITABLE: set[Path] = set()  # output folders this worker process has written to
_THREADS = {"set": 0}


def _node_name() -> str:
    import ray

    node = ray.get_runtime_context().get_node_id()
    return f"node {ray.util.get_node_ip_address()} ({socket.gethostname()}, id {node[:8]})"


def storage_problem(cwd: Path, out: OutStore, source: Path | StoreFile) -> str | None:
    """Why this node cannot run a unit that reads `source` and writes under `out`, if it
    cannot. Relative paths are the driver's, so they are taken from its working folder (a run
    whose input and OUT are both on a store has none: its nodes need no folder of the
    driver's)."""
    try:
        on_store = isinstance(source, StoreFile) and isinstance(out, ObjectStore)
        if not on_store and Path.cwd() != cwd:
            os.chdir(cwd)
    except OSError as exc:
        return (f"{_node_name()} has no folder {cwd} (the run's working folder, which relative "
                f"paths are taken from): {exc.strerror or exc}")
    try:
        with source.open("rb") as handle:
            handle.read(1)
    except Exception as exc:  # a store's errors too (a connection, a denied request)
        return (f"{_node_name()} cannot read the input {source}: "
                f"{getattr(exc, 'strerror', None) or exc}")
    if out in _WRITABLE:
        return None
    problem = out.storage_problem()
    if problem is not None:
        return f"{_node_name()} {problem}"
    _WRITABLE.add(out)
    return None


def run_unit(fn: Any, args: tuple, threads: int, cwd: Path, out: OutStore, source: Path
             ) -> Any:
    """A unit in a Ray worker, once the node is known to see the files."""
    problem = storage_problem(cwd, out, source)
    if problem is not None:
        return StorageProblem(problem)
    if _THREADS["set"] != threads:  # once per worker: the process is reused across units
        set_worker_threads(threads)
        _THREADS["set"] = threads
    return fn(*args)


def _source(path: Path | str | StoreFile) -> Path | StoreFile:
    """An input as a node opens it: a local path, or an object on a store."""
    return path if isinstance(path, StoreFile) else Path(path)


def check_node(cwd: Path, out: OutStore, source: Path) -> str | None:
    return storage_problem(cwd, out, source)


# ---------------------------------------------------------------- on the driver


def _import_ray(local: bool) -> Any:
    if local and "ray" not in sys.modules:
        # A local instance is one node: Ray then keeps to 127.0.0.1, instead of looking for
        # this machine's outward address (which it does by reaching for a public DNS server).
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError as exc:
        raise ExecutorError("--executor ray needs Ray: pip install -e '.[ray]' in the wsvdcurate "
                            "checkout (make install has it), on every node of the cluster") from exc
    return ray


def _connect_fix(exc: Exception) -> str:
    """What to do when ray.init fails: Ray 2.61's token authentication, or no cluster there."""
    if "token" in str(exc).lower():
        return ("Here: export RAY_AUTH_TOKEN_PATH=FILE, a copy of the token the cluster was "
                "started with (`ray get-auth-token` on the head prints it), or "
                "RAY_AUTH_MODE=disabled if the cluster runs without tokens (docs/ray-cluster.md)")
    return ("Start the cluster first (docs/ray-cluster.md: a token from `ray get-auth-token "
            "--generate`, `ray start --head --port 6379` on one machine, `ray start --address "
            "HEAD:6379` on the others) and pass --ray-address HEAD:6379, or leave --ray-address "
            "out to start a local instance")


def _connect(ray: Any, address: str | None) -> None:
    # ray.init takes over SIGTERM; the run's own handler (stop at once, keep what finished)
    # must stay.
    previous = signal.getsignal(signal.SIGTERM)
    try:
        if address is None:
            ray.init(address="local", include_dashboard=False, logging_level=logging.WARNING)
        else:
            ray.init(address=address, logging_level=logging.WARNING)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = address or "a local instance"
        raise ExecutorError(f"cannot connect to Ray at {where}: {exc} {_connect_fix(exc)}"
                            ) from exc
    finally:
        signal.signal(signal.SIGTERM, previous)


class RayExecutor:
    """Units as Ray tasks; see the module docstring."""

    def __init__(self, workers: int | None, threads: int | None, out: OutStore,
                 address: str | None, gpus_per_unit: float = 0.0) -> None:
        self.ray = _import_ray(local=address is None)
        _connect(self.ray, address)
        self.threads = threads or 1
        self.gpus = gpus_per_unit
        self.out, self.cwd = out.absolute(), Path.cwd()
        self.backlog = Backlog()
        self.running: dict[Any, Unit] = {}
        self._checked = False
        nodes, cpus, gpus = self._cluster()
        self.workers = workers or max(1, int(cpus // self.threads))
        log.info("ray: %d node%s, %g CPUs, %g GPUs (%s); up to %d units at once, %d thread%s "
                 "each", len(nodes), "" if len(nodes) == 1 else "s", cpus, gpus,
                 address or "a local instance", self.workers, self.threads,
                 "" if self.threads == 1 else "s")
        if self.gpus and not gpus:
            self.close()
            raise ExecutorError("the flow runs on a GPU ([flow.options] providers), but the Ray "
                                "cluster has none: add GPU nodes, or use the CPU provider")
        self._remote = self.ray.remote(run_unit)

    def _cluster(self) -> tuple[list[dict[str, Any]], float, float]:
        nodes = [n for n in self.ray.nodes() if n.get("Alive")]
        total = self.ray.cluster_resources()
        return nodes, float(total.get("CPU", 0)), float(total.get("GPU", 0))

    @property
    def busy(self) -> bool:
        return bool(self.backlog or self.running)

    def add(self, unit: Unit) -> None:
        self.backlog.add(unit)

    def has(self, job: Job) -> bool:
        return any(u.job is job for u in (*self.backlog, *self.running.values()))

    def dropped(self) -> list[Job]:
        return self.backlog.dropped()

    def results(self, timeout: float | None = None) -> list[tuple[Unit, Any]]:
        """Submit what may go, wait for at least one task (at most `timeout` seconds); (unit,
        result or VideoError). Raises ExecutorError when a node cannot see the files."""
        self._pump()
        if not self.running:
            return []
        ready, _ = self.ray.wait(list(self.running), num_returns=1, timeout=timeout)
        if not ready:
            return []
        ready, _ = self.ray.wait(list(self.running), num_returns=len(self.running), timeout=0)
        return [(self.running[ref], self._outcome(ref)) for ref in ready]

    def _outcome(self, ref: Any) -> Any:
        unit = self.running.pop(ref)
        exceptions = self.ray.exceptions
        try:
            result = self.ray.get(ref)
        except exceptions.RayTaskError as exc:  # a bug in a unit: fail this video, not the run
            log.error("%s: unexpected error in %s: %s", unit.job.path, unit.what, exc)
            return internal_error(exc.cause or exc)
        except exceptions.RayError as exc:  # its worker or node died, every time it was run
            log.error("%s: the worker running %s died %d times: %s", unit.job.path, unit.what,
                      MAX_RETRIES + 1, exc)
            return worker_crashed(unit, f"it was run {MAX_RETRIES + 1} times, on live nodes")
        if isinstance(result, StorageProblem):
            raise ExecutorError(f"{result.message}; {self._hint()}")
        return result

    def _pump(self) -> None:
        self.backlog.prune()
        if self.backlog and not self._checked:
            self._check_nodes(self.backlog.queue[0].job.path)
        while self.backlog and len(self.running) < self.workers:
            self._submit(self.backlog.pop())

    def _submit(self, unit: Unit) -> None:
        task = self._remote.options(
            name=f"wsvd {_source(unit.job.path).name}: {unit.what}", num_cpus=self.threads,
            num_gpus=self.gpus, max_retries=MAX_RETRIES, retry_exceptions=False)
        ref = task.remote(unit.fn, unit.args, self.threads, self.cwd, self.out,
                          _source(unit.job.path))
        self.running[ref] = unit

    def _hint(self) -> str:
        return STORE_HINT if isinstance(self.out, ObjectStore) else SHARED_STORAGE_HINT

    def _check_nodes(self, source: Path) -> None:
        """Before the first unit: every node reads the first input and writes to OUT, so that a
        node without the shared filesystem stops the run before anything is written there."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        self._checked = True
        check = self.ray.remote(check_node)
        refs = [check.options(num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(
                    node["NodeID"], soft=False)).remote(self.cwd, self.out, _source(source))
                for node in self._cluster()[0]]
        ready, late = self.ray.wait(refs, num_returns=len(refs), timeout=PROBE_TIMEOUT_S)
        problems = [p for p in self.ray.get(ready) if p is not None]
        if late:
            problems.append(f"{len(late)} node(s) did not answer the storage check within "
                            f"{PROBE_TIMEOUT_S:g} s")
        if problems:
            raise ExecutorError("; ".join(problems) + f"; {self._hint()}")

    def close(self, kill: bool = False) -> None:
        """Cancel the tasks in flight (`kill`, on an interrupt: what they were doing is redone
        by the next run), then leave the cluster (a local instance stops with it)."""
        if kill and self.running:
            # Only the tasks still running: force-cancelling one whose reply is arriving trips
            # a check in Ray's core worker (2.61: "Tried to complete task that was not
            # pending"), which aborts the driver with exit 1 instead of the interrupt's 130.
            refs = list(self.running)
            _, pending = self.ray.wait(refs, num_returns=len(refs), timeout=0)
            for ref in pending:
                try:
                    self.ray.cancel(ref, force=True)
                except Exception as exc:  # the cluster may be going down with the interrupt
                    log.debug("cancelling a task: %s", exc)
            self.running.clear()
        self.ray.shutdown()
