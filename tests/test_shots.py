"""Shot split and shot filters on a clip with known cuts made from real images."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from conftest import manifests, run_cli
from fixtures import CUTS_LAYOUT


@pytest.fixture(scope="module")
def cut_shots(cuts_clip: tuple[Path, list[int]], cuts_run: tuple[Path, str]
              ) -> tuple[dict, list[int], Path]:
    """The session's default run of the cuts clip: (its manifest, the true cuts, its OUT)."""
    out, _ = cuts_run
    return manifests(out)["cuts.mp4"], cuts_clip[1], out


@pytest.mark.slow
def test_shot_boundaries_are_exact(cut_shots):
    manifest, cuts, _ = cut_shots
    starts = [s["start_frame"] for s in manifest["shots"]]
    assert len(starts) == len(CUTS_LAYOUT)
    for found, true in zip(starts[1:], cuts, strict=True):
        assert abs(found - true) <= 1
    ends = [s["end_frame"] for s in manifest["shots"]]
    assert ends[:-1] == starts[1:]
    assert ends[-1] == sum(n for _, n in CUTS_LAYOUT)


@pytest.mark.slow
def test_each_shot_gets_the_verdict_of_its_content(cut_shots):
    manifest, _, _ = cut_shots
    verdicts = [(s["status"], [r["code"] for r in s["reasons"]]) for s in manifest["shots"]]
    assert verdicts == [
        ("accepted", []),                   # Middlebury pan
        ("rejected", ["dark"]),             # black stretch
        ("rejected", ["text"]),             # title card in both views
        ("accepted", []),                   # convergence offset: negative disparities too
        ("rejected", ["disparity_range"]),  # the same view in both halves
    ]


@pytest.mark.slow
def test_reasons_carry_value_and_threshold(cut_shots):
    manifest, _, _ = cut_shots
    dark = manifest["shots"][1]["reasons"][0]
    assert dark["value"] < dark["threshold"] == manifest["recipe"]["brightness"]["min_mean_luma"]
    text = manifest["shots"][2]["reasons"][0]
    assert text["value"] > text["threshold"] == manifest["recipe"]["text"]["max_coverage"]
    assert manifest["shots"][3]["metrics"]["disparity_min"] < 0


@pytest.mark.slow
def test_per_frame_detector_scores_are_kept(cut_shots):
    manifest, _, _ = cut_shots
    frames = sum(n for _, n in CUTS_LAYOUT)
    scores = manifest["shot_scores"]
    assert scores and all(len(v) == frames for v in scores.values())
    assert any(k.startswith("hist_diff") for k in scores)


@pytest.mark.slow
def test_threshold_change_rerun_equals_fresh_run(cut_shots, tmp_path):
    manifest, _, made = cut_shots
    out = tmp_path / "out"
    shutil.copytree(made, out)
    recipe = tmp_path / "strict.toml"
    recipe.write_text("[stereo_checks]\nmin_range_px = 60.0\n")
    videos = Path(manifest["video"]["path"]).parent
    fresh = tmp_path / "fresh"
    for target in (out, fresh):
        code, output = run_cli("run", str(videos), "--out", str(target), "--workers", "1",
                               "--recipe", str(recipe), "--log-level", "warning")
        assert code == 0, output
    rerun, new = manifests(out)["cuts.mp4"], manifests(fresh)["cuts.mp4"]
    assert [s["reasons"] for s in rerun["shots"]] == [s["reasons"] for s in new["shots"]]
    assert rerun["recipe_hash"] == new["recipe_hash"] != manifest["recipe_hash"]
    assert [r["code"] for r in rerun["shots"][0]["reasons"]] == ["disparity_range"]
    assert not (out / "frames" / manifest["video"]["id"] / "shot_0000").exists()


def test_recipe_show_prints_effective_recipe(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text("[brightness]\nmin_mean_luma = 33.0\n")
    code, output = run_cli("recipe", "show", "--recipe", str(recipe))
    assert code == 0
    assert "min_mean_luma = 33.0" in output and "# recipe hash:" in output


@pytest.mark.slow
def test_letterbox_bars_are_found_cropped_and_recorded(tmp_path):
    """The Middlebury pan letterboxed: 40 px black bars above and below each 640x360 view."""
    import numpy as np

    from wsvdcurate.sample import Pair, encode, render_views, side_by_side

    def letterbox(view: np.ndarray) -> np.ndarray:
        boxed = view.copy()
        boxed[:40], boxed[-40:] = 0, 0
        return boxed

    frames = [side_by_side(letterbox(v.left), letterbox(v.right))
              for v in render_views(Pair.middlebury(), (640, 360), 20)]
    encode(tmp_path / "v" / "boxed.mp4", frames)
    (tmp_path / "r.toml").write_text("[text]\nenabled = false\n[frames]\nstride = 5\n")
    code, output = run_cli("run", str(tmp_path / "v"), "--out", str(tmp_path / "o"),
                           "--workers", "1", "--recipe", str(tmp_path / "r.toml"))
    assert code == 0, output
    m = manifests(tmp_path / "o")["boxed.mp4"]
    crop = m["crop"]
    assert crop is not None
    assert abs(crop["y"] - 40) <= 2 and abs(crop["height"] - 280) <= 4
    assert crop["x"] == 0 and crop["width"] == 320  # half SBS: a view is 320 px stored
    (shot,) = m["shots"]
    assert shot["status"] == "accepted", shot["reasons"]
    assert shot["metrics"]["middle_mean_luma"] > 60  # measured inside the crop, not on the bars
