"""`make bench BASE=COMMIT`: the other commit is checked out once, and what runs "in" it imports
its own package, not this checkout's (the environment's editable install points here: a bench
that silently measured this tree twice would read 1.00 for any change)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def compare(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))  # benchmarks/ is the checkout's, not installed
    from benchmarks import compare

    return compare


def test_the_base_commit_is_checked_out_once_and_runs_its_own_code(compare, tmp_path):
    tree = compare.base_tree("HEAD", tmp_path)
    try:
        assert (tree / "wsvdcurate" / "__init__.py").is_file()
        assert compare.base_tree("HEAD", tmp_path) == tree  # reused, not checked out again
        child = compare.in_tree(tree, [sys.executable, "-c", "import benchmarks, wsvdcurate; "
                                       "print(wsvdcurate.__file__); print(benchmarks.__file__)"],
                                tmp_path)
        imported = [Path(line) for line in child.output.split()]
        assert all(path.is_relative_to(tree) for path in imported), imported
        assert child.cpu_s > 0
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                       check=False, capture_output=True)


def test_a_commit_that_does_not_exist_stops_the_bench(compare, tmp_path):
    with pytest.raises(subprocess.CalledProcessError):
        compare.base_tree("no-such-commit-anywhere", tmp_path)
