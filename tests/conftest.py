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


# wsvdcurate.train's datasets, made once per session (tests/train_data.py says how).
from train_data import made_dataset, train_out  # noqa: E402, F401
