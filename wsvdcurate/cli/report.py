"""`wsvdcurate report`: the dataset's report page and figures (wsvdcurate.report)."""

from __future__ import annotations

from pathlib import Path

import click

from ..out import REPORT_PAGE
from .group import examples, main, open_tables, out_store, with_storage_options


@main.command(epilog=examples(
    "wsvdcurate report dataset/           # then open dataset/report/index.html",
    "wsvdcurate report s3://bucket/dataset/ --to report/   # written there and into report/",
))
@click.argument("out")
@click.option("--to", "to", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="a local folder the page, its figures and numbers.json are written to as "
              "well (for an OUT on object storage, to open from disk)")
@with_storage_options
def report(out: str, to: Path | None, storage_options: str | None) -> None:
    """Write OUT/report/index.html from OUT's tables: the funnel from sources to kept frames,
    the reasons by stage, every threshold check's distribution and curve, the dataset's
    figures as a paper's Table 1 gives them, per format and per source, and the run's cost;
    each figure beside it as PNG and SVG, every number in numbers.json."""
    from ..report.build import build_report

    store = out_store(out, options=storage_options)
    open_tables(store)  # exits saying how to build them where they are missing
    made = build_report(store, to)
    o = made.numbers["overview"]
    figures = sum(name.endswith(".svg") for name in made.files)
    click.echo(f"{made.page}: {o['videos']} videos, {o['shots_accepted']} of {o['shots']} "
               f"shots accepted, {o['frames']} frames kept; {figures} figures (PNG and SVG)"
               + (f"; also in {store.location(REPORT_PAGE)}" if to is not None else ""))
