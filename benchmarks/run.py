"""Throughput, memory, scaling and accuracy benchmark (`make bench`, `python -m benchmarks`).

Every number is measured on clips rendered here from the Middlebury pair (nothing is downloaded)
and printed as plain tables, with ratios against a baseline measured in the same run. Nothing is
asserted about wall-clock times: targets are reported as met or not.

    python -m benchmarks          # full: a 20 s 1080p clip and more (~5 min on 2 cores)
    python -m benchmarks --quick  # shorter clips everywhere (~2 min); says so in its output
    python -m benchmarks --out DIR  # where clips and outputs go [default: bench-out]
    python -m benchmarks --only kept-frame  # the run against the matcher alone
    python -m benchmarks --only workers     # one worker against two
    python -m benchmarks --only kept-frame --base main  # this tree against another commit

Generated clips are kept in the output folder and reused by a later run with the same settings.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from .accuracy import bench_accuracy
from .clips import make_main_clip
from .common import FULL, QUICK, Scale, decode_only, print_environment
from .compare import compare
from .decode_pass import bench_mono, bench_pass, bench_shots
from .end_to_end import bench_throughput
from .kept_frame import bench_kept_frame
from .memory import bench_memory
from .onnx_stereo import bench_onnx_stereo
from .ray_executor import bench_ray
from .scale import bench_scale
from .workers import bench_long_shot, bench_workers


class Bench:
    """One run's settings, and the main clip, made (or reused) when a section first needs it."""

    def __init__(self, out: Path, scale: Scale) -> None:
        self.out, self.scale = out, scale
        self._clip: Path | None = None
        self.frames: int | None = None  # the main clip's, once a section has decoded it

    @property
    def clip(self) -> Path:
        if self._clip is None:
            self._clip, made_s = make_main_clip(self.out, self.scale)
            print(f"\nmain clip: {self._clip} " + (
                f"(rendered and encoded in {made_s:.1f} s)" if made_s
                else "(reused from an earlier run)"))
        return self._clip

    def main_frames(self) -> int:
        if self.frames is None:
            self.frames = decode_only(self.clip)[0]
        return self.frames


def _end_to_end(bench: Bench) -> None:
    bench.frames, _ = bench_throughput(bench.clip, bench.out)


# Every section, in the order a full run runs them: --only's choices.
SECTIONS: dict[str, tuple[str, Callable[[Bench], None]]] = {
    "kept-frame": ("the run against decode + DIS medium per kept frame, with where a kept "
                   "frame's time goes", lambda b: bench_kept_frame(b.clip, b.out)),
    "pass": ("the whole-video pass against decoding alone on the main clip and a 6 s one",
             lambda b: bench_pass(b.clip, b.out, b.scale)),
    "end-to-end": ("`wsvdcurate run` against decoding alone on the main clip, and a kept "
                   "frame's cost on one thread", _end_to_end),
    "shots": ("shot detection against scenedetect's CLI",
              lambda b: bench_shots(b.clip, b.main_frames())),
    "mono": ("a mono video, rejected without a full decode", lambda b: bench_mono(b.out)),
    "memory": ("peak RSS against clip length", lambda b: bench_memory(b.out, b.scale)),
    "workers": ("one worker against two on a folder of clips",
                lambda b: bench_workers(b.out, b.scale)),
    "ray": ("the Ray executor on a loopback cluster against the local pool",
            lambda b: bench_ray(b.out, b.scale)),
    "long-shot": ("one long shot shared out in chunks", lambda b: bench_long_shot(b.out, b.scale)),
    "accuracy": ("disparity against the Middlebury ground truth",
                 lambda b: bench_accuracy(b.out, b.scale)),
    "onnx-stereo": ("the ONNX stereo adapter against bare onnxruntime",
                    lambda b: bench_onnx_stereo(b.out)),
    "scale": ("OUT/tables on OUTs of 10,000 and 100,000 videos against reading every manifest",
              lambda b: bench_scale(b.out, b.scale)),
}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help=f"shorter clips: main {QUICK.main_s:g} s instead of "
                        f"{FULL.main_s:g} s, RSS {QUICK.rss_s:g}/{4 * QUICK.rss_s:g} s, "
                        f"workers {QUICK.worker_clips} x {QUICK.worker_s:g} s")
    parser.add_argument("--out", type=Path, default=Path("bench-out"),
                        help="clips and outputs [default: bench-out]")
    parser.add_argument("--only", choices=list(SECTIONS), metavar="SECTION",
                        help="one section: " + "; ".join(
                            f"{name}, {what}" for name, (what, _) in SECTIONS.items()))
    parser.add_argument("--skip", choices=list(SECTIONS), metavar="SECTION", action="append",
                        default=[], help="leave this section out (repeatable; make bench: "
                        "scale, which make bench-scale writes to a file of its own)")
    parser.add_argument("--base", metavar="COMMIT", default=None,
                        help="compare this tree with COMMIT's (checked out once under --out), "
                        "section by section, in CPU seconds, alternating runs (make bench BASE=)")
    parser.add_argument("--figures", type=Path, default=None,
                        help="also write what it prints to this Markdown file (make bench: "
                        "docs/bench-figures.md, which docs/performance.md links)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    scale = QUICK if args.quick else FULL
    start = time.perf_counter()
    print_environment(scale, args.out)
    bench = Bench(args.out, scale)
    chosen = [name for name in SECTIONS if args.only in (None, name) and name not in args.skip]
    if args.base:
        compare(args.base, chosen, lambda: bench.clip, scale, args.out)
    else:
        for name in chosen:
            SECTIONS[name][1](bench)
    print(f"\nbenchmark finished in {time.perf_counter() - start:.0f} s")


class _Tee:
    """A stdout that also keeps what it is given."""

    def __init__(self, stream) -> None:
        self.stream, self.kept = stream, []

    def write(self, text: str) -> int:
        self.kept.append(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def main_keeping_figures(argv: Sequence[str] | None = None) -> None:
    """`main`, and with --figures what it printed written to that file, as a page includes it."""
    figures = parse_args(argv).figures
    if figures is None:
        main(argv)
        return
    tee, load_before = _Tee(sys.stdout), os.getloadavg()[0]
    with contextlib.redirect_stdout(tee):
        main(argv)
    header = "<!-- Written by `make bench` (python -m benchmarks --figures): do not edit. -->"
    # Other work on the machine slows every figure: say how busy it was.
    load = (f"Load average (1 min) {load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at "
            f"the end, on {os.cpu_count()} cores.")
    figures.write_text(f"{header}\n# Bench output\n\n{load}\n\n```\n"
                       + "".join(tee.kept).strip() + "\n```\n")
