"""A shot's origin (native stereo or a 2D-to-3D conversion) on real data: the real converters'
outputs and the native pairs of the shared data, judged as a run judges them
(`train_origin.measured`: rectified, then the default backend's disparity); and through `run`, a
converted clip made of a real one is rejected `converted` where the native clip is not."""

from __future__ import annotations

import json

import pytest
from conftest import manifests, run_cli
from conversions import Labelled, convert, dense_disparity, native_pairs, real_converted, working
from fixtures import SHARED, require_test_data
from train_origin import measured

from wsvdcurate.recipe import Recipe
from wsvdcurate.sample import encode, side_by_side
from wsvdcurate.stages.origin.model import load_model


def _scores(pairs: list[Labelled]) -> dict[str, float]:
    model = load_model()
    return {p.name: model.score(c) for p, c in zip(pairs, measured(pairs), strict=True)}


def test_real_converters_outputs_are_judged_converted():
    """The outputs of three converters the weights never saw: Depth Anything V2 warp-and-fill
    (spatial_maker, 3 of 3), iw3's polyline warp (2 of 2) and 3d-photo-inpainting (genji, its
    conversions faint, x_shift_range 0.0075, and upscaled: 5 of 6)."""
    require_test_data(SHARED / "converted")
    threshold = Recipe().origin.threshold
    scores = _scores(real_converted())
    caught = {name for name, score in scores.items() if score > threshold}
    assert {n for n in scores if n.startswith(("spatial_maker", "iw3"))} <= caught, scores
    assert len(caught) >= 10, scores


def test_native_photos_and_ground_truth_pairs_are_judged_native():
    """The real cameras' pairs (Middlebury, KITTI, FlyingThings, the MPO photos, StereoPi, the
    genji natives) are native; and Middlebury's conversions (not re-encoded, 3 % of the width)
    score above it, the smooth backward warp past the threshold."""
    require_test_data()
    threshold = Recipe().origin.threshold
    natives = [working(p) for p in native_pairs(clips=False)]
    scores = _scores(natives)
    assert all(score <= threshold for score in scores.values()), scores
    middlebury = next(p for p in native_pairs(clips=False) if p.name == "middlebury")
    made = []
    for way in ("forward_stretch", "backward_smooth", "half_way"):
        left, right = convert(middlebury.left, dense_disparity(middlebury), way, 0.03)
        made.append(working(Labelled(way, left, right, True, way)))
    converted = _scores(made)
    assert min(converted.values()) > scores["middlebury"], (converted, scores["middlebury"])
    assert converted["backward_smooth"] > threshold, converted


def _converted_clip(path, frames: int = 30):
    """fox.mp4's left view, converted by a forward warp with stretched holes from the default
    backend's disparity of each frame, full side by side."""
    from conversions import _ordered, _pair, clip_views

    from wsvdcurate.video import decode_frames

    fox = SHARED / "stereopix_viewer_examples" / "fox.mp4"
    out = []
    for _, rgb in decode_frames(fox, (1280, 360), 0, 25.0):
        pair = working(_ordered(_pair("fox", *clip_views(rgb, "sbs", False))))
        left, right = convert(pair.left, dense_disparity(pair), "forward_stretch", 0.025)
        out.append(side_by_side(left, right, half=False))
        if len(out) == frames:
            break
    return encode(path, out, fps=25)


@pytest.mark.slow
def test_a_converted_clip_is_rejected_and_its_native_kept(tmp_path):
    """Through `run`: the native fox.mp4 (a CG render: real stereo) is judged native, and a
    conversion of its left view is rejected `converted`, the reason carrying the score, the
    threshold and the evidence; with `action = "flag"` the conversion is kept, marked."""
    require_test_data()
    videos = tmp_path / "v"
    videos.mkdir()
    (videos / "fox.mp4").symlink_to(SHARED / "stereopix_viewer_examples" / "fox.mp4")
    _converted_clip(videos / "fox_converted.mp4")
    recipe = tmp_path / "r.toml"
    recipe.write_text("[text]\nenabled = false\n")
    out = tmp_path / "out"
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe))
    assert code == 0, output
    found = manifests(out)
    (native,) = found["fox.mp4"]["shots"]
    assert native["origin"]["label"] == "native", native["origin"]
    assert "converted" not in [r["code"] for r in native["reasons"]]
    assert found["fox.mp4"]["converted_share"] == 0.0
    (shot,) = found["fox_converted.mp4"]["shots"]
    assert shot["origin"]["label"] == "converted", shot
    (reason,) = shot["reasons"]
    assert reason["code"] == "converted" and reason["stage"] == "origin"
    assert reason["value"] == shot["origin"]["score"] > reason["threshold"] == 0.5
    assert shot["origin"]["evidence"] in reason["message"]
    assert found["fox_converted.mp4"]["converted_share"] == 1.0
    video_id = found["fox_converted.mp4"]["video"]["id"]
    evidence = out / "review" / "thumbs" / video_id / "shot_0000.origin.jpg"
    assert evidence.stat().st_size > 1000  # the review page's picture of what decided
    assert not (out / "review" / "thumbs" / found["fox.mp4"]["video"]["id"] /
                "shot_0000.origin.jpg").exists()

    # (its 30 frames move less than the static check asks: that check off here)
    recipe.write_text("[text]\nenabled = false\n[origin]\naction = \"flag\"\n"
                      "[frames]\nstatic_max_flow_px = 0.0\n")
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe))
    assert code == 0, output
    (flagged,) = manifests(out)["fox_converted.mp4"]["shots"]
    assert flagged["origin"]["label"] == "converted", flagged["reasons"]
    assert flagged["status"] == "accepted", flagged["reasons"]

    # Marked native by hand: with the origin check rejecting again, the next run keeps it
    recipe.write_text("[text]\nenabled = false\n[frames]\nstatic_max_flow_px = 0.0\n")
    code, output = run_cli("override", str(out), "fox_converted.mp4", "--shot", "0", "--native")
    assert code == 0, output
    code, output = run_cli("run", str(videos), "--out", str(out), "--workers", "1",
                           "--recipe", str(recipe))
    assert code == 0, output
    (marked,) = manifests(out)["fox_converted.mp4"]["shots"]
    assert marked["status"] == "accepted" and marked["override"] == "native", marked["reasons"]
    assert marked["origin"]["label"] == "native" and marked["frames"], marked["origin"]
    assert "converted" not in [r["code"] for r in marked["reasons"]]
    code, output = run_cli("inspect", str(out), "--what-if", "origin.threshold=0.4", "--json")
    assert code == 0 and json.loads(output)["shots_accepted_to_rejected"] == 0, output


def test_a_page_naming_a_conversion_weighs_in_but_never_decides_alone():
    """`site_says_converted` from the words uploaders and converters use (iw3's file names end
    in _LRF_Full_SBS); a native rig's page says none of them. The site's word adds
    `[origin] site_weight` to the log-odds: a borderline shot tips, a clear native stays."""
    from wsvdcurate.fetch.evidence import conversion_evidence

    said = conversion_evidence({"title": "Avatar 2D to 3D", "tags": ["Owl3D", "vr"],
                                "filename": "clip_LRF_Full_SBS.mp4",
                                "description": "converted with iw3"})
    assert said == ["title: 2D to 3D", "description: iw3", "filename: LRF_Full_SBS",
                    "tag: Owl3D"]
    assert conversion_evidence({"title": "VR180 3D hike on a dual-fisheye camera",
                                "tags": ["3D", "sbs"], "description": "shot in stereo"}) == []
    model, weight = load_model(), Recipe().origin.site_weight
    middlebury = working(next(p for p in native_pairs(clips=False) if p.name == "middlebury"))
    (cues,) = measured([middlebury])
    assert model.score(cues, weight) <= Recipe().origin.threshold
    assert model.score(cues, weight) > model.score(cues)


def test_the_screen_judges_a_conversion_before_the_download(tmp_path):
    """`fetch --screen`'s verdict on a few seconds: a pan over Middlebury's native pair is
    stereo and native; the same pan over a conversion of its left view (a smooth backward warp)
    is judged converted, which a fetch records as the status `converted`."""
    from origin_clips import pan_clip

    from wsvdcurate.fetch.download import _verdict
    from wsvdcurate.fetch.records import SourceRecord
    from wsvdcurate.fetch.screen import screen_file

    require_test_data()
    middlebury = next(p for p in native_pairs(clips=False) if p.name == "middlebury")
    left, right = convert(middlebury.left, dense_disparity(middlebury), "backward_smooth", 0.03)
    converted = pan_clip(working(Labelled("c", left, right, True, "backward_smooth")),
                         tmp_path / "converted.mp4")
    native = pan_clip(working(middlebury), tmp_path / "native.mp4")
    recipe = Recipe()
    screens = {path.stem: screen_file(path, recipe.stereo_format, 1.0, recipe.origin)
               for path in (native, converted)}
    assert screens["native"].label == screens["converted"].label == "sbs"
    assert screens["native"].origin_label == "native", screens["native"]
    assert screens["converted"].origin_label == "converted", screens["converted"]
    record = _verdict(SourceRecord(source="x", status="ok", fetched_at="now"),
                      screens["converted"])
    assert record.status == "converted" and "removed" in record.error  # screened whole
