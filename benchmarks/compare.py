"""This tree against another commit on the same machine (`--base COMMIT`, `make bench BASE=`).

The other tree is checked out once into the output folder (`git worktree add`) and run from
there with PYTHONPATH pointing at it, in this environment. Each measurement runs in a fresh
process per tree, the trees alternating, and is compared in CPU seconds (user + system of the
process and every process it waited for), which other work on the machine moves much less than
wall time. The kept frame is compared as the issue measures it: `wsvdcurate run --workers 1
--threads 1` on the main clip, and its profile (one chunk in line) step by step; every other
section as the whole section's CPU seconds.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from .common import ROOT, Child, Scale, kept_frames, ratio, run_child, span, table

ROUNDS = 2  # each tree's runs of each measurement, alternating with the other's

# The kept frame's profile, run in the tree on the path (its own benchmarks package), timed in
# CPU seconds of every thread (time.process_time), its steps and its totals alike: in line,
# the only other threads at work are the libraries' own on its behalf (OpenEXR's compression).
_PROFILE = """
import cProfile, json, sys, time, types
from pathlib import Path
import benchmarks.kept_frame as kept_frame
from wsvdcurate.recipe import load_recipe
wall_profile = cProfile.Profile
cProfile.Profile = lambda: wall_profile(time.process_time)
kept_frame.time = types.SimpleNamespace(perf_counter=time.process_time)
rows, inline, worker, kept = kept_frame.step_costs(Path(sys.argv[1]), load_recipe())
print("PROFILE " + json.dumps({"rows": rows, "inline": inline, "worker": worker}))
"""


def base_tree(commit: str, out: Path) -> Path:
    """The commit checked out under out (once: a later run reuses it)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{commit}^{{commit}}"],
                         check=True, capture_output=True, text=True).stdout.strip()
    tree = (out / f"base-{sha[:12]}").resolve()
    if not (tree / "wsvdcurate").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), sha],
                       check=True, capture_output=True, text=True)
    return tree


def in_tree(tree: Path, command: Sequence[str], out: Path) -> Child:
    """A command run with `tree` first on the path, from `out`; its CPU seconds and output."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out.mkdir(parents=True, exist_ok=True)
    child = run_child(command, env, cwd=out)
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} in {tree} exited {child.returncode}:\n"
                           f"{child.output[-2000:]}")
    return child


def alternating(trees: dict[str, Path], measure) -> dict[str, list]:
    """measure(name, tree) ROUNDS times per tree, the trees taking turns."""
    results: dict[str, list] = {name: [] for name in trees}
    for _ in range(ROUNDS):
        for name, tree in trees.items():
            results[name].append(measure(name, tree))
    return results


def compare_kept_frame(trees: dict[str, Path], clip: Path, out: Path) -> None:
    """The run at one worker and one thread, and the profile of one chunk, in both trees."""
    def run(name: str, tree: Path) -> tuple[Child, int]:
        dest = out / "compare" / name.replace(" ", "-") / "kept_t1"
        shutil.rmtree(dest, ignore_errors=True)
        child = in_tree(tree, [sys.executable, "-m", "wsvdcurate.cli", "run", str(clip),
                               "--out", str(dest), "--workers", "1", "--threads", "1",
                               "--force", "--log-level", "warning"], out)
        return child, kept_frames(dest)

    def profile(name: str, tree: Path) -> dict:
        child = in_tree(tree, [sys.executable, "-c", _PROFILE, str(clip)], out)
        line = next(x for x in child.output.splitlines() if x.startswith("PROFILE "))
        return json.loads(line.removeprefix("PROFILE "))

    runs, profiles = alternating(trees, run), alternating(trees, profile)
    this, base = trees
    cpu = {name: [child.cpu_s for child, _ in runs[name]] for name in trees}
    kept = {name: runs[name][0][1] for name in trees}
    rows = [("`wsvdcurate run --workers 1 --threads 1`, CPU s", span(cpu[this]), span(cpu[base]),
             ratio(min(cpu[this]), min(cpu[base]))),
            ("  wall s", span([c.seconds for c, _ in runs[this]]),
             span([c.seconds for c, _ in runs[base]]), ""),
            ("  kept frames", kept[this], kept[base], "")]
    rows += _profile_rows(profiles, this, base)
    table(f"this tree against {base} on {clip.name}: kept frames ({ROUNDS} alternating runs "
          "each; ratio of the lowest)", ["measure", this, base, "this / base"], rows)
    print("profile: one chunk in line as `--only kept-frame` profiles it, in CPU ms (all "
          "threads) per kept frame; the run: user + system seconds of the whole process.")


def _profile_rows(profiles: dict[str, list[dict]], this: str, base: str) -> list[tuple]:
    """Each step's ms per kept frame in both trees (a step one tree lacks reads 0), then the
    chunk in line and as a worker runs it."""
    def per_step(profile: dict) -> dict[str, float]:
        return dict(profile["rows"]) | {"total, all in line": profile["inline"],
                                        "as a worker runs it": profile["worker"]}

    ms = {name: [per_step(p) for p in runs] for name, runs in profiles.items()}
    steps = dict.fromkeys(step for runs in ms.values() for p in runs for step in p)
    rows = []
    for step in steps:
        mine, theirs = ([p.get(step, 0.0) for p in ms[name]] for name in (this, base))
        rows.append((f"profile: {step}, ms per kept frame", span(mine), span(theirs),
                     ratio(min(mine), min(theirs)) if min(theirs) > 0 else ""))
    return rows


def compare_section(trees: dict[str, Path], section: str, scale: Scale, out: Path) -> None:
    """A whole section's CPU seconds in each tree (its own baselines included)."""
    def run(name: str, tree: Path) -> Child:
        args = ["--only", section, "--out", str(out.resolve())] + (
            ["--quick"] if scale.name == "quick" else [])
        return in_tree(tree, [sys.executable, "-m", "benchmarks", *args], tree)

    results = alternating(trees, run)
    this, base = trees
    cpu = {name: [c.cpu_s for c in results[name]] for name in trees}
    table(f"this tree against {base}: section {section} ({ROUNDS} alternating runs each)",
          ["measure", this, base, "this / base"],
          [("CPU s", span(cpu[this]), span(cpu[base]), ratio(min(cpu[this]), min(cpu[base]))),
           ("wall s", span([c.seconds for c in results[this]]),
            span([c.seconds for c in results[base]]), "")])


def compare(commit: str, sections: Sequence[str], clip_of, scale: Scale, out: Path) -> None:
    """Every section in `sections` in this tree and in `commit`'s, as ratios of the two."""
    out = out.resolve()  # the children run from elsewhere
    tree = base_tree(commit, out)
    trees = {"this tree": ROOT, f"base {tree.name.removeprefix('base-')}": tree}
    print(f"\nbase tree: {tree} (commit {commit}); this tree: {ROOT}")
    for section in sections:
        if section == "kept-frame":
            compare_kept_frame(trees, clip_of().resolve(), out)
        else:
            compare_section(trees, section, scale, out)
