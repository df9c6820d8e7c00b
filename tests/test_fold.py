"""fold.py: verdicts given by hand folded into a video's format, shots and manifest (pure)."""

from __future__ import annotations

from wsvdcurate.fold import effective_format, fold_overrides, shot_to_finish
from wsvdcurate.manifest import Format, Frame, Layout, Manifest, Override, Reason, Shot, VideoInfo

LR = Reason(code="lr_consistency", stage="stereo_checks", value=0.6, threshold=0.7,
            message="60.0% of pixels pass the left-right check (need 70%)")


def _frame(n: int) -> Frame:
    return Frame(frame=n, time=n / 25, image=f"frames/v/shot_0000/{n:07d}.jpg",
                 disparity=f"frames/v/shot_0000/{n:07d}.exr")


def _manifest(status: str = "ok") -> Manifest:
    accepted = Shot(index=0, start_frame=0, end_frame=10, status="accepted",
                    metrics={"lr_fraction": 0.9, "frames_kept": 2, "frames_static": 7},
                    frames=[_frame(1), _frame(2)])
    rejected = Shot(index=1, start_frame=10, end_frame=20, status="rejected", reasons=[LR],
                    metrics={"lr_fraction": 0.6})
    return Manifest(tool_version="t", status=status,
                    video=VideoInfo(path="a.mp4", id="v", sha256="0" * 64, size_bytes=1),
                    format=Format(label="sbs", confidence=1.0, scores={"sbs": 0.3}),
                    shots=[accepted, rejected] if status == "ok" else [])


def _entry(verdict: str, shot: int | None, note: str = "") -> Override:
    return Override(video="v", shot=shot, verdict=verdict, note=note, time="t")


def test_a_manual_reject_has_reason_manual_with_the_note_and_no_frames():
    folded = fold_overrides(_manifest(), [_entry("reject", 0, "warped edges")])
    shot = folded.shots[0]
    assert (shot.status, shot.override, shot.frames) == ("rejected", "reject", [])
    assert [(r.code, r.stage, r.message) for r in shot.reasons] == [
        ("manual", "review", "rejected by hand: warped edges")]
    assert shot.metrics == {"lr_fraction": 0.9}  # what was measured stays; frame counts go
    assert folded.shots[1] == _manifest().shots[1]
    assert folded.overrides == [_entry("reject", 0, "warped edges")]
    assert folded.stages_run[-1] == "review"


def test_a_manual_accept_goes_on_to_frames_and_keeps_the_reasons_it_overrules():
    checked = _manifest().shots[1]
    shot, needs_frames = shot_to_finish(checked, "accept")
    assert needs_frames and shot.status == "accepted" and shot.reasons == [LR]
    assert shot_to_finish(checked, None) == (checked, False)
    accepted = _manifest().shots[0]
    assert shot_to_finish(accepted, "reject") == (accepted, False)
    assert shot_to_finish(accepted, None) == (accepted, True)
    m = _manifest()
    m.shots[1] = shot
    folded = fold_overrides(m, [_entry("accept", 1)])
    assert (folded.shots[1].status, folded.shots[1].override) == ("accepted", "accept")
    assert folded.shots[1].reasons == [LR]


def test_not_stereo_or_a_video_reject_rejects_the_whole_video():
    for verdict, message in (("not_stereo", "not stereo, by hand: 2D"),
                             ("reject", "rejected by hand: 2D")):
        folded = fold_overrides(_manifest(), [_entry(verdict, None, "2D"), _entry("accept", 1)])
        assert folded.status == "rejected" and folded.shots == []
        assert [(r.code, r.stage, r.message) for r in folded.reasons] == [
            ("manual", "review", message)]


def test_swap_eyes_flips_the_eye_order_of_stereo_only():
    fmt = Format(label="sbs", confidence=1.0, scores={}, layout=Layout(right_first=False))
    swapped = effective_format(fmt, [_entry("swap_eyes", None)])
    assert swapped.layout.right_first and not fmt.layout.right_first
    assert effective_format(swapped, [_entry("swap_eyes", None)]).layout.right_first is False
    mono = Format(label="mono", confidence=1.0, scores={})
    assert effective_format(mono, [_entry("swap_eyes", None)]) == mono
    assert effective_format(fmt, [_entry("reject", 0)]) == fmt
    assert fold_overrides(_manifest(), [_entry("swap_eyes", None)]).format.layout.right_first


def test_no_overrides_and_failed_videos_are_left_as_they_are():
    assert fold_overrides(_manifest(), []) == _manifest()
    failed = _manifest("failed")
    folded = fold_overrides(failed, [_entry("not_stereo", None)])
    assert folded.status == "failed" and folded.reasons == []
    assert folded.overrides == [_entry("not_stereo", None)]  # still shown: it waits for a run
