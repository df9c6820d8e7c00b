"""`wsvdcurate report OUT`: the report's numbers from OUT's tables, its figures, its page,
written to OUT/report/ through OUT's store (a folder or a URL), and to a local folder if asked.

    OUT/report/index.html        the page
    OUT/report/<figure>.png|svg  each figure, both ways
    OUT/report/numbers.json      every number the page and the figures show
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..out import REPORT_PAGE, OutStore, atomic_write_bytes, open_out
from ..tables import Tables
from ..tables.whatif import ShotVerdicts
from .numbers import dataset_numbers
from .thresholds import check_numbers, static_numbers


@dataclass
class Report:
    """What was written: the page's location, and the files (name: bytes) beside it."""

    page: Path | str
    numbers: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)


def report_numbers(tables: Tables) -> dict[str, Any]:
    """Every number of the report, from OUT's tables alone."""
    numbers = dataset_numbers(tables)
    verdicts = ShotVerdicts(tables)
    numbers["checks"] = check_numbers(verdicts)
    numbers["static"] = static_numbers(verdicts)
    return numbers


def build_report(out: OutStore | Path | str, to: Path | None = None) -> Report:
    """Write OUT/report/ (and the same files into `to`, a local folder, where given)."""
    from .figures import figures  # matplotlib, only for the command that draws
    from .page import render

    store = open_out(out)
    tables = Tables(store)
    numbers = report_numbers(tables)
    files = {f"{name}.{kind}": data for name, made in figures(numbers)
             for kind, data in made.items()}
    files["numbers.json"] = (json.dumps(numbers, indent=1) + "\n").encode()
    title = Path(store.resolved().url()).name
    generated = datetime.now(UTC).isoformat(timespec="seconds")
    files["index.html"] = render(f"{title}: dataset report", generated, numbers).encode()
    for name, data in files.items():  # the page last: it names the others
        if name != "index.html":
            store.write_bytes(store.report_key(name), data)
    store.write_bytes(REPORT_PAGE, files["index.html"])
    if to is not None:
        to.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            atomic_write_bytes(to / name, data)
    page = to / "index.html" if to is not None else store.location(REPORT_PAGE)
    return Report(page, numbers, files)
