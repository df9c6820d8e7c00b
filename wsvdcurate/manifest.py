"""Manifest models (the contract other tools rely on) and their JSON Schema; the store writes
manifests (`out.OutStore.write_manifest`), so nothing here imports it.

Field names and reason codes here are listed in manifests/README.md (the contract); rename nothing.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION = "1.0"

ReasonCode = Literal[
    "not_stereo",
    "unsupported_format",
    "dark",
    "text",
    "vertical_disparity",
    "disparity_range",
    "lr_consistency",
    "misaligned",
    "converted",
    "static",
    "flow_error",
    "manual",
]
FormatLabel = Literal["sbs", "top_bottom", "multiview", "anaglyph", "mono"]
VideoStatus = Literal["ok", "rejected", "failed"]
ShotStatus = Literal["accepted", "rejected"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Reason(_Model):
    """Why something was rejected: a stable code, the measured value and the threshold."""

    code: ReasonCode
    stage: str
    value: float | None = None
    threshold: float | None = None
    message: str


class Override(_Model):
    """A verdict given by hand (OUT/overrides.json): `review --serve` or `override`."""

    video: str = Field(description="the video's id")
    shot: int | None = Field(None, description="the shot's index; null: the whole video")
    verdict: Literal["accept", "reject", "native", "swap_eyes", "not_stereo"] = Field(
        description="shots: accept, reject, native (its second view was shot by a second "
        "camera, whatever [origin] judged); videos: reject, swap_eyes, not_stereo"
    )
    note: str = ""
    time: str = Field("", description="when it was given, ISO 8601 UTC")


class ErrorInfo(_Model):
    """Why a video could not be processed; `message` says what to do about it."""

    code: str
    message: str


class SourceInfo(_Model):
    """Where a fetched video came from (`wsvdcurate fetch`: its line of sources.jsonl)."""

    url: str = Field(description="the video's page (or the URL fetched)")
    id: str | None = Field(None, description="the site's video id")
    extractor: str | None = Field(None, description="yt-dlp's name for the site")
    title: str | None = None
    uploader: str | None = None
    license: str | None = Field(None, description="as the site states it; its terms apply")
    upload_date: str | None = Field(None, description="YYYYMMDD")
    start: float | None = Field(None, description="clip range asked for, seconds")
    end: float | None = None
    clip_start_s: float | None = Field(
        None, description="where the file starts in the source video, seconds (a clip is cut "
        "at the key frame at or before `start`): source time = this + the frame's time")
    site_says_stereo: bool | None = Field(
        None, description="the site marks the video 3D/VR (its title, tags or formats); true "
        "with format `mono` means the format fetched carries one eye: fetch another")
    site_says_converted: bool | None = Field(
        None, description="the site's title, description, tags or file name name a 2D-to-3D "
        "conversion or a converter; it weighs in on each shot's origin (`[origin] site_weight`)")

    def line(self) -> str:
        """Where the video came from, in one line: page, title, uploader, licence, clip."""
        parts = [self.url]
        if self.title:
            parts.append(f'"{self.title}"')
        if self.uploader:
            parts.append(f"by {self.uploader}")
        if self.license:
            parts.append(f"licence: {self.license}")
        if self.start is not None or self.end is not None:
            end = "end" if self.end is None else f"{self.end:g} s"
            clip = f"clip {self.start or 0:g} s to {end}"
            if self.clip_start_s is not None:
                clip += f" (the file starts at {self.clip_start_s:g} s, a key frame)"
            parts.append(clip)
        return ", ".join(parts)


class VideoInfo(_Model):
    path: str = Field(description="the input path as given on the command line")
    id: str = Field(description="content id: the first 16 hex digits of sha256")
    sha256: str
    size_bytes: int
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    frame_count: int | None = None
    duration: float | None = Field(None, description="seconds")
    codec: str | None = None
    duplicates: list[str] = Field(
        default_factory=list, description="other input paths with the same content"
    )
    source: SourceInfo | None = Field(
        None, description="where it was fetched from, when a sources.jsonl beside it says"
    )
    warnings: list[str] = Field(
        default_factory=list, description="what had to be assumed about the file (a raw "
        "stream's frame rate), and what to do about it"
    )


class Layout(_Model):
    """Where the views are in a frame and how to un-squeeze them to display aspect."""

    half: bool | None = Field(None, description="half (squeezed) rather than full resolution")
    squeeze_x: float = Field(1.0, description="display width / stored width of one view")
    squeeze_y: float = Field(1.0, description="display height / stored height of one view")
    view_width: int | None = Field(None, description="stored width of one view, source px")
    view_height: int | None = Field(None, description="stored height of one view, source px")
    right_first: bool = Field(
        False, description="the right view is stored first (left or top), as the container says"
    )


class ContainerStereo(_Model):
    """What the file itself declares: FFmpeg's stereo-3D and spherical-mapping side data (MP4
    st3d/sv3d boxes, Matroska StereoMode, the H.264/HEVC frame-packing SEI)."""

    packing: str | None = Field(
        None, description="sbs, top_bottom, 2d, frame_sequence, ... as declared; multiview: "
        "both eyes coded in one stream (MV-HEVC); h264_mvc: H.264 MVC; null: none"
    )
    right_first: bool = Field(False, description="declared with the right view first (for "
                              "multiview: the base view is the right eye)")
    projection: str | None = Field(
        None, description="equirectangular, half_equirectangular, fisheye, ...; null: none"
    )
    baseline_mm: float | None = Field(
        None, description="the rig's baseline, as the stream gives it (MV-HEVC); null: not given")
    hfov_deg: float | None = Field(
        None, description="each eye's horizontal field of view, degrees (MV-HEVC); null: not "
        "given. With the baseline, depth = f x B / d, f = working width / 2 / tan(hfov / 2)")


class EyeOrder(_Model):
    """Which stored view is the left eye, and what decided it."""

    right_first: bool = Field(description="the right eye's view is stored first (left or top)")
    source: Literal["container", "content", "recipe", "default"] = Field(
        description="the file's metadata, the occlusion strips of the content, the recipe's "
        "eye_order, or left first for want of evidence"
    )
    score: float = Field(
        0.0, ge=-1, le=1, description="occlusion strips' vote: +1 all say the first stored view "
        "is the left eye, -1 all say it is the right eye"
    )
    votes: int = Field(0, ge=0, description="occlusion strips that voted, over the samples")
    confidence: float = Field(0.0, ge=0, le=1, description="how clear the content's vote is")
    warning: str | None = Field(None, description="content and container disagree")
    matcher: str | None = Field(
        None, description="the flow backend that matched the samples for the occlusion vote "
        "(recipe stereo_format.eye_order_matcher: sgbm, the built-in matcher, unless it asks "
        "for the [flow] backend); null where no vote was taken (the recipe forced the order) "
        "or in manifests written before it")


class Format(_Model):
    label: FormatLabel
    confidence: float = Field(ge=0.0, le=1.0)
    scores: dict[str, float] = Field(description="per-label scores, each in [0, 1]")
    layout: Layout = Field(default_factory=Layout)
    frames_sampled: int = 0
    source: Literal["content", "container"] = Field(
        "content", description="what decided the label: the frames, or the container's metadata"
    )
    container: ContainerStereo | None = Field(
        None, description="the container's stereo metadata; null when it declares none"
    )
    projection: Literal["perspective", "equirect_360", "equirect_180"] = Field(
        "perspective", description="each eye's projection"
    )
    projection_source: Literal["file", "recipe", "container", "default"] = Field(
        "default", description="stereo_format.projection_of, stereo_format.projection, the "
        "container's spherical metadata, or perspective for want of one"
    )
    eye_order: EyeOrder | None = Field(
        None, description="how layout.right_first was decided; null for a video not stereo"
    )


class Rectification(_Model):
    """The right view's correction of a shot (`[rectify]`), in pixels of the view the frames are
    written at: the right view as decoded is the corrected one rolled by `roll_deg`, scaled
    vertically by `scale_y` and shifted down by `offset_y_px` (docs/rectify.md)."""

    applied: bool = Field(
        description="the right view was corrected before any disparity; false: below the noise "
        "floor, too few matches, or [rectify] off"
    )
    offset_y_px: float = 0.0
    roll_deg: float = 0.0
    scale_y: float = 1.0
    keystone: float = Field(0.0, description="vertical scale change per px of x (if fitted)")
    matches: int = Field(0, description="point matches the correction levels (all found, if none)")
    residual_before_px: float | None = Field(
        None, description="median |vertical offset| of those matches as decoded"
    )
    residual_after_px: float | None = Field(
        None, description="the same once corrected (as before where not applied)"
    )
    largest_shift_px: float | None = Field(
        None, description="how far the correction moves a pixel (at a corner)"
    )

    def line(self) -> str:
        """The correction in one line, as `inspect --video` prints it under its shot."""
        if self.residual_before_px is None:
            return f"right view not corrected: {self.matches} matches, too few agree on a rig"
        made = (f"offset {self.offset_y_px:+.2f} px, roll {self.roll_deg:+.3f}\N{DEGREE SIGN}, "
                f"vertical scale {self.scale_y:.4f}")
        if not self.applied:
            return f"right view left as decoded: {made} is under the noise floor"
        return (f"right view corrected: {made} ({self.matches} matches; vertical residual "
                f"{self.residual_before_px:.2f} \N{RIGHTWARDS ARROW} "
                f"{self.residual_after_px:.2f} px)")


class Origin(_Model):
    """Whether a shot's second view was shot by a second camera or made from the first by a
    2D-to-3D converter (`[origin]`, docs/origin.md)."""

    label: Literal["native", "converted", "unknown"] = Field(
        description="unknown: too little texture to judge"
    )
    score: float = Field(description="the probability of a conversion by the shipped weights, 0-1")
    cues: dict[str, float] = Field(
        default_factory=dict, description="each cue's value, as measured (docs/origin.md)"
    )
    evidence: str = Field("", description="the cues that decided, in words")


class Crop(_Model):
    """Letterbox/pillarbox crop of one view, in source pixels of that view."""

    x: int
    y: int
    width: int
    height: int


class DisparityScale(_Model):
    """What one pixel of a frame's EXR disparity is in the source video's pixels (horizontal).

    Disparity is computed on un-squeezed views `working_width` px wide, so for half side by side
    a working pixel is fewer stored pixels than display pixels: display = stored x squeeze_x.
    """

    working_width: int = Field(description="width of one view as its disparity was computed, px")
    working_height: int = Field(description="height of one view as its disparity was computed")
    stored_px_per_px: float = Field(
        description="source pixels as stored in the file (squeezed: half SBS views are half "
        "as wide) per working pixel; disparity x this = disparity between the stored views"
    )
    display_px_per_px: float = Field(
        description="un-squeezed (display aspect) source pixels per working pixel; "
        "stored_px_per_px x layout.squeeze_x"
    )


class Frame(_Model):
    frame: int = Field(description="source frame number")
    time: float = Field(description="seconds")
    image: str = Field(description="left view image, relative to the output root")
    disparity: str = Field(description="EXR with disparity, vertical, valid, matched; relative "
                           "path")
    flow: str | None = Field(None, description="temporal flow EXR, when written")
    max_flow: float | None = Field(None, description="robust max temporal flow, px")
    valid_fraction: float | None = Field(
        None, description="share of the frame's pixels marked valid in its EXR (recipe "
        "frames.valid: the left-right check without filled occlusions, by default)")
    matched_fraction: float | None = Field(
        None, description="share of the frame's pixels whose disparity rests on a "
        "cross-checked match with texture under it (the EXR's matched channel); null in "
        "manifests written before it")
    disparity_min: float | None = Field(
        None, description="smallest disparity of the valid pixels, px at the working width")
    disparity_median: float | None = Field(
        None, description="median disparity of the valid pixels, px at the working width")
    disparity_max: float | None = Field(
        None, description="largest disparity of the valid pixels, px at the working width")
    vertical_fraction: float | None = Field(
        None, description="fraction of the valid pixels with |vertical| > "
        "stereo_checks.vertical_px")


class View(_Model):
    """A perspective view taken from equirectangular eyes (360°, VR180)."""

    model_config = ConfigDict(extra="forbid", frozen=True)  # hashable: keys the remap tables

    yaw_deg: float = Field(description="direction, degrees right of the panorama's centre")
    pitch_deg: float = Field(description="degrees up")
    fov_deg: float = Field(description="horizontal field of view, degrees")
    focal_px: float = Field(description="pinhole focal length, px of the view")
    width: int
    height: int


class Shot(_Model):
    index: int
    start_frame: int
    end_frame: int = Field(description="exclusive")
    status: ShotStatus
    reasons: list[Reason] = Field(default_factory=list)
    metrics: dict[str, float] = Field(default_factory=dict)
    crop: Crop | None = None
    rectification: Rectification | None = Field(
        None, description="the right view's correction (null: [rectify] off, or not reached)"
    )
    origin: Origin | None = Field(
        None, description="the shot's origin, native or converted (null: [origin] off, or the "
        "shot rejected before it was judged)"
    )
    view: View | None = Field(
        None, description="the perspective view of an equirectangular video this shot is of"
    )
    source_shot: int | None = Field(
        None, description="the shot of the video it is a view of (equirectangular videos)"
    )
    frames: list[Frame] = Field(default_factory=list)
    override: Literal["accept", "reject", "native"] | None = Field(
        None, description="the verdict given to this shot by hand, if any (its note and time "
        "are in the manifest's overrides); an accepted shot with reasons was accepted over them; "
        "native: its origin was set native by hand (`origin.label`)"
    )


class Manifest(_Model):
    schema_version: str = SCHEMA_VERSION
    tool_version: str
    video: VideoInfo
    status: VideoStatus
    error: ErrorInfo | None = None
    format: Format | None = None
    reasons: list[Reason] = Field(default_factory=list)
    crop: Crop | None = Field(None, description="video-level letterbox crop of one view")
    disparity_scale: DisparityScale | None = Field(
        None, description="source pixels per pixel of the EXRs' disparity; null unless stereo"
    )
    shots: list[Shot] = Field(default_factory=list)
    converted_share: float | None = Field(
        None, description="the share of the shots judged for origin that were judged converted "
        "(null: none judged)"
    )
    shot_scores: dict[str, list[float | None]] | None = Field(
        None, description="per-frame shot-detector scores, to re-tune thresholds offline"
    )
    stages_run: list[str] = Field(default_factory=list)
    recipe: dict[str, Any] = Field(default_factory=dict)
    recipe_hash: str = ""
    flow: dict[str, Any] | None = Field(None, description="flow backend provenance")
    overrides: list[Override] = Field(
        default_factory=list, description="the verdicts given by hand that this manifest "
        "honours (OUT/overrides.json when it was written)"
    )
    timing: dict[str, float] = Field(default_factory=dict, description="seconds per stage")


def manifest_schema() -> dict[str, Any]:
    """The JSON Schema of a manifest, as committed in manifests/schema/."""
    schema = Manifest.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "wsvdcurate manifest"
    return schema
