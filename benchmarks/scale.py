"""A dataset of the field's size: OUT/tables against reading every manifest.

An OUT of N videos is made from real manifests (the embedded sample's run, and the bench's
other runs where they are there) copied under new ids. On it: `wsvdcurate tables` (the rebuild
from the manifests alone), `inspect`, `inspect --what-if`, `frames` (its first line and
all of them) and `report` (its page and figures: at most 15 s and 1 GB at 100,000 videos), each
in a fresh process, wall and CPU seconds and the process's peak memory;
against reading every manifest, as `inspect` did before the tables.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from .common import Child, Scale, TreeMemory, console_script, ratio, run_child, table

WHAT_IF = "stereo_checks.min_lr_fraction=0.6"
READ_EVERY_MANIFEST = ("from wsvdcurate.out import LocalStore; import sys; "
                       "print(sum(1 for _ in LocalStore(sys.argv[1]).manifests()))")


def _sources(root: Path) -> list[str]:
    """The text of real manifests: the sample's run (made here if need be) and the bench's."""
    sample = root / "scale-sample"
    if not list((sample / "out" / "manifests").glob("*.json")):
        shutil.rmtree(sample, ignore_errors=True)
        script = console_script("wsvdcurate")
        subprocess.run([script, "sample", str(sample / "videos" / "sample.mp4")], check=True,
                       capture_output=True)
        subprocess.run([script, "run", str(sample / "videos"), "--out", str(sample / "out"),
                        "--workers", "1", "--log-level", "warning"], check=True,
                       capture_output=True)
    found = {p.name: p.read_text() for p in sorted(root.glob("runs/*/manifests/*.json"))}
    found |= {p.name: p.read_text() for p in (sample / "out" / "manifests").glob("*.json")}
    return list(found.values())


def make_out(root: Path, videos: int) -> tuple[Path, int]:
    """An OUT of `videos` manifests (reused when an earlier bench made it): each a real one under
    a new id (its frame paths follow); its size in bytes."""
    out = root / f"scale-{videos}"
    done = out / "made.json"
    if done.is_file():
        return out, json.loads(done.read_text())["bytes"]
    shutil.rmtree(out, ignore_errors=True)
    (out / "manifests").mkdir(parents=True)
    sources = [(json.loads(text)["video"]["id"], text) for text in _sources(root)]
    size = 0
    for n in range(videos):
        old_id, text = sources[n % len(sources)]
        new_id = hashlib.sha256(f"scale {n}".encode()).hexdigest()[:16]
        text = text.replace(old_id, new_id)
        (out / "manifests" / f"{new_id}.json").write_text(text)
        size += len(text)
    (out / "index.json").write_text("[]\n")
    done.write_text(json.dumps({"bytes": size}))
    return out, size


def frames_child(out: Path) -> tuple[Child, float, int]:
    """`wsvdcurate frames OUT`: the run, the seconds to its first line, and its lines."""
    start = time.perf_counter()
    proc = subprocess.Popen([console_script("wsvdcurate"), "frames", str(out)],
                            stdout=subprocess.PIPE, text=True)
    memory = TreeMemory(proc.pid)
    memory.start()
    assert proc.stdout is not None
    first, lines = None, 0
    for _ in proc.stdout:
        if first is None:
            first = time.perf_counter() - start
        lines += 1
    proc.stdout.close()
    os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT)
    peak = memory.stop()
    _, status, usage = os.wait4(proc.pid, 0)
    child = Child(time.perf_counter() - start, peak, os.waitstatus_to_exitcode(status), "",
                  usage.ru_utime + usage.ru_stime)
    return child, first or child.seconds, lines


def bench_scale(root: Path, scale: Scale) -> None:
    script = console_script("wsvdcurate")
    rows = []
    for videos in scale.table_videos:
        made = time.perf_counter()
        out, size = make_out(root, videos)
        made = time.perf_counter() - made
        shutil.rmtree(out / "tables", ignore_errors=True)
        rebuild = run_child([script, "tables", str(out)])
        inspect = run_child([script, "inspect", str(out)])
        what_if = run_child([script, "inspect", str(out), "--what-if", WHAT_IF])
        frames, first_s, lines = frames_child(out)
        report = run_child([script, "report", str(out)])
        baseline = (run_child([sys.executable, "-c", READ_EVERY_MANIFEST, str(out)])
                    if videos <= scale.read_all_max else None)
        for child in (rebuild, inspect, what_if, frames, report):
            if child.returncode != 0:
                print(f"warning: exit {child.returncode}: {child.output[-1500:]}")
        tables_mib = sum(p.stat().st_size for p in (out / "tables").glob("*.parquet")) / 2**20
        print(f"\n{videos} videos: {size / 2**20:.0f} MiB of manifests "
              f"({'made' if made > 1 else 'reused'} in {made:.0f} s), {lines} kept frames; "
              f"tables {tables_mib:.0f} MiB")
        rows.append((videos, "rebuild (`wsvdcurate tables`)", rebuild, None))
        rows.append((videos, "`inspect`", inspect, baseline))
        rows.append((videos, f"`inspect --what-if {WHAT_IF}`", what_if, baseline))
        rows.append((videos, f"`frames` (first line {first_s:.2f} s)", frames, baseline))
        rows.append((videos, "`report` (its page and figures, PNG and SVG)", report, None))
        if baseline is not None:
            rows.append((videos, "baseline: read every manifest", baseline, None))
    table("OUT/tables at scale (fresh process each; peak RSS of the process)",
          ["videos", "what", "wall s", "CPU s", "peak MiB", "x baseline wall"],
          [(v, what, f"{c.seconds:.2f}", f"{c.cpu_s:.2f}", f"{c.max_rss_mib:.0f}",
            f"{ratio(c.seconds, b.seconds):.3f}" if b else "-") for v, what, c, b in rows])
