"""A video's manifest from what its units found: a pure function of the job and the recipe.

The run writes it (`record.finish`) once every shot is in; verdicts given by hand are folded
in after (`fold.fold_overrides`).
"""

from __future__ import annotations

import time

from .. import __version__
from ..manifest import ErrorInfo, Format, Manifest, Reason
from ..recipe import Recipe
from ..stages.stereo_format import STEREO_LABELS
from ..units.geometry import crop_of, disparity_scale
from .jobs import VideoJob
from .keys import flow_identity

SHOT_STAGES = ["shots", "letterbox", "brightness", "rectify", "text", "stereo_checks", "frames"]


def build_manifest(job: VideoJob, recipe: Recipe, recipe_hash: str) -> Manifest:
    info = job.info
    if job.probe is not None:
        p = job.probe
        info = info.model_copy(update={
            "width": p.width, "height": p.height, "fps": p.fps, "frame_count": p.frame_count,
            "duration": p.duration, "codec": p.codec, "warnings": list(p.warnings),
        })
    manifest = Manifest(
        tool_version=__version__, video=info, status="ok",
        recipe=recipe.model_dump(mode="json"), recipe_hash=recipe_hash,
        timing={"wall": round(time.monotonic() - job.started, 3)},
    )
    if job.error is not None:
        manifest.status = "failed"
        manifest.error = ErrorInfo(code=job.error.code, message=job.error.message)
        manifest.stages_run = ["ingest"]
        return manifest
    return _fill(manifest, job, recipe)


def _fill(manifest: Manifest, job: VideoJob, recipe: Recipe) -> Manifest:
    analysis = job.analysis
    assert analysis is not None
    fmt = analysis.format
    manifest.format = fmt
    manifest.stages_run = ["ingest", "stereo_format"]
    if fmt.label == "mono":
        manifest.status = "rejected"
        code = "unsupported_format" if unsupported_packing(fmt) else "not_stereo"
        manifest.reasons = [format_reason(code, fmt, recipe)]
        return manifest
    if fmt.label == "anaglyph":
        manifest.status = "rejected"
        manifest.reasons = [format_reason("unsupported_format", fmt, recipe)]
        return manifest
    manifest.stages_run += (SHOT_STAGES if not recipe.origin.enabled
                            else [*SHOT_STAGES[:-1], "origin", SHOT_STAGES[-1]])
    manifest.shot_scores = analysis.shot_scores
    manifest.crop = crop_of(analysis.bars, fmt)
    if job.probe is not None and fmt.projection == "perspective":  # views: each has focal_px
        manifest.disparity_scale = disparity_scale(job.probe, fmt,
                                                   recipe.stereo_checks.working_width)
    manifest.shots = [job.shots[i] for i in sorted(job.shots)]
    manifest.converted_share = converted_share(manifest.shots)
    # From the workers: the parent never loads a model just to describe it.
    ran = job.flow or {"backend": recipe.flow.backend.partition(":")[0]}
    manifest.flow = {**ran, **flow_identity(recipe)}
    return manifest


def converted_share(shots: list) -> float | None:
    """The share of the shots judged native or converted that were judged converted."""
    judged = [s.origin.label for s in shots if s.origin is not None and s.origin.label != "unknown"]
    return round(judged.count("converted") / len(judged), 4) if judged else None


def unsupported_packing(fmt: Format) -> str | None:
    """A stereo packing the file declares that has no views to split side by side or top and
    bottom (frame-sequential, interleaved lines or columns, checkerboard), if any."""
    packing = fmt.container.packing if fmt.container else None
    if packing in (None, "2d", "unspecified", *STEREO_LABELS):
        return None
    return packing


def format_reason(code: str, fmt: Format, recipe: Recipe) -> Reason:
    cfg = recipe.stereo_format
    if code == "not_stereo":
        best = max(fmt.scores.get("sbs", 0.0), fmt.scores.get("top_bottom", 0.0))
        return Reason(code="not_stereo", stage="stereo_format", value=best,
                      threshold=cfg.min_stereo_score,
                      message=f"no left/right views: best stereo match score {best:.3f} < "
                      f"{cfg.min_stereo_score:g} (the halves do not match point to point)")
    packing = unsupported_packing(fmt)
    if packing == "h264_mvc":
        return Reason(code="unsupported_format", stage="stereo_format", value=None,
                      threshold=None,
                      message="the stream is H.264 MVC (Annex H, as on 3D Blu-ray: subset SPS "
                      "and coded slice extension NAL units); only its base view, one eye, can be "
                      "decoded here: convert it to MV-HEVC or side-by-side with a tool that "
                      "decodes MVC (e.g. FRIMDecode, or edge264) and run that")
    if packing is not None:
        return Reason(code="unsupported_format", stage="stereo_format", value=None,
                      threshold=None,
                      message=f"the file declares {packing} stereo packing; only side-by-side "
                      "and top-bottom are supported: convert it (e.g. FFmpeg's stereo3d filter "
                      "to sbsl) and run that")
    score = fmt.scores.get("anaglyph", 0.0)
    return Reason(code="unsupported_format", stage="stereo_format", value=score,
                  threshold=cfg.min_anaglyph_score,
                  message="red-cyan anaglyph: the views cannot be separated cleanly; "
                  "find a side-by-side version of this video")
