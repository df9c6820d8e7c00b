from __future__ import annotations

import json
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
    from fixtures import SHARED

    if not SHARED.is_dir():
        pytest.skip(f"real data not found at {SHARED}")
    return SHARED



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
