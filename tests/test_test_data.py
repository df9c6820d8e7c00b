"""The real test data is named, never silently missing: WSVD_TEST_DATA points at it, a run
without it ends with one line that counts what did not run, and CI's setting fails the run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Tests that read the real clips, and nothing else of the suite: the run takes a second.
NEEDS_DATA = ["tests/test_shots_real.py", "-k", "testvideo or fades or counter"]


def _pytest(tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    settings = {k: v for k, v in os.environ.items() if not k.startswith("WSVD_")}
    settings.update(env)
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider",
                           "--rootdir", str(ROOT), *NEEDS_DATA], cwd=ROOT, env=settings,
                          capture_output=True, text=True, timeout=300)


def test_without_the_data_the_run_ends_saying_what_did_not_run_and_how_to_run_it(tmp_path):
    missing = tmp_path / "no-data-here"
    done = _pytest(tmp_path, WSVD_TEST_DATA=str(missing))
    assert done.returncode == 0, done.stdout[-2000:]
    last = done.stdout.strip().splitlines()[-1]
    count = int(last.split()[0])
    assert count >= 4 and f"{count} skipped" in done.stdout, done.stdout[-2000:]
    assert last == (f"{count} tests did not run: the real test data is not at {missing}; run "
                    "them with WSVD_TEST_DATA=/path/to/data/real make test")


def test_ci_s_setting_fails_the_run_without_the_data(tmp_path):
    missing = tmp_path / "no-data-here"
    done = _pytest(tmp_path, WSVD_TEST_DATA=str(missing), WSVD_REQUIRE_TEST_DATA="1")
    assert done.returncode == 4, done.stdout[-2000:]
    assert f"the real test data is not at {missing}" in done.stdout + done.stderr
    assert " passed" not in done.stdout


def test_the_setting_points_the_tests_at_the_data(tmp_path):
    from fixtures import DEFAULT_TEST_DATA, SHARED

    expected = Path(os.environ.get("WSVD_TEST_DATA") or DEFAULT_TEST_DATA)
    assert expected == SHARED
    assert ROOT.parent / "shared" / "data" / "real" == DEFAULT_TEST_DATA
