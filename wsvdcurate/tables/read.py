"""Reading OUT/tables: the compacted tables less the videos a run has written again since,
plus those videos' parts (the state of a run in progress, or of one killed)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from ..out import MANIFESTS, OutStore, open_out
from .build import compacted_batches, part_ids, read_part
from .schema import SCHEMAS


class TablesMissing(LookupError):
    """OUT has no tables; the message says how to build them."""


class Tables:
    """The tables of one OUT."""

    def __init__(self, store: OutStore) -> None:
        self.store = store
        self.parts = part_ids(store)
        if (not self.parts and not store.is_file(store.table_key("videos"))
                and store.list(MANIFESTS, "*.json")):  # (none yet: a run's first video)
            raise TablesMissing(
                f"{store} has no tables (OUT/tables/): run `wsvdcurate tables {store}` to build "
                "them from its manifests; runs keep them up to date from then on")

    @classmethod
    def open(cls, out: OutStore | Path | str) -> Tables:
        return cls(open_out(out))

    def batches(self, name: str, columns: list[str] | None = None,
                batch_size: int = 64 * 1024) -> Iterator[pa.RecordBatch]:
        """The table's rows in batches (compacted ones in video-id order, then the parts')."""
        wanted = columns or SCHEMAS[name].names
        read = wanted if "video_id" in wanted or name == "recipes" else ["video_id", *wanted]
        superseded = pa.array(self.parts, pa.string())
        for batch in compacted_batches(self.store, name, read, batch_size):
            if self.parts and name != "recipes":
                batch = batch.filter(pc.invert(pc.is_in(batch.column("video_id"),
                                                        value_set=superseded)))
            if batch.num_rows:
                yield batch.select(wanted)
        for video_id in self.parts:
            for batch in read_part(self.store, name, video_id, read).to_batches():
                yield batch.select(wanted)

    def read(self, name: str, columns: list[str] | None = None) -> pa.Table:
        schema = SCHEMAS[name]
        wanted = columns or schema.names
        batches = list(self.batches(name, wanted))
        return pa.Table.from_batches(batches, pa.schema([schema.field(c) for c in wanted]))

    def recipes(self) -> dict[str, dict[str, Any]]:
        """Each recipe hash's recipe."""
        table = self.read("recipes")
        return {h: json.loads(r) for h, r in zip(table.column("recipe_hash").to_pylist(),
                                                 table.column("recipe").to_pylist(),
                                                 strict=True)}

    def missing_manifests(self, video_ids: set[str]) -> int:
        """How many manifests in OUT the tables do not hold (a run still writing, or
        manifests written by an older version or copied in)."""
        listed = {key.rsplit("/", 1)[-1].removesuffix(".json")
                  for key in self.store.list(MANIFESTS, "*.json")}
        return len(listed - video_ids)
