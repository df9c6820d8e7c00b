"""Verdicts given by hand, folded into what the run decided: pure functions of a video's
overrides (`overrides.py`) and its format, shots or manifest.

The runner asks two things before it works: which eye order to decode with
(`effective_format`) and whether a checked shot still needs its frames (`shot_to_finish`).
Once the work is done, `fold_overrides` writes the verdicts into the manifest: a manual reject
is `rejected` with reason `manual` (stage `review`, the note in its message) and no frames; a
manual accept keeps the automatic reasons it overruled; a shot marked native loses its
`converted` reason, and its origin label says native.
"""

from __future__ import annotations

from .manifest import Format, Manifest, Override, Reason, Shot
from .stages.stereo_format import STEREO_LABELS

REVIEW_STAGE = "review"
_FRAME_METRICS = ("frames_kept", "frames_static")
_VIDEO_MESSAGES = {
    "not_stereo": "not stereo, by hand",
    "reject": "rejected by hand",
}


def video_override(overrides: list[Override]) -> Override | None:
    """The entry about the video as a whole, if any."""
    return next((e for e in overrides if e.shot is None), None)


def shot_overrides(overrides: list[Override]) -> dict[int, Override]:
    """The entries about single shots, by shot index."""
    return {e.shot: e for e in overrides if e.shot is not None}


def rejects_video(overrides: list[Override]) -> bool:
    """Rejected as a whole by hand (`not_stereo` or `reject`): none of its shots is worked on."""
    entry = video_override(overrides)
    return entry is not None and entry.verdict in _VIDEO_MESSAGES


def effective_format(fmt: Format, overrides: list[Override]) -> Format:
    """The format the shots are worked with: a `swap_eyes` flips the detected eye order."""
    entry = video_override(overrides)
    if entry is None or entry.verdict != "swap_eyes" or fmt.label not in STEREO_LABELS:
        return fmt
    layout = fmt.layout.model_copy(update={"right_first": not fmt.layout.right_first})
    return fmt.model_copy(update={"layout": layout})


def shot_to_finish(checked: Shot, verdict: str | None) -> tuple[Shot, bool]:
    """A shot after its checks, as the work goes on: the shot, and whether its frames are to be
    computed. A manual accept overrules a shot-level check (the reasons stay); a manual reject
    stops it before its frames."""
    if verdict == "reject":
        return checked, False
    if verdict == "accept" and checked.status == "rejected":
        return checked.model_copy(update={"status": "accepted"}), True
    if verdict == "native":
        native = mark_native(checked)
        return native, native.status == "accepted"
    return checked, checked.status == "accepted"


def mark_native(shot: Shot) -> Shot:
    """A shot whose origin a person says is native: labelled so (its score and cues as they were
    measured), without a `converted` reason; accepted where that was its only one."""
    reasons = [r for r in shot.reasons if r.code != "converted"]
    origin = (shot.origin.model_copy(update={"label": "native"}) if shot.origin is not None
              else None)
    status = "accepted" if shot.status == "accepted" or not reasons else "rejected"
    return shot.model_copy(update={"origin": origin, "reasons": reasons, "status": status})


def manual_reason(entry: Override, what: str) -> Reason:
    note = entry.note.strip()
    return Reason(code="manual", stage=REVIEW_STAGE, value=None, threshold=None,
                  message=f"{what}: {note}" if note else f"{what} (no note)")


def fold_shot(shot: Shot, entry: Override | None) -> Shot:
    """One shot with its manual verdict: a reject has no frames and ends with reason `manual`."""
    if entry is None:
        return shot
    if entry.verdict == "native":
        return mark_native(shot).model_copy(update={"override": "native"})
    if entry.verdict != "reject":
        return shot.model_copy(update={"override": "accept"})
    metrics = {k: v for k, v in shot.metrics.items() if k not in _FRAME_METRICS}
    return shot.model_copy(update={
        "status": "rejected", "override": "reject", "frames": [], "metrics": metrics,
        "reasons": [*shot.reasons, manual_reason(entry, "rejected by hand")],
    })


def fold_overrides(manifest: Manifest, overrides: list[Override]) -> Manifest:
    """The manifest with the video's manual verdicts in it (a failed video stays failed: it
    had no verdict to overrule)."""
    folded = manifest.model_copy(deep=True)
    folded.overrides = list(overrides)
    if not overrides or folded.status == "failed":
        return folded
    folded.stages_run = [*folded.stages_run, REVIEW_STAGE]
    if folded.format is not None:
        folded.format = effective_format(folded.format, overrides)
    entry = video_override(overrides)
    if rejects_video(overrides) and entry is not None:
        folded.status, folded.shots = "rejected", []
        folded.reasons = [*folded.reasons, manual_reason(entry, _VIDEO_MESSAGES[entry.verdict])]
        return folded
    by_shot = shot_overrides(overrides)
    folded.shots = [fold_shot(s, by_shot.get(s.index)) for s in folded.shots]
    return folded
