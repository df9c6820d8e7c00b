"""Writing OUT/tables: a video's part with its manifest, compaction when a run ends, and a
rebuild from the manifests alone.

A run writes each video's rows as parts (`tables/parts/<table>/<id>.parquet`, the videos part
last: it is what makes the others count) right after its manifest. Readers take the compacted
tables less the videos that have parts, plus the parts, so a killed run leaves readable tables
of what it finished. Compaction merges the parts into the compacted tables (sorted by video id,
a video's old rows dropped) and first brings in any manifest the tables do not hold as it is:
one written by an older version, copied in, or written just before a kill.
"""

from __future__ import annotations

import io
import logging
from bisect import bisect_left
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..manifest import Manifest
from ..out import MANIFESTS, TABLE_PARTS, OutStore
from .derive import manifest_rows, to_table
from .schema import NAMES, SCHEMAS

log = logging.getLogger("wsvdcurate")

ROW_GROUP_ROWS = 128 * 1024  # rows buffered before a row group is written
DICT_ROWS = 8192  # rows made into a table at a time in a rebuild
COMPRESSION = "zstd"
_PART_ORDER = ("frames", "reasons", "shots", "recipes", "videos")  # videos last
_BY_VIDEO = tuple(name for name in NAMES if name != "recipes")


@dataclass
class BuildStats:
    videos: int = 0
    rows: dict[str, int] = field(default_factory=dict)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (manifest key, why)


def write_parts(store: OutStore, manifest: Manifest) -> None:
    """A video's rows of every table, from its manifest just written."""
    key = store.manifest_key(manifest.video.id)
    rows = manifest_rows(manifest, key, store.modified_ns(key))
    for name in _PART_ORDER:
        store.write_bytes(store.table_part_key(name, manifest.video.id),
                          _parquet_bytes(to_table(name, rows[name])))


def part_ids(store: OutStore) -> list[str]:
    """The videos with parts (a videos part: the others without one do not count)."""
    return [Path(key).stem for key in store.list(f"{TABLE_PARTS}/videos", "*.parquet")]


def compact(store: OutStore) -> BuildStats:
    """Merge the parts into the compacted tables, with the manifests the tables lack or hold
    older versions of; drop the rows of videos whose manifests are gone."""
    if _older(store):  # another version's columns: made again, from the manifests
        log.info("%s: the tables have another version's columns; rebuilding them from the "
                 "manifests", store)
        return rebuild(store)
    live = {Path(key).stem: ns for key, ns in store.modified(MANIFESTS, "*.json").items()}
    stats = BuildStats()
    known = _recorded_times(store)
    for video_id, ns in live.items():
        if known.get(video_id) != ns:
            try:
                write_parts(store, store.read_manifest(video_id))
            except (OSError, ValueError) as exc:
                stats.skipped.append((store.manifest_key(video_id), _why(exc)))
    parts = [i for i in part_ids(store) if i in live]
    if not parts and set(known) <= set(live) and all(store.is_file(store.table_key(n))
                                                     for n in NAMES):
        stats.videos = len(known)
        return stats  # nothing new, nothing gone: the tables are as they are
    bad = {Path(key).stem for key, _ in stats.skipped}
    keep = pa.array(sorted(set(live) - set(parts) - bad), pa.string())
    for name in _BY_VIDEO:
        stats.rows[name] = _merge(store, name, keep, parts)
    stats.rows["recipes"] = _merge_recipes(store, parts)
    stats.videos = stats.rows["videos"]
    store.remove_tree(TABLE_PARTS)
    return stats


def rebuild(store: OutStore, report: Callable[[str, str], None] | None = None) -> BuildStats:
    """Every table from the manifests alone, one manifest at a time (memory stays flat however
    many there are). A manifest that does not parse is reported (key, why) and skipped."""
    stats = BuildStats(rows=dict.fromkeys(NAMES, 0))
    recipes: dict[str, str] = {}
    times = store.modified(MANIFESTS, "*.json")
    with ExitStack() as stack:
        writers = {name: _Writer(stack.enter_context(store.writing(store.table_key(name))),
                                 name) for name in _BY_VIDEO}
        for key, ns in times.items():
            try:
                manifest = Manifest.model_validate_json(store.read_text(key))
            except (OSError, ValueError) as exc:
                stats.skipped.append((key, _why(exc)))
                if report is not None:
                    report(key, _why(exc))
                continue
            rows = manifest_rows(manifest, key, ns)
            for name in _BY_VIDEO:
                writers[name].add_rows(rows[name])
            recipes.update((r["recipe_hash"], r["recipe"]) for r in rows["recipes"])
            stats.videos += 1
        for name, writer in writers.items():
            stats.rows[name] = writer.close()
    _put(store, "recipes", to_table("recipes", [
        {"recipe_hash": h, "recipe": r} for h, r in sorted(recipes.items())]))
    stats.rows["recipes"] = len(recipes)
    store.remove_tree(TABLE_PARTS)
    return stats


# ---------------------------------------------------------------- the pieces


def _merge(store: OutStore, name: str, keep: pa.Array, parts: list[str]) -> int:
    """The compacted table's rows of `keep`, with the parts' rows in video-id order."""
    pending = sorted(parts)
    with store.writing(store.table_key(name)) as tmp:
        writer = _Writer(tmp, name)
        for batch in compacted_batches(store, name):
            batch = batch.filter(pc.is_in(batch.column("video_id"), value_set=keep))
            if not batch.num_rows:
                continue
            ids = batch.column("video_id").to_pylist()
            start = 0
            while pending and pending[0] <= ids[-1]:
                cut = bisect_left(ids, pending[0], lo=start)
                writer.add(batch.slice(start, cut - start))
                writer.add(read_part(store, name, pending.pop(0)))
                start = cut
            writer.add(batch.slice(start))
        for video_id in pending:
            writer.add(read_part(store, name, video_id))
        return writer.close()


def _merge_recipes(store: OutStore, parts: list[str]) -> int:
    tables = [read_part(store, "recipes", video_id) for video_id in parts]
    if store.is_file(store.table_key("recipes")):
        tables.append(read_whole(store, store.table_key("recipes")))
    used = set(pc.unique(read_whole(store, store.table_key("videos"), ["recipe_hash"])
                         .column(0)).to_pylist())
    recipes = {}
    for table in tables:
        for row in table.to_pylist():
            if row["recipe_hash"] in used:
                recipes[row["recipe_hash"]] = row["recipe"]
    _put(store, "recipes", to_table("recipes", [
        {"recipe_hash": h, "recipe": r} for h, r in sorted(recipes.items())]))
    return len(recipes)


def compacted_batches(store: OutStore, name: str, columns: list[str] | None = None,
                      batch_size: int = 64 * 1024) -> Iterator[pa.RecordBatch]:
    """The compacted table's rows, in this version's columns (a column an older version did
    not write reads as nulls)."""
    key = store.table_key(name)
    if not store.is_file(key):
        return
    wanted = columns or SCHEMAS[name].names
    with store.open(key) as f:
        file = pq.ParquetFile(f)
        have = [c for c in wanted if c in file.schema_arrow.names]
        for batch in file.iter_batches(batch_size=batch_size, columns=have):
            yield _conformed(batch, name, wanted)


def read_whole(store: OutStore, key: str, columns: list[str] | None = None) -> pa.Table:
    """A Parquet file of OUT read whole on this thread, and closed. `pq.read_table` on a
    Python file reads ahead on Arrow's I/O threads, which release the file's buffers later and
    need the GIL to: a process that ended meanwhile aborted there (SIGABRT at exit, seen once
    in a Ray run's driver)."""
    with store.open(key) as f:
        return pq.ParquetFile(f).read(columns=columns)


def read_part(store: OutStore, name: str, video_id: str,
              columns: list[str] | None = None) -> pa.Table:
    key = store.table_part_key(name, video_id)
    wanted = columns or SCHEMAS[name].names
    if not store.is_file(key):  # a part the run was killed before writing: the video has none
        return SCHEMAS[name].empty_table().select(wanted)
    table = read_whole(store, key)
    return pa.Table.from_batches([_conformed(b, name, wanted) for b in table.to_batches()],
                                 pa.schema([SCHEMAS[name].field(c) for c in wanted]))


def _conformed(batch: pa.RecordBatch, name: str, columns: list[str]) -> pa.RecordBatch:
    """A batch with exactly these columns of the table's schema, nulls where it has none."""
    schema = SCHEMAS[name]
    arrays = [batch.column(c).cast(schema.field(c).type) if c in batch.schema.names
              else pa.nulls(batch.num_rows, schema.field(c).type) for c in columns]
    return pa.RecordBatch.from_arrays(arrays, schema=pa.schema([schema.field(c)
                                                                for c in columns]))


def _older(store: OutStore) -> bool:
    """Whether a compacted table was written with other columns (by another version)."""
    for name in NAMES:
        key = store.table_key(name)
        if store.is_file(key):
            with store.open(key) as f:
                if pq.ParquetFile(f).schema_arrow != SCHEMAS[name]:
                    return True
    return False


def _recorded_times(store: OutStore) -> dict[str, int | None]:
    """Each tabled video's manifest time as its rows recorded it (a part's over the
    compacted table's)."""
    times: dict[str, int | None] = {}
    for batch in compacted_batches(store, "videos", ["video_id", "manifest_modified_ns"]):
        times.update(zip(*(c.to_pylist() for c in batch.columns), strict=True))
    for video_id in part_ids(store):
        try:
            part = read_part(store, "videos", video_id, ["manifest_modified_ns"])
        except (OSError, pa.ArrowException):
            times.pop(video_id, None)  # unreadable: made again from the manifest
            continue
        times[video_id] = part.column(0)[0].as_py() if part.num_rows else None
    return times


class _Writer:
    """A Parquet file written in row groups of about ROW_GROUP_ROWS rows."""

    def __init__(self, path: Path, name: str) -> None:
        self.name, self.rows = name, 0
        self._writer = pq.ParquetWriter(path, SCHEMAS[name], compression=COMPRESSION)
        self._pending: list[pa.Table | pa.RecordBatch] = []
        self._pending_rows = 0
        self._dicts: list[dict] = []

    def add(self, data: pa.Table | pa.RecordBatch) -> None:
        if data.num_rows:
            self._pending.append(data)
            self._pending_rows += data.num_rows
            if self._pending_rows >= ROW_GROUP_ROWS:
                self._flush()

    def add_rows(self, rows: list[dict]) -> None:
        self._dicts += rows
        if len(self._dicts) >= DICT_ROWS:
            made, self._dicts = to_table(self.name, self._dicts), []
            self.add(made)

    def _flush(self) -> None:
        if self._dicts:
            self._pending.append(to_table(self.name, self._dicts))
            self._pending_rows += len(self._dicts)
            self._dicts = []
        if self._pending_rows:
            tables = [p if isinstance(p, pa.Table) else pa.Table.from_batches([p])
                      for p in self._pending]
            self._writer.write_table(pa.concat_tables(tables), row_group_size=ROW_GROUP_ROWS)
            self.rows += self._pending_rows
        self._pending, self._pending_rows = [], 0

    def close(self) -> int:
        self._flush()
        self._writer.close()
        return self.rows


def _parquet_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression=COMPRESSION)
    return sink.getvalue()


def _put(store: OutStore, name: str, table: pa.Table) -> None:
    store.write_bytes(store.table_key(name), _parquet_bytes(table))


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"[:300]
