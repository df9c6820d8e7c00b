"""The tables' columns: their Parquet types and what each holds (manifests/README.md lists the
same; a test keeps the two in step)."""

from __future__ import annotations

import pyarrow as pa

# The shot metrics that have columns of their own (manifests/README.md, "metrics"); any other
# a check records goes to `other_metrics`.
SHOT_METRICS = (
    "middle_mean_luma", "rectify_offset_px", "rectify_roll_deg", "rectify_scale",
    "text_coverage", "lr_fraction", "vertical_fraction", "vertical_support",
    "disparity_range", "disparity_min", "disparity_max", "misalignment_px", "span_search",
    "frames_kept", "frames_static",
)

_TEXT, _F64, _I64, _I32, _BOOL = pa.string(), pa.float64(), pa.int64(), pa.int32(), pa.bool_()

# The shot's right-view correction (`rectification`), a column each
RECTIFICATION_FIELDS = (("offset_y_px", _F64), ("roll_deg", _F64), ("scale_y", _F64),
                        ("keystone", _F64), ("matches", _I32), ("residual_before_px", _F64),
                        ("residual_after_px", _F64))

# name: [(column, type, meaning)]
COLUMNS: dict[str, list[tuple[str, pa.DataType, str]]] = {
    "videos": [
        ("video_id", _TEXT, "the content id (`video.id`)"),
        ("path", _TEXT, "the input path as given (`video.path`)"),
        ("sha256", _TEXT, "the content's sha256"),
        ("source_url", _TEXT, "the page it was fetched from (`video.source.url`), or null"),
        ("source", _TEXT, "where it was fetched from in one line (page, title, uploader, "
         "licence, clip), as `inspect --video` prints it; null unless fetched"),
        ("source_uploader", _TEXT, "the uploader or channel the site names "
         "(`video.source.uploader`), or null"),
        ("site_says_stereo", _BOOL, "the site marks it 3D/VR (`video.source.site_says_stereo`)"),
        ("site_says_converted", _BOOL, "the site names a 2D-to-3D conversion "
         "(`video.source.site_says_converted`)"),
        ("status", _TEXT, "`ok`, `rejected` or `failed`"),
        ("error_code", _TEXT, "`error.code` of a failed video, or null"),
        ("error_message", _TEXT, "`error.message`, or null"),
        ("format", _TEXT, "`format.label`: sbs, top_bottom, multiview, anaglyph, mono"),
        ("format_source", _TEXT, "what decided the label: `content` or `container`"),
        ("half", _BOOL, "half (squeezed) views (`format.layout.half`)"),
        ("right_first", _BOOL, "the right view is stored first (`format.layout.right_first`)"),
        ("view_width", _I32, "stored width of one view, source px"),
        ("view_height", _I32, "stored height of one view, source px"),
        ("eye_order_source", _TEXT, "what decided the eye order: container, content, recipe, "
         "default (`format.eye_order.source`)"),
        ("eye_order_score", _F64, "the occlusion strips' vote in [-1, 1]"),
        ("projection", _TEXT, "perspective, equirect_360, equirect_180"),
        ("width", _I32, "frame width, px"),
        ("height", _I32, "frame height, px"),
        ("fps", _F64, "frames per second"),
        ("frame_count", _I64, "frames (access units for multiview)"),
        ("duration", _F64, "seconds"),
        ("shots", _I32, "shots (views of shots for 360/VR180)"),
        ("accepted_shots", _I32, "shots accepted"),
        ("kept_frames", _I64, "kept frames of its accepted shots"),
        ("reason_codes", pa.list_(_TEXT), "the video's reasons, or else its shots' (distinct, "
         "sorted): what `inspect` prints beside it"),
        ("overrides", _I32, "verdicts by hand the manifest honours"),
        ("converted_share", _F64, "the share of its shots judged for origin that were judged "
         "converted (`converted_share`), or null"),
        ("video_override", _TEXT, "the verdict given by hand to the whole video (reject, "
         "swap_eyes, not_stereo), or null"),
        ("recipe_hash", _TEXT, "the recipe's hash (the `recipes` table holds the recipe)"),
        ("timing", pa.map_(_TEXT, _F64), "the manifest's `timing`: seconds by what they were "
         "spent on (`wall`: the video's run, start to manifest)"),
        ("tool_version", _TEXT, "the wsvdcurate version that wrote the manifest"),
        ("manifest", _TEXT, "the manifest's key, relative to OUT"),
        ("manifest_modified_ns", _I64, "the manifest's modification time when its rows were "
         "made (a newer manifest is read again when the tables are compacted)"),
    ],
    "shots": [
        ("video_id", _TEXT, "the video"),
        ("shot", _I32, "the shot's index"),
        ("start_frame", _I64, "its first frame"),
        ("end_frame", _I64, "the frame after its last (exclusive)"),
        ("status", _TEXT, "`accepted` or `rejected`"),
        ("override", _TEXT, "`accept` or `reject` where a person gave the verdict, or null"),
        ("source_shot", _I32, "the video's shot it is a view of (360/VR180), or null"),
        ("view_yaw_deg", _F64, "the view's yaw (360/VR180), or null"),
        ("view_pitch_deg", _F64, "the view's pitch (360/VR180), or null"),
        ("reason_codes", pa.list_(_TEXT), "its reasons' codes, in the manifest's order"),
        *((name, _F64, f"`metrics.{name}`, null where not measured") for name in SHOT_METRICS),
        ("other_metrics", pa.map_(_TEXT, _F64), "any other metric the shot records"),
        ("rectification_applied", _BOOL, "its right view was corrected "
         "(`rectification.applied`), or null where not estimated"),
        *((f"rectification_{name}", kind, f"`rectification.{name}`, or null")
          for name, kind in RECTIFICATION_FIELDS),
        ("origin_label", _TEXT, "`origin.label`: native, converted, unknown; null where not "
         "judged"),
        ("origin_score", _F64, "`origin.score`, the probability of a conversion; null where "
         "not judged or unknown"),
    ],
    "reasons": [
        ("video_id", _TEXT, "the video"),
        ("shot", _I32, "the shot, or null for a video-level reason"),
        ("code", _TEXT, "the reason code (manifests/README.md, Reason codes)"),
        ("stage", _TEXT, "the stage that gave it"),
        ("value", _F64, "the measured value, or null"),
        ("threshold", _F64, "the threshold it was held to, or null"),
        ("message", _TEXT, "what was found and what to do"),
    ],
    "frames": [
        ("video_id", _TEXT, "the video"),
        ("shot", _I32, "the shot (accepted)"),
        ("frame", _I64, "the frame number"),
        ("time", _F64, "seconds from the first frame"),
        ("image", _TEXT, "the left view's key (JPEG), relative to OUT"),
        ("disparity", _TEXT, "the disparity EXR's key, relative to OUT"),
        ("flow", _TEXT, "the temporal flow EXR's key, or null"),
        ("shard", _TEXT, "the WebDataset tar holding the frame's files (`[output] frames = "
         "\"shards\"`: `image` and `disparity` are then `<shard>#<member>`), or null"),
        ("valid_fraction", _F64, "share of the frame's pixels marked valid (the EXR's `valid`)"),
        ("matched_fraction", _F64, "share of its pixels whose disparity rests on a textured, "
         "cross-checked match (the EXR's `matched`)"),
        ("disparity_min", _F64, "the valid pixels' smallest disparity, px at the working width"),
        ("disparity_median", _F64, "their median disparity"),
        ("disparity_max", _F64, "their largest disparity"),
        ("vertical_fraction", _F64, "share of the valid pixels with |vertical| > "
         "stereo_checks.vertical_px"),
        ("max_flow", _F64, "the static check's metric: robust max temporal flow, px (a frame "
         "under frames.static_max_flow_px is dropped)"),
    ],
    "recipes": [
        ("recipe_hash", _TEXT, "the hash manifests and the videos table give"),
        ("recipe", _TEXT, "the effective recipe, as JSON"),
    ],
}

NAMES = tuple(COLUMNS)
SCHEMAS: dict[str, pa.Schema] = {
    name: pa.schema([(column, kind) for column, kind, _ in columns])
    for name, columns in COLUMNS.items()
}
# The order of rows in a compacted table (and the key a video's part replaces)
SORT_KEYS: dict[str, tuple[str, ...]] = {
    "videos": ("video_id",), "shots": ("video_id", "shot"), "reasons": ("video_id", "shot"),
    "frames": ("video_id", "shot", "frame"), "recipes": ("recipe_hash",),
}
