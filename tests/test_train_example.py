"""docs/training.md's worked example, run as written on `make dataset`'s output: the loss falls."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

TRAINING = Path(__file__).resolve().parents[1] / "docs" / "training.md"


def _example() -> str:
    """The first python block of docs/training.md."""
    return re.search(r"```python\n(.*?)```", TRAINING.read_text(), re.DOTALL).group(1)


def test_training_page_example_lowers_the_nmg_loss(made_dataset, tmp_path):
    (tmp_path / "dataset").symlink_to(made_dataset)
    # One torch thread: on a busy 2-core machine, OpenMP's spinning threads cost 5x.
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", _example()], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    seconds = time.monotonic() - started
    assert result.returncode == 0, result.stderr
    losses = [float(x) for x in re.findall(r"mean NMG loss ([0-9.]+)", result.stdout)]
    assert len(losses) == 3, result.stdout
    assert losses[-1] < 0.95 * losses[0] and losses[1] < losses[0], result.stdout
    print(f"docs/training.md example: {seconds:.1f} s, epoch losses {losses}")
