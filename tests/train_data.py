"""The datasets wsvdcurate.train's tests and those reading a run of the sample read, made once
per session (however many xdist workers) as a user would make them.

`made_dataset`: exactly what `make dataset` makes (the embedded sample, `run` with
stages/wsvd.toml): one video, one accepted shot; `sample_run` is the same as (videos, out), for
the modules that read a run of the sample (tables, overrides, object storage). `train_out`: a
copy of it grown by two more runs into the same OUT, so that splits and the sampler have several
videos and both flow paths occur: a panned Middlebury pair with a convergence offset (default
recipe: no flow written, computed at load) and another with `frames.write_flow = true` (flow read
from its EXRs).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import built_once
from fixtures import middlebury_sbs

from wsvdcurate.cli import main

STAGES = Path(__file__).resolve().parents[1] / "stages"
SAMPLE = "wsvd_sample_sbs.mp4"  # the embedded sample, named as `make dataset` names it


def _cli(*args: str) -> None:
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output


def _run(inputs: Path, out: Path, *options: str) -> None:
    _cli("run", str(inputs), "--out", str(out), "--workers", "1", *options)


@pytest.fixture(scope="session")
def made_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    def build(root: Path) -> None:
        _cli("sample", str(root / "sample" / SAMPLE))
        _run(root / "sample", root / "dataset", "--recipe", str(STAGES / "wsvd.toml"))

    return built_once(tmp_path_factory, "make_dataset", build) / "dataset"


@pytest.fixture(scope="session")
def sample_run(made_dataset: Path) -> tuple[Path, Path]:
    """`made_dataset` as (videos, out), for the modules that read a run of the sample or rerun
    it (stages/wsvd.toml is the default recipe spelt out, so a rerun without it finds it done).
    Copy it to change it (`run_copy` in tests/conftest.py)."""
    return made_dataset.parent / "sample", made_dataset


@pytest.fixture(scope="session")
def train_out(made_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    def build(root: Path) -> None:
        out = root / "dataset"
        shutil.copytree(made_dataset, out)
        middlebury_sbs(root / "offset" / "offset.mp4", frames=12, offset_px=12.0)
        _run(root / "offset", out)
        middlebury_sbs(root / "flow" / "with_flow.mp4", frames=10, offset_px=-6.0)
        recipe = root / "write_flow.toml"
        recipe.write_text("[frames]\nwrite_flow = true\n")
        _run(root / "flow", out, "--recipe", str(recipe))

    return built_once(tmp_path_factory, "train_out", build) / "dataset"
