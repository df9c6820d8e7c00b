"""An OUT of tables alone for the review page at scale: `videos` videos of `shots` shots each,
their metrics drawn by a seeded generator around the default recipe's thresholds, each shot
judged by the threshold checks in the pipeline's order (the first that fails rejects it with its
reason, and the later ones do not measure it), as `wsvdcurate tables` would have written them.
No manifests, pictures or frames: nothing is decoded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wsvdcurate.out import LocalStore
from wsvdcurate.recipe import Recipe
from wsvdcurate.stages.checks import SHOT_CHECKS
from wsvdcurate.tables.schema import SCHEMAS

RECIPE_HASH = "synthetic"
FORMATS = ("sbs", "top_bottom")
# Each metric's draw: (low, high) of a uniform draw; 5-15 % of the shots measured fail each
DRAWS = {"middle_mean_luma": (5.0, 150.0), "rectify_offset_px": (0.0, 17.0),
         "rectify_roll_deg": (0.0, 3.15), "rectify_scale": (0.0, 0.0315),
         "text_coverage": (0.0, 0.12), "vertical_fraction": (0.0, 0.12),
         "disparity_range": (2.0, 40.0), "lr_fraction": (0.6, 1.0), "origin_score": (0.0, 0.55)}


def _table(name: str, columns: dict[str, object]) -> pa.Table:
    schema = SCHEMAS[name]
    rows = len(next(iter(columns.values())))
    return pa.table({field.name: pa.array(columns[field.name], field.type)
                     if field.name in columns else pa.nulls(rows, field.type)
                     for field in schema}, schema=schema)


def _judged(rng: np.random.Generator, count: int, recipe: dict) -> tuple[dict, np.ndarray]:
    """Each shot's metrics (NaN: not measured) and the index of the check that rejects it
    (-1: accepted)."""
    metrics = {}
    rejected_by = np.full(count, -1)
    for n, check in enumerate(SHOT_CHECKS):
        values = rng.uniform(*DRAWS[check.metric], count)
        values[rejected_by >= 0] = np.nan  # a shot a check rejected is not measured further
        fails = check.fails(values, np.full(count, recipe[check.section][check.setting]))
        rejected_by[fails & (rejected_by < 0)] = n
        metrics[check.metric] = values
    return metrics, rejected_by


def write_tables(out: Path, videos: int, shots: int, seed: int = 0, failed: int = 0) -> dict:
    """OUT/tables of `videos` x `shots` shots, and `failed` videos more that failed (no
    shots); what was drawn, for tests to count against: the shots' video ids, statuses, reason
    codes (None: accepted) and metrics (NaN: not measured), in the tables' order."""
    recipe = Recipe().model_dump(mode="json")
    rng = np.random.default_rng(seed)
    ids = [f"{n:016x}" for n in range(videos)]
    count = videos * shots
    metrics, rejected_by = _judged(rng, count, recipe)
    codes = np.array([SHOT_CHECKS[n].code if n >= 0 else None for n in rejected_by], object)
    status = np.where(rejected_by >= 0, "rejected", "accepted")
    shot_ids = np.repeat(np.array(ids, object), shots)
    index = np.tile(np.arange(shots), videos)
    accepted = np.bincount(np.repeat(np.arange(videos), shots), status == "accepted", videos)
    store = LocalStore(out)
    tables = {
        "videos": _videos(ids, shots, accepted, failed),
        "shots": _table("shots", {
            "video_id": shot_ids.tolist(), "shot": index.tolist(),
            "start_frame": (index * 100).tolist(), "end_frame": (index * 100 + 99).tolist(),
            "status": status.tolist(), "reason_codes": [[c] if c else [] for c in codes],
            **{name: [None if np.isnan(v) else float(v) for v in values]
               for name, values in metrics.items()}}),
        "reasons": _reasons(shot_ids, index, rejected_by, metrics, recipe),
        "frames": _table("frames", {"video_id": []}),
        "recipes": _table("recipes", {"recipe_hash": [RECIPE_HASH],
                                      "recipe": [json.dumps(recipe)]}),
    }
    for name, table in tables.items():
        store.path(store.table_key(name)).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, store.path(store.table_key(name)))
    (out / "manifests").mkdir()  # an OUT, as `wsvdcurate run` leaves one
    (out / "index.json").write_text("[]\n")
    return {"video_id": shot_ids, "status": status, "code": codes, **metrics}


def _videos(ids: list[str], shots: int, accepted: np.ndarray, failed: int) -> pa.Table:
    count = len(ids) + failed
    ok = len(ids)
    return _table("videos", {
        "video_id": ids + [f"{n:016x}" for n in range(ok, count)],
        "path": [f"videos/clip_{n:05d}.mp4" for n in range(count)],
        "status": ["ok"] * ok + ["failed"] * failed,
        "error_code": [None] * ok + ["decode_error"] * failed,
        "error_message": [None] * ok + ["no frame decodes: re-encode it"] * failed,
        "format": [FORMATS[n % 2] for n in range(ok)] + [None] * failed,
        "right_first": [False] * count, "recipe_hash": [RECIPE_HASH] * count,
        "shots": [shots] * ok + [0] * failed,
        "accepted_shots": accepted.tolist() + [0] * failed,
        "reason_codes": [[]] * count})


def _reasons(ids: np.ndarray, index: np.ndarray, rejected_by: np.ndarray, metrics: dict,
             recipe: dict) -> pa.Table:
    rows = np.flatnonzero(rejected_by >= 0)
    checks = [SHOT_CHECKS[rejected_by[r]] for r in rows]
    values = [float(metrics[c.metric][r]) for c, r in zip(checks, rows, strict=True)]
    limits = [float(recipe[c.section][c.setting]) for c in checks]
    return _table("reasons", {
        "video_id": ids[rows].tolist(), "shot": index[rows].tolist(),
        "code": [c.code for c in checks], "stage": [c.section for c in checks],
        "value": values, "threshold": limits,
        "message": [f"{c.metric} {v:.3f} {c.rejects} {t}"
                    for c, v, t in zip(checks, values, limits, strict=True)]})
