"""The cache: every unit's result as it finishes, in OUT/cache/<id>/, tagged with its key.

A typed codec over the store's cache entries (`store` names them): the decode pass, a shot's
checks, a chunk of an accepted shot's frames (until the shot is done) and the finished shot.
A result stored under another key, or in another version's format, reads as absent: its unit
is redone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import astuple
from typing import Any, TypeVar

from ..manifest import Format, Frame, Shot
from ..out import OutStore
from ..stages.letterbox import Bars
from ..units.tasks import CheckResult, ChunkResult, ChunkTask, ShotResult, VideoAnalysis

T = TypeVar("T")


class Cache:
    """One video's cached results."""

    def __init__(self, store: OutStore, video_id: str) -> None:
        self.store, self.video_id = store, video_id

    def _read(self, entry: str, key: str, parse: Callable[[dict[str, Any]], T]) -> T | None:
        data = self.store.read_json(entry)
        if not isinstance(data, dict) or data.get("key") != key:
            return None
        try:
            return parse(data["value"])
        except (KeyError, TypeError, ValueError):
            return None

    def _write(self, entry: str, key: str, value: Any) -> None:
        self.store.write_json(entry, {"key": key, "value": value})

    def analysis(self, key: str) -> VideoAnalysis | None:
        return self._read(self.store.analysis_key(self.video_id), key, lambda data: VideoAnalysis(
            format=Format.model_validate(data["format"]),
            shots=[tuple(s) for s in data["shots"]], shot_scores=data["shot_scores"],
            bars=Bars(*data["bars"]), frames_decoded=data["frames_decoded"],
        ))

    def store_analysis(self, key: str, a: VideoAnalysis) -> None:
        self._write(self.store.analysis_key(self.video_id), key, {
            "format": a.format.model_dump(mode="json"), "shots": a.shots,
            "shot_scores": a.shot_scores, "bars": astuple(a.bars),
            "frames_decoded": a.frames_decoded,
        })

    def shot(self, index: int, key: str) -> ShotResult | None:
        """A finished shot."""
        return self._read(self.store.shot_result_key(self.video_id, index), key,
                          lambda data: ShotResult(Shot.model_validate(data["shot"]),
                                                  data["flow"]))

    def store_shot(self, key: str, result: ShotResult) -> None:
        index = result.shot.index
        self._write(self.store.shot_result_key(self.video_id, index), key,
                    {"shot": result.shot.model_dump(mode="json"), "flow": result.flow})
        folder, chunks = self.store.chunk_key(self.video_id, index).rsplit("/", 1)
        for part in self.store.list(folder, chunks):
            self.store.remove(part)  # its chunks: folded into the shot
        # Its check stays: a recipe that changes only how frames are kept reuses it.

    def check(self, index: int, key: str) -> CheckResult | None:
        """A shot's checks, done; its frames not yet (all) written."""
        return self._read(self.store.check_key(self.video_id, index), key, lambda data: CheckResult(
            Shot.model_validate(data["shot"]), Bars(*data["bars"]), data["flow"],
            None if data["rig"] is None else tuple(data["rig"])))

    def store_check(self, key: str, result: CheckResult) -> None:
        self._write(self.store.check_key(self.video_id, result.shot.index), key, {
            "shot": result.shot.model_dump(mode="json"), "flow": result.flow,
            "bars": astuple(result.bars), "rig": result.rig,
        })

    def chunk(self, chunk: ChunkTask, key: str) -> ChunkResult | None:
        return self._read(self._chunk(chunk), key, lambda data: ChunkResult(
            data["start"], [Frame.model_validate(f) for f in data["frames"]],
            data["checked"], data["best_max_flow"], data.get("error"),
        ))

    def store_chunk(self, key: str, chunk: ChunkTask, result: ChunkResult) -> None:
        self._write(self._chunk(chunk), key, {
            "start": result.start, "frames": [f.model_dump(mode="json") for f in result.frames],
            "checked": result.checked, "best_max_flow": result.best_max_flow,
            "error": result.error,
        })

    def _chunk(self, chunk: ChunkTask) -> str:
        return self.store.chunk_key(self.video_id, chunk.shot.index, chunk.start, chunk.stop)
