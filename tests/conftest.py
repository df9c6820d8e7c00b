from __future__ import annotations

import json
import os
from pathlib import Path

import jsonschema
import pytest
from click.testing import CliRunner

from wsvdcurate.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = json.loads((ROOT / "manifests" / "schema" / "manifest.schema.json").read_text())


def validate(manifest: dict) -> dict:
    jsonschema.validate(manifest, SCHEMA)
    return manifest


def run_cli(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    return result.exit_code, result.output


def manifests(out: Path) -> dict[str, dict]:
    """Every manifest in out, schema-validated, keyed by the input file's name."""
    found = {}
    for path in sorted((out / "manifests").glob("*.json")):
        m = validate(json.loads(path.read_text()))
        found[Path(m["video"]["path"]).name] = m
    return found


@pytest.fixture(scope="session")
def shared() -> Path:
    """The real clips and ground-truth pairs (tests/fixtures.py: WSVD_TEST_DATA)."""
    from fixtures import require_test_data

    return require_test_data()


def pytest_sessionstart(session: pytest.Session) -> None:
    """With WSVD_REQUIRE_TEST_DATA=1 (CI), no test runs without the real test data."""
    from fixtures import SHARED

    if os.environ.get("WSVD_REQUIRE_TEST_DATA") == "1" and not SHARED.is_dir():
        pytest.exit(f"the real test data is not at {SHARED} and WSVD_REQUIRE_TEST_DATA=1: put "
                    "data/real there or set WSVD_TEST_DATA=/path/to/data/real", returncode=4)


@pytest.hookimpl(wrapper=True)
def pytest_terminal_summary(terminalreporter):
    """When tests skipped for want of the real test data, the run's last line says how many,
    why, and how to point them at it (after pytest's own count of passed and skipped)."""
    from fixtures import NO_TEST_DATA, SHARED

    yield
    skipped = terminalreporter.stats.get("skipped", [])
    missing = sum(NO_TEST_DATA in str(report.longrepr) for report in skipped)
    if missing:
        terminalreporter.config.add_cleanup(lambda: terminalreporter.write_line(
            f"{missing} tests did not run: the real test data is not at {SHARED}; run them "
            "with WSVD_TEST_DATA=/path/to/data/real make test"))



def sample_run_in(root: Path, video_name: str) -> tuple[Path, Path]:
    """The embedded sample made as root/videos/video_name and run into root/out (one worker):
    (videos, out)."""
    code, output = run_cli("sample", str(root / "videos" / video_name))
    assert code == 0, output
    code, output = run_cli("run", str(root / "videos"), "--out", str(root / "out"),
                           "--workers", "1")
    assert code == 0, output
    return root / "videos", root / "out"


@pytest.fixture
def run_copy(sample_run: tuple[Path, Path], tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the module's `sample_run` output, for a test to change: (videos, out)."""
    import shutil

    videos, out = sample_run
    shutil.copytree(out, tmp_path / "out")
    return videos, tmp_path / "out"


# wsvdcurate.train's datasets, made once per session (tests/train_data.py says how).
from train_data import made_dataset, train_out  # noqa: E402, F401
