"""OUT/tables: Parquet tables of every video, shot, reason and kept frame, derived from the
manifests (which stay the source of truth), so that a dataset of 100,000 videos is queried
without reading 100,000 JSON files. Columns: manifests/README.md, "Tables"."""

from .build import BuildStats, compact, rebuild, write_parts
from .read import Tables, TablesMissing
from .schema import COLUMNS, NAMES, SCHEMAS

__all__ = ["COLUMNS", "NAMES", "SCHEMAS", "BuildStats", "Tables", "TablesMissing", "compact",
           "rebuild", "write_parts"]
