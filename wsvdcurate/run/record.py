"""What a run leaves in OUT besides the units' results: each video's manifest, written last
(after it, its rows of OUT/tables, and the files it no longer names are removed), and the index
of every input.
"""

from __future__ import annotations

import logging
from pathlib import Path

from ..fold import fold_overrides
from ..manifest import Manifest, Shot
from ..out import OutStore
from ..out.layout import split_member
from ..recipe import Recipe
from ..remote import StoreFile, drop_scratch_copy, is_url
from ..tables import write_parts
from .assemble import build_manifest
from .jobs import UNREADABLE_PREFIX, RunSummary, VideoJob

log = logging.getLogger("wsvdcurate")


def write_video(store: OutStore, job: VideoJob, recipe: Recipe, recipe_hash: str) -> Manifest:
    """The video's manifest with its verdicts by hand folded in, written; then its frames that
    the manifest does not name are removed (a failed video keeps those of its finished shots,
    for its retry)."""
    manifest = fold_overrides(build_manifest(job, recipe, recipe_hash), job.overrides)
    store.write_manifest(manifest)
    try:
        write_parts(store, manifest)
    except OSError as exc:  # the manifest is what counts: compaction makes its rows from it
        log.warning("%s: its rows of OUT/tables were not written (%s); the run's end makes "
                    "them from its manifest", job.path, exc)
    prune_frames(store, job.id, list(job.shots.values()) if manifest.error else manifest.shots)
    if isinstance(job.path, StoreFile):
        drop_scratch_copy(job.path)  # every unit of it has run
    return manifest


def prune_frames(store: OutStore, video_id: str, shots: list[Shot]) -> None:
    """Files under the video's frames that the manifest does not name: folders of shots that
    no longer exist (the shot split changed), frames an earlier recipe kept (another stride),
    shots rejected by hand."""
    named = {split_member(key)[0] for s in shots for f in s.frames  # a member's: its shard
             for key in (f.image, f.disparity, f.flow) if key}
    folders = {str(Path(key).parent) for key in named}
    for folder in store.list(store.frames_key(video_id)):
        if folder not in folders:
            store.remove_tree(folder)
            continue
        for key in store.list(folder):
            if key not in named:
                store.remove(key)


def frames_exist(store: OutStore, shot: Shot) -> bool:
    """Whether a cached shot's frames are all there (a video rejected by hand has its frames
    removed; cleared, the shot is redone from its cached check)."""
    return all(store.is_file(f.disparity) and store.is_file(f.image) for f in shot.frames)


def write_index(store: OutStore, summary: RunSummary) -> None:
    """index.json: this run's inputs, after the rows of earlier runs for inputs not given
    this time (a dataset grows run by run). Results of a file whose content changed are
    removed first."""
    rows = [dict(r, status=summary.manifests[r["id"]].status)
            if r["id"] in summary.manifests else r for r in summary.index]
    given = {_resolved(r["path"]) for r in rows}
    earlier = [r for r in store.read_index() if _resolved(r["path"]) not in given]
    rows = earlier + rows
    _remove_replaced(store, {r["id"] for r in rows}, {
        _resolved(r["path"]) for r in summary.index
        if not r["id"].startswith(UNREADABLE_PREFIX)})
    store.write_index(rows)


def _remove_replaced(store: OutStore, live: set[str], given: set[Path | str]) -> None:
    """Manifest, frames and cache of an old content of a file given now (same path, new
    id): they describe a video that is no longer there, and would be counted by inspect."""
    for video_id in store.manifest_ids():
        if video_id in live:
            continue
        try:
            old = store.read_manifest(video_id)
        except (OSError, ValueError):
            continue
        if _resolved(old.video.path) not in given:
            continue
        log.warning("%s has changed since it was run (id %s, now another): the results of "
                    "its old content are removed", old.video.path, old.video.id)
        store.remove_video(video_id)


def _resolved(path: str) -> Path | str:
    """A local input's path made absolute; an object's URL as it is."""
    return path if is_url(path) else Path(path).resolve()


def log_format(job: VideoJob, recipe: Recipe) -> None:
    """What the decode pass found, and a container's claim its frames do not bear out."""
    fmt = job.analysis.format
    log.info("%s: %s (%s), %d shots", job.path, fmt.label, fmt.source,
             len(job.analysis.shots))
    threshold = recipe.stereo_format.min_stereo_score
    if fmt.source == "container" and fmt.scores.get(fmt.label, 0.0) < threshold:
        log.warning("%s declares %s, but its halves do not match as views would "
                    "(score %.3f < %g): mis-tagged? [stereo_format] use_container = "
                    "false lets the frames decide", job.path, fmt.label,
                    fmt.scores.get(fmt.label, 0.0), threshold)
