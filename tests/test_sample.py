"""The embedded sample (`make dataset`'s clip) and the recipes in stages/, run as a user would."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import manifests, run_cli

pytestmark = pytest.mark.slow

STAGES = Path(__file__).resolve().parents[1] / "stages"
VERDICTS = [("accepted", []), ("rejected", ["dark"]), ("rejected", ["text"]),
            ("rejected", ["disparity_range"])]


def _verdicts(manifest: dict) -> list[tuple[str, list[str]]]:
    return [(s["status"], [r["code"] for r in s["reasons"]]) for s in manifest["shots"]]


def _run(sample: Path, out: Path, *recipe: str) -> dict:
    """`wsvdcurate run` on the sample into out; its one manifest."""
    code, output = run_cli("run", str(sample), "--out", str(out), "--workers", "1", *recipe)
    assert code == 0, output
    (manifest,) = manifests(out).values()
    return manifest


def _files(out: Path, pattern: str) -> dict[Path, tuple[int, int]]:
    return {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in out.rglob(pattern)}


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("sample")
    code, output = run_cli("sample", str(folder / "wsvd_sample_sbs.mp4"))
    assert code == 0, output
    return folder


def test_sample_shows_each_verdict_and_preview_keeps_them_with_a_tenth_of_the_frames(
        sample, tmp_path):
    out = tmp_path / "dataset"
    full = _run(sample, out, "--recipe", str(STAGES / "wsvd.toml"))
    assert full["format"]["label"] == "sbs" and _verdicts(full) == VERDICTS
    all_frames = [f["frame"] for f in full["shots"][0]["frames"]]
    assert len(all_frames) >= 30
    # The training list: one line per kept frame, with files that exist.
    code, output = run_cli("frames", str(out), "--absolute")
    rows = [json.loads(line) for line in output.splitlines()]
    assert code == 0 and [r["frame"] for r in rows] == all_frames
    assert all(Path(r["image"]).is_file() and Path(r["disparity"]).is_file() for r in rows)
    assert {(r["video"], r["shot"]) for r in rows} == {(full["video"]["id"], 0)}

    # Preview into the same OUT: the same verdicts, every 10th frame, the shots' checks reused,
    # and the frames preview does not keep are gone from frames/.
    checks = _files(out / "cache", "*.check.json")
    assert len(checks) == 4
    preview = _run(sample, out, "--recipe", str(STAGES / "preview.toml"))
    assert preview["recipe"]["name"] == "preview" and _verdicts(preview) == VERDICTS
    kept = [f["frame"] for f in preview["shots"][0]["frames"]]
    assert kept == [f for f in all_frames if f % 10 == 0] and len(kept) >= 3
    assert _files(out / "cache", "*.check.json") == checks
    written = {p.relative_to(out).as_posix() for p in (out / "frames").rglob("*") if p.is_file()}
    named = {path for f in preview["shots"][0]["frames"] for path in (f["image"], f["disparity"])}
    assert written == named

    # And back: the full recipe again equals its first run (timing aside).
    again = _run(sample, out)
    volatile = {"timing"}
    assert ({k: v for k, v in again.items() if k not in volatile}
            == {k: v for k, v in full.items() if k not in volatile})
    index = json.loads((out / "index.json").read_text())
    assert [row["status"] for row in index] == ["ok"]
