"""Typed configuration of every stage. The defaults are the paper's values where it gives one.

`stages/wsvd.toml` spells the same defaults out with the paper's value beside each; a recipe file
may set any subset, and what it leaves out keeps the default.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError


class _Stage(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StereoFormatConfig(_Stage):
    use_container: bool = Field(
        True, description="trust what the file declares (st3d/sv3d, StereoMode, frame-packing "
        "SEI): a side-by-side or top-bottom packing decides the label and eye order, a "
        "spherical projection each view's aspect; the frames are still scored",
    )
    analysis_width: int = Field(960, ge=160, description="whole-frame width for matching, px")
    sample_frames: int = Field(8, ge=1, description="frames sampled across the video")
    seek_min_frames: int = Field(
        3000, ge=0, description="from this length on, the samples are fetched by seeking "
        "first, and a video that is not stereo is rejected without decoding it whole",
    )
    ratio_test: float = Field(0.75, gt=0, lt=1, description="Lowe's ratio for feature matches")
    vertical_tolerance_px: float = Field(
        1.5, gt=0, description="|dy| of a match from the rig's level (a vertical offset, and a "
        "roll and vertical scale up to the two limits below), at analysis size",
    )
    level_max_roll_deg: float = Field(
        3.0, ge=0, description="the largest roll between the views that still reads as one rig "
        "(a hand-held pair; [rectify] corrects it)",
    )
    level_max_scale: float = Field(
        0.03, ge=0, description="the largest vertical scale difference that still reads as one "
        "rig",
    )
    coherence_px: float = Field(
        2.0, gt=0, description="|dx| of a match from its neighbours' median dx, at analysis size"
    )
    min_stereo_score: float = Field(
        0.06, ge=0, le=1, description="fraction of keypoints that match coherently across views"
    )
    min_anaglyph_score: float = Field(
        0.5, ge=0, le=1, description="share of textured pixels whose red/cyan edges are offset"
    )
    anaglyph_max_shift_px: int = Field(40, ge=2, description="search range at 480 px wide")
    half_max_view_aspect: float = Field(
        1.2, gt=0, description="a side-by-side view narrower than this (w/h) is squeezed"
    )
    half_min_view_aspect_tb: float = Field(
        2.5, gt=0, description="a top-bottom view wider than this (w/h) is squeezed"
    )
    projection: Literal["auto", "perspective", "equirect_360", "equirect_180"] = Field(
        "auto", description="each eye's projection; auto: the container's spherical metadata "
        "(sv3d), else perspective. Equirectangular eyes are reprojected ([equirect])",
    )
    projection_of: dict[str, Literal["perspective", "equirect_360", "equirect_180"]] = Field(
        default_factory=dict, description="per video: file-name pattern (fnmatch) -> projection; "
        "the first match wins over `projection` and the container",
    )
    eye_order: Literal["auto", "left_first", "right_first"] = Field(
        "auto", description="which stored view is the left eye; auto: the container's word, "
        "else the content's occlusion strips (measured with eye_order_matcher)",
    )
    eye_order_matcher: Literal["builtin", "flow"] = Field(
        "builtin", description="what matches the samples for the occlusion vote: builtin, "
        "the sgbm backend (the [flow] one where [flow] is sgbm), whatever [flow] is; flow, the "
        "[flow] backend (a stereo network that smooths occlusions leaves few strips to vote)",
    )
    eye_order_min_votes: int = Field(
        100, ge=1, description="occlusion strips over the samples for the content to decide"
    )
    eye_order_min_score: float = Field(
        0.15, ge=0, le=1, description="|vote| for the content to decide where no container does "
        "(stereo_gt pairs: 0.16-0.73 either way)",
    )
    eye_order_strong_score: float = Field(
        0.6, ge=0, le=1, description="|vote| (with twice min_votes) that overrules a container "
        "(stereo_gt pairs: 0.18-0.70; testRoom1, a CG 360 clip declared top first: -0.53)"
    )


class EquirectConfig(_Stage):
    """The perspective views taken from 360° and VR180 eyes."""

    fov_deg: float = Field(90.0, gt=10, lt=170, description="horizontal field of view, degrees")
    yaws_360: list[float] = Field(
        default_factory=lambda: [0.0, 90.0, 180.0, 270.0],
        description="view directions around the horizon for 360° video, degrees (right +)",
    )
    yaws_180: list[float] = Field(default_factory=lambda: [0.0],
                                  description="view directions for VR180, degrees")
    pitch_deg: float = Field(0.0, ge=-80, le=80, description="up +, degrees")
    aspect_w: int = Field(16, ge=1, description="view aspect, width part")
    aspect_h: int = Field(9, ge=1, description="view aspect, height part")


class ShotsConfig(_Stage):
    detector: Literal["histogram", "content", "adaptive", "hash"] = "histogram"
    threshold: float | None = Field(
        None, description="detector threshold; None keeps scenedetect's default for the detector"
    )
    min_scene_len: int = Field(
        15, ge=1, description="frames: no shot is shorter unless the video is, and a black "
        "stretch this long is a shot of its own (manifests/README.md, Shots)",
    )
    analysis_width: int = Field(320, ge=32, description="left view width fed to the detector, px")
    fade_luma: float = Field(
        12.0, ge=0, le=255, description="mean luma (0-255) under which a frame is black (fades)"
    )


class LetterboxConfig(_Stage):
    enabled: bool = True
    bar_luma: float = Field(24.0, ge=0, le=255, description="max luma of a bar row/column, 0-255")
    min_bar_px: int = Field(2, ge=0, description="ignore bars thinner than this, analysis px")
    max_bar_fraction: float = Field(0.35, ge=0, le=0.5, description="per side, of the view size")


class BrightnessConfig(_Stage):
    min_mean_luma: float = Field(
        20.0, ge=0, le=255, description="mean luma (0-255) of the middle frame; paper: unstated"
    )


class TextConfig(_Stage):
    enabled: bool = True
    max_coverage: float = Field(
        0.10, ge=0, le=1, description="fraction of the middle frame covered by detected text"
    )
    max_side: int = Field(960, ge=64, description="detector input size, px")


class FlowConfig(_Stage):
    backend: str = Field(
        "dis", description="'sgbm' (stereo matching, the disparity default), 'dis' (DIS "
        "optical flow, the temporal default) or 'onnx:PATH' (any ONNX flow or stereo model)",
    )
    preset: Literal["ultrafast", "fast", "medium"] = Field("medium", description="DIS only")
    options: dict[str, Any] = Field(default_factory=dict, description="backend options")


class StereoChecksConfig(_Stage):
    working_width: int = Field(640, ge=64, description="width of one un-squeezed view, px")
    vertical_px: float = Field(1.0, gt=0, description="paper: 1 px")
    max_vertical_fraction: float = Field(0.10, ge=0, le=1, description="paper: 10 %")
    vertical_min_texture: float = Field(
        1e-4, ge=0, description="vertical disparity is measured where the left view has texture "
        "in both directions (Shi-Tomasi minimum eigenvalue, 7x7, above this; 0: everywhere): in "
        "flat areas the vertical flow is unconstrained",
    )
    min_range_px: float = Field(5.0, ge=0, description="paper: 5 px")
    range_percentiles: tuple[float, float] = Field(
        (2.0, 98.0), description="robust range of disparity over consistent pixels"
    )
    min_lr_fraction: float = Field(0.70, ge=0, le=1, description="paper: 70 %")
    lr_tolerance_px: float = Field(1.0, gt=0, description="|f_LR + f_RL| for a consistent pixel")


class RectifyConfig(_Stage):
    enabled: bool = Field(
        True, description="correct the right view's vertical offset, roll and vertical scale, "
        "estimated per shot from point matches of its sampled frames, before any disparity; "
        "false: the paper's behaviour (a misaligned rig fails vertical_disparity)",
    )
    sample_frames: int = Field(
        3, ge=1, description="frames of the shot whose matches are pooled: the middle one and "
        "those decoded on the way to it, spread over the shot",
    )
    min_matches: int = Field(30, ge=4, description="fewer agreeing matches: no correction")
    inlier_px: float = Field(
        1.0, gt=0, description="a match agrees with a correction that levels it to this, px"
    )
    min_shift_px: float = Field(
        0.5, ge=0, description="noise floor: a correction that moves no pixel this far (px, at "
        "a corner) is not applied, and aligned footage is left as decoded",
    )
    max_offset_px: float = Field(
        16.0, ge=0, description="the largest vertical offset corrected, px of the working view; "
        "beyond it (or the roll or scale limit) the shot is rejected `misaligned`",
    )
    max_roll_deg: float = Field(3.0, ge=0, description="the largest roll corrected, degrees")
    max_scale: float = Field(
        0.03, ge=0, description="the largest vertical scale difference corrected (0.03: 3 %)"
    )
    keystone: bool = Field(
        False, description="also fit a vertical keystone (the vertical scale changing across "
        "the width, as toed-in cameras see)",
    )


class OriginConfig(_Stage):
    """Whether a shot's second view was shot by a second camera or made from the first
    (docs/origin.md)."""

    enabled: bool = True
    threshold: float = Field(
        0.5, ge=0, le=1, description="the origin score (0-1, the probability of a conversion by "
        "the shipped weights) from which a shot is judged converted",
    )
    action: Literal["reject", "flag"] = Field(
        "reject", description="reject: a converted shot is rejected `converted`; flag: it is "
        "kept, marked `origin: converted` in the manifest and the tables",
    )
    min_texture_share: float = Field(
        0.05, ge=0, le=1, description="share of the middle frame's left view with texture "
        "under which the judgement is `unknown` (a flat scene shows too little)",
    )
    site_weight: float = Field(
        1.0, ge=0, description="log-odds added to a shot's score where the page it was fetched "
        "from names a conversion (`video.source.site_says_converted`): 1.0 takes 0.27 to 0.5, "
        "never decisive alone",
    )


class FramesConfig(_Stage):
    temporal_flow: FlowConfig = Field(
        default_factory=lambda: FlowConfig(preset="fast"),
        description="flow between consecutive left views; only its magnitude is used",
    )
    temporal_width: int = Field(
        320, ge=16, description="px; the static check's flow runs at this width and its "
        "magnitudes are scaled to working_width (write_flow runs it at working_width)",
    )
    stride: int = Field(1, ge=1, description="keep every n-th frame of an accepted shot")
    valid: Literal["consistent", "matched", "checked"] = Field(
        "consistent", description="the EXR's valid mask: consistent, the left-right check "
        "without the fills it cannot vouch for (sgbm: textured pixels whose own match the other "
        "view did not confirm, filled occlusions mostly, and the inside of a large flat "
        "surface that took no plane; both directions fill them alike); matched, the "
        "consistent pixels that rest on a cross-checked textured match (the `matched` "
        "channel); checked, the paper's left-right check alone",
    )
    static_max_flow_px: float = Field(8.0, ge=0, description="paper: 8 px, at working_width")
    max_flow_percentile: float = Field(
        99.0, gt=0, le=100, description="robust maximum of the temporal flow magnitude"
    )
    write_flow: bool = False
    image_format: Literal["jpg", "png"] = "jpg"
    exr_compression: str = Field("zip", description="OpenImageIO compression name")
    exr_pixel_type: Literal["half", "float"] = Field(
        "half", description="half: within 0.016 px under 32 px of disparity (0.03 px under 64), "
        "a quarter of float's size and half its write time with ZIP",
    )


class OutputConfig(_Stage):
    frames: Literal["files", "shards"] = Field(
        "files", description="files: a kept frame's EXR and image, each a file under "
        "frames/<id>/shot_NNNN/; shards: each chunk of a shot's kept frames one tar "
        "(WebDataset: KEY.exr, KEY.jpg, KEY.json), which object stores and a dataset of "
        "millions of frames hold better than loose files",
    )


class Recipe(_Stage):
    name: str = "wsvd"
    stereo_format: StereoFormatConfig = Field(default_factory=StereoFormatConfig)
    equirect: EquirectConfig = Field(default_factory=EquirectConfig)
    shots: ShotsConfig = Field(default_factory=ShotsConfig)
    letterbox: LetterboxConfig = Field(default_factory=LetterboxConfig)
    brightness: BrightnessConfig = Field(default_factory=BrightnessConfig)
    text: TextConfig = Field(default_factory=TextConfig)
    flow: FlowConfig = Field(
        default_factory=lambda: FlowConfig(backend="sgbm"),
        description="matches the left and right views: disparity and the stereo checks",
    )
    rectify: RectifyConfig = Field(default_factory=RectifyConfig)
    stereo_checks: StereoChecksConfig = Field(default_factory=StereoChecksConfig)
    origin: OriginConfig = Field(default_factory=OriginConfig)
    frames: FramesConfig = Field(default_factory=FramesConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)

    def keyed_dump(self) -> dict[str, Any]:
        """The recipe as its hash and the cache keys see it: `output` only where it is not the
        default, so that the recipes from before it have the hash they had."""
        data = self.model_dump(mode="json")
        if self.output == OutputConfig():
            data.pop("output")
        return data

    def digest(self) -> str:
        """sha256 of the canonical JSON of the effective recipe (the name excluded)."""
        data = self.keyed_dump()
        data.pop("name")
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


class RecipeError(ValueError):
    pass


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def load_recipe(*paths: Path) -> Recipe:
    """The defaults, overridden by each TOML file in turn."""
    data: dict[str, Any] = Recipe().model_dump(mode="python")
    for path in paths:
        try:
            data = _merge(data, tomllib.loads(Path(path).read_text(encoding="utf-8")))
        except FileNotFoundError as exc:
            raise RecipeError(f"recipe {path} not found: pass an existing TOML file") from exc
        except tomllib.TOMLDecodeError as exc:
            raise RecipeError(f"recipe {path} is not valid TOML: {exc}") from exc
    try:
        return Recipe.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(f"recipe {', '.join(map(str, paths))} is invalid:\n{exc}") from exc


def recipe_to_toml(recipe: Recipe) -> str:
    """The effective recipe as TOML (flat tables; enough for our value types)."""
    data = recipe.model_dump(mode="json")
    lines = [f"name = {json.dumps(data.pop('name'))}"]
    for section, values in data.items():
        lines.append(f"\n[{section}]")
        nested = {k: v for k, v in values.items() if isinstance(v, dict)}
        for key, value in values.items():
            if key not in nested and value is not None:
                lines.append(f"{key} = {json.dumps(value)}")
        for key, table in nested.items():
            lines.append(f"\n[{section}.{key}]")
            lines.extend(f"{k} = {json.dumps(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"
