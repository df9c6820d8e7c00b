from __future__ import annotations

import fcntl
import itertools
import json
import os
import shutil
import signal
from collections.abc import Callable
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


def pytest_configure(config: pytest.Config) -> None:
    """The Ctrl-C tests' children must see SIGINT: a shell starts a background job (`make test
    &`, nohup) with SIGINT ignored, which every child would inherit. A handler of this process
    is reset to the default in a child that execs, where an ignored signal stays ignored."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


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



# ------------------------------------------------------------------ how the tests are spread
# `make test` runs them on pytest-xdist workers (`-n auto --dist loadgroup`, docs/testing.md),
# a group of tests (xdist_group) at a time. Unmarked, a test is in its module's group, so a
# module's fixtures (a run of its clips) are made on one worker only. Two groups wait more than
# they compute, and start first, each on a worker of its own: SERIAL, the tests that send
# signals or time themselves, one after another, as they wait on processes and clocks that two
# of them at once would race for; and RAY, the tests that start Ray clusters (each cluster lives
# in a network namespace and a RAY_TMPDIR of its own, so one beside a SERIAL test races for
# nothing but CPU).
SERIAL = pytest.mark.xdist_group("serial")
RAY = pytest.mark.xdist_group("ray")
WAITING = ("serial", "ray")


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """`-n auto`: one worker more than the cores. The WAITING groups' tests spend much of their
    time waiting (on Ray nodes starting, a browser, a signalled run stopping), and a worker per
    core left a third of the CPU idle; PYTEST_XDIST_AUTO_NUM_WORKERS still decides if set."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return int(os.environ["PYTEST_XDIST_AUTO_NUM_WORKERS"])
    return len(os.sched_getaffinity(0)) + 1


def _group(item: pytest.Item) -> str:
    return item.get_closest_marker("xdist_group").args[0]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test in a group; the WAITING groups' first, then the groups with slow tests, then
    the rest, so that the longest work starts first and what starts last is short (the
    Makefile's --no-loadscope-reorder keeps this order)."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
    slow = {_group(item) for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: (_group(item) not in WAITING, _group(item) != "ray",
                                 _group(item) not in slow))


def built_once(factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]
               ) -> Path:
    """The folder `build(folder)` makes, made once per session however many xdist workers ask:
    the first one builds it under a lock, in the folder all the session's workers share, and the
    others wait for it (pytest-xdist's documented way). Tests read it; `shutil.copytree` it to
    change it."""
    root = factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the session's, above each worker's own
    folder, done = root / name, root / f"{name}.done"
    with (root / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)  # what a build that failed left
            build(folder)
            done.touch()
    return folder


def sample_run_in(root: Path, video_name: str) -> tuple[Path, Path]:
    """The embedded sample made as root/videos/video_name and run into root/out (one worker):
    (videos, out)."""
    code, output = run_cli("sample", str(root / "videos" / video_name))
    assert code == 0, output
    code, output = run_cli("run", str(root / "videos"), "--out", str(root / "out"),
                           "--workers", "1")
    assert code == 0, output
    return root / "videos", root / "out"


@pytest.fixture(scope="session")
def cuts_clip(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[int]]:
    """`fixtures.cuts_video`, made once per session for the modules that read it: (its path,
    its true cut frames), alone in its folder. Copy it to change it."""
    from fixtures import CUTS_LAYOUT, cuts_video

    folder = built_once(tmp_path_factory, "cuts_clip", lambda root: cuts_video(root / "cuts.mp4"))
    cuts = list(itertools.accumulate(n for _, n in CUTS_LAYOUT))[:-1]
    return folder / "cuts.mp4", cuts


@pytest.fixture(scope="session")
def cuts_run(cuts_clip: tuple[Path, list[int]], tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[Path, str]:
    """`cuts_clip` run with the default recipe in one worker, once per session: (out, what the
    run printed). Copy out to change it."""
    def build(root: Path) -> None:
        code, output = run_cli("run", str(cuts_clip[0].parent), "--out", str(root / "out"),
                               "--workers", "1")
        assert code == 0, output
        (root / "run.log").write_text(output)

    root = built_once(tmp_path_factory, "cuts_run", build)
    return root / "out", (root / "run.log").read_text()


@pytest.fixture
def run_copy(sample_run: tuple[Path, Path], tmp_path: Path  # noqa: F811 (the fixture below)
             ) -> tuple[Path, Path]:
    """A copy of the module's `sample_run` output (the session's, unless the module makes one
    of its own), for a test to change: (videos, out)."""
    videos, out = sample_run
    shutil.copytree(out, tmp_path / "out")
    return videos, tmp_path / "out"


# The embedded sample's run and wsvdcurate.train's datasets, made once per session
# (tests/train_data.py says how).
from train_data import SAMPLE, made_dataset, sample_run, train_out  # noqa: E402, F401
