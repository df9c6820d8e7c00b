"""What every section shares: the scale of its clips, its tables, and timing a run of the CLI."""

from __future__ import annotations

import os
import platform
import resource
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import av
import cv2

from wsvdcurate.executors.loopback_cluster import LoopbackCluster
from wsvdcurate.manifest import Manifest
from wsvdcurate.out import LocalStore
from wsvdcurate.recipe import Recipe, load_recipe
from wsvdcurate.video import probe

from .internals import analyse_video

ROOT = Path(__file__).resolve().parents[1]  # the checkout (make bench)
RECIPES = ROOT / "stages"


@dataclass(frozen=True)
class Scale:
    """Clip lengths in seconds; `--quick` shortens all of them."""

    name: str
    main_s: float  # the 1080p half-SBS clip (the kept-frame, pass and throughput sections)
    rss_s: float  # the shorter RSS clip; the longer one is 4x this
    worker_clips: int
    worker_s: float
    accuracy_frames: int
    table_videos: tuple[int, ...] = (10_000, 100_000)  # the scale section's OUTs
    read_all_max: int = 10_000  # and the largest whose every manifest is read, as a baseline


FULL = Scale("full", main_s=20.0, rss_s=4.0, worker_clips=4, worker_s=5.0, accuracy_frames=8)
QUICK = Scale("quick", main_s=6.0, rss_s=2.0, worker_clips=4, worker_s=1.5, accuracy_frames=4,
              table_videos=(1_000, 10_000))


# ---------------------------------------------------------------- printing


def table(title: str, headers: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """A plain left-aligned text table."""
    cells = [[str(h) for h in headers]] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = "  ".join("-" * w for w in widths)
    print(f"\n## {title}")
    for i, row in enumerate(cells):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
        if i == 0:
            print(line)
    sys.stdout.flush()


def _cell(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return str(value)


def ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def verdict(value: float, target: float, higher_is_better: bool = True) -> str:
    met = value >= target if higher_is_better else value <= target
    return "met" if met else "NOT met"


def span(values: Sequence[float]) -> str:
    """Repeated measurements as low-high (one figure where they agree to two decimals)."""
    low, high = min(values), max(values)
    return f"{low:.2f}" if f"{low:.2f}" == f"{high:.2f}" else f"{low:.2f}-{high:.2f}"


def print_environment(scale: Scale, out: Path) -> None:
    import onnxruntime
    import scenedetect

    table("environment", ["item", "value"], [
        ("cpu count", os.cpu_count()),
        ("python", platform.python_version()),
        ("platform", platform.platform()),
        ("av (PyAV)", av.__version__),
        ("cv2 (OpenCV)", cv2.__version__),
        ("onnxruntime", onnxruntime.__version__),
        ("scenedetect", scenedetect.__version__),
        ("scale", f"{scale.name}" + (" (--quick: shortened clips)" if scale is QUICK else "")),
        ("output folder", out),
    ])


# ---------------------------------------------------------------- in this process


def process_cpu() -> float:
    """User + system seconds of every thread of this process so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def decode_only(path: Path) -> tuple[int, float]:
    """Frames and seconds for a threaded PyAV decode, no conversion: the floor."""
    start = time.perf_counter()
    count = 0
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for _ in container.decode(stream):
            count += 1
    return count, time.perf_counter() - start


def analysis_pass(path: Path, recipe: Recipe | None = None) -> tuple[int, float, int]:
    """Frames decoded, seconds and shots found by the whole-video pass (format + shots)."""
    start = time.perf_counter()
    analysis = analyse_video(path, probe(path), recipe or load_recipe())
    return analysis.frames_decoded, time.perf_counter() - start, len(analysis.shots)


# ---------------------------------------------------------------- a run in a child process


def console_script(name: str) -> str:
    """A console script of this environment (next to the interpreter), else from PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.is_file() else (shutil.which(name) or name)


@dataclass(frozen=True)
class Child:
    seconds: float
    max_rss_mib: float
    returncode: int
    output: str
    cpu_s: float = 0.0  # user + system, the child and the workers it waited for

    @property
    def cores_busy(self) -> float:
        """Average number of cores kept busy over the run."""
        return self.cpu_s / self.seconds if self.seconds else 0.0


def _status_kib(pid: int, field: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            with open(f"/proc/{parent}/task/{parent}/children") as f:
                children = [int(c) for c in f.read().split()]
        except OSError:
            children = []
        found += children
        todo += children
    return found


class TreeMemory(threading.Thread):
    """Peak memory of a process and its workers, from /proc.

    wait4's ru_maxrss is no use here: Linux carries the high-water mark over exec, so a child
    forked from this (large) process reports at least this process's size. VmHWM is per address
    space; the tree's peak is the largest sum of VmRSS seen, polled every 50 ms.
    """

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.pid, self.peak_kib, self._done = pid, 0, threading.Event()

    def run(self) -> None:
        while not self._done.wait(0.05):
            tree = [self.pid, *_descendants(self.pid)]
            total = sum(_status_kib(p, "VmRSS") for p in tree)
            self.peak_kib = max(self.peak_kib, total, _status_kib(self.pid, "VmHWM"))

    def stop(self) -> float:
        """The peak, MiB; call before the process is reaped."""
        self.peak_kib = max(self.peak_kib, _status_kib(self.pid, "VmHWM"))
        self._done.set()
        self.join()
        return self.peak_kib / 1024


def run_child(command: Sequence[str], env: dict[str, str] | None = None,
              cwd: Path | None = None) -> Child:
    """Run a command: wall and CPU seconds (wait4), and the peak memory of its process tree."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, cwd=cwd)
    memory = TreeMemory(proc.pid)
    memory.start()
    assert proc.stdout is not None
    output = proc.stdout.read()  # to EOF; not communicate(), which would reap the child
    proc.stdout.close()
    os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT)  # exited, not yet reaped
    peak = memory.stop()
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    return Child(seconds, peak, proc.returncode, output, usage.ru_utime + usage.ru_stime)


def curate(paths: Sequence[Path], out: Path, workers: int, threads: int | None = None,
           extra: Sequence[str] = (), cluster: LoopbackCluster | None = None) -> Child:
    """`wsvdcurate run` with the default recipe, in a fresh process (fresh thread settings);
    with `cluster`, its driver in the cluster's namespace."""
    shutil.rmtree(out, ignore_errors=True)
    args = ["run", *map(str, paths), "--out", str(out), "--workers", str(workers), "--force",
            "--log-level", "warning"]
    if threads is not None:
        args += ["--threads", str(threads)]
    args += list(extra)
    command = cluster.driver(*args) if cluster else [console_script("wsvdcurate"), *args]
    child = run_child(command, cluster.env if cluster else None)
    if child.returncode != 0:
        print(f"warning: {' '.join(command)} exited {child.returncode}:\n{child.output[-2000:]}")
    return child


# ---------------------------------------------------------------- what a run wrote


def manifests(out: Path) -> list[Manifest]:
    """The manifests a run wrote into out, in id order."""
    return list(LocalStore(out).manifests())


def kept_summary(out: Path) -> str:
    """Shots accepted / total, frames written and rejection reasons, from the run's manifests."""
    accepted = total = frames = 0
    reasons: Counter[str] = Counter()
    for manifest in manifests(out):
        for shot in manifest.shots:
            total += 1
            accepted += shot.status == "accepted"
            frames += len(shot.frames)
            reasons.update(r.code for r in shot.reasons)
    why = ", ".join(f"{code} x{n}" for code, n in sorted(reasons.items()))
    return f"{accepted}/{total} shots accepted, {frames} frames written" + (
        f" (rejections: {why})" if why else "")


def kept_frames(out: Path) -> int:
    """Frames the run wrote, over all its manifests."""
    return sum(len(shot.frames) for manifest in manifests(out) for shot in manifest.shots)
