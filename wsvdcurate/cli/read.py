"""The commands that read a run's OUT: `inspect`, `review`, `override`, `frames`, `tables`
and `export`."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import get_args

import click

from ..exit_codes import EXIT_USAGE
from ..manifest import ReasonCode
from ..out import OVERRIDES, REPORT_PAGE, RunLockedError
from ..overrides import OverridesError, read_overrides
from ..remote import is_url
from .group import (
    examples,
    main,
    open_tables,
    out_store,
    tables_behind,
    with_storage_options,
)


@main.command(epilog=examples(
    "wsvdcurate inspect dataset/",
    "wsvdcurate inspect dataset/ --video clip.mp4",
    "wsvdcurate inspect dataset/ --reason lr_consistency --json",
    "wsvdcurate inspect dataset/ --what-if stereo_checks.min_lr_fraction=0.6",
))
@click.argument("out")
@click.option("--video", "video", default=None, metavar="ID|NAME",
              help="one video in detail: every shot's verdict, with values and thresholds")
@click.option("--reason", "reason", default=None, type=click.Choice(get_args(ReasonCode)),
              help="every video and shot rejected for this reason, nearest to its threshold "
              "first (what a change of that threshold would win back)")
@click.option("--what-if", "what_if", multiple=True, metavar="SECTION.NAME=VALUE",
              help="how many shots and kept frames a threshold would flip, from the metrics the "
              "tables hold, before a rerun (repeatable): brightness.min_mean_luma, "
              "text.max_coverage, stereo_checks.max_vertical_fraction, "
              "stereo_checks.min_range_px, stereo_checks.min_lr_fraction, "
              "frames.static_max_flow_px")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@with_storage_options
def inspect(out: str, video: str | None, reason: str | None, what_if: tuple[str, ...],
            as_json: bool, storage_options: str | None) -> None:
    """Summarise a dataset: videos by status and format, reason counts, one line per video."""
    from ..inspect import (
        find_video,
        reason_rows,
        render_reason,
        render_text,
        render_video,
        summarise,
    )

    store = out_store(out, options=storage_options)
    tables = open_tables(store)
    if what_if:
        from ..tables.whatif import WhatIfError, parse, render
        from ..tables.whatif import what_if as answer

        try:
            result = answer(tables, parse(list(what_if)))
        except WhatIfError as exc:
            raise click.UsageError(str(exc)) from exc
        click.echo(json.dumps(result, indent=2) if as_json else render(result))
        return
    if reason is not None:
        rows = reason_rows(tables, reason)
        click.echo(json.dumps(rows, indent=2) if as_json else render_reason(rows, reason))
        return
    if video is not None:
        try:
            m = store.read_manifest(find_video(tables, video))
        except (LookupError, OSError, ValueError) as exc:
            raise click.UsageError(str(exc)) from exc
        try:
            entries = read_overrides(store)
        except OverridesError as exc:
            raise click.UsageError(str(exc)) from exc
        click.echo(m.model_dump_json(indent=2) if as_json else render_video(m, entries))
        return
    summary = summarise(tables)
    tables_behind(tables, {v["id"] for v in summary["per_video"]})
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(render_text(summary))
        click.echo(f"\nin figures (the funnel, each threshold's distribution and curve): "
                   f"`wsvdcurate report {out}` writes {store.url(REPORT_PAGE)}")


@main.command(epilog=examples(
    "wsvdcurate review dataset/           # then open dataset/review/index.html",
    "wsvdcurate review dataset/ --serve   # http://127.0.0.1:8765, with verdict buttons",
    "wsvdcurate review dataset/ --reason lr_consistency --sample 200   # a page of 200 of them",
))
@click.argument("out")
@click.option("--serve", is_flag=True, help="serve the page on 127.0.0.1, with buttons that "
              "give verdicts by hand (written to OUT/overrides.json)")
@click.option("--port", type=click.IntRange(min=0, max=65535), default=8765, show_default=True,
              help="with --serve (0: any free port)")
@click.option("--page-dir", type=click.Path(path_type=Path), default=Path("review"),
              show_default=True, help="for an OUT on a store: the local folder the page and its "
              "pictures are copied to, to open from disk")
@click.option("--status", type=click.Choice(["accepted", "rejected"]), default=None,
              help="only the shots of this status")
@click.option("--reason", default=None, type=click.Choice(get_args(ReasonCode)),
              help="only the shots rejected for this reason")
@click.option("--video", default=None, metavar="ID|NAME", help="only this video's shots")
@click.option("--sample", type=click.IntRange(min=1), default=None,
              help="at most this many of the shots selected, drawn at random")
@click.option("--seed", type=int, default=0, show_default=True, help="the --sample's draw")
@with_storage_options
def review(out: str, serve: bool, port: int, page_dir: Path, status: str | None,
           reason: str | None, video: str | None, sample: int | None, seed: int,
           storage_options: str | None) -> None:
    """Write OUT/review/index.html: every video and shot with its pictures, metrics against
    their thresholds and reasons (pictures a run did not make are made first), or only the
    shots selected (--status, --reason, --video, --sample: the pictures of those alone are
    made). For an OUT on a store, the page and its pictures are copied to --page-dir too."""
    from ..review.build import build_review
    from ..review.page import copy_page
    from ..review.select import Selection
    from ..review.server import serve as serve_page

    store = out_store(out, options=storage_options)
    open_tables(store)  # exits saying how to build them where they are missing
    selection = Selection(status, reason, video, sample, seed)
    try:
        page, stats = build_review(store, selection)
    except LookupError as exc:
        raise click.UsageError(str(exc)) from exc
    if is_url(out):
        page = copy_page(store, page_dir)
    chosen = f" ({selection.describe()})" if selection.describe() else ""
    click.echo(f"{page}: {stats.shots} shots{chosen}; pictures made now: "
               f"{stats.pictures_from_frames} from kept frames, {stats.pictures_decoded} "
               f"decoded again, {stats.strips} strips" + (
                   f"; {stats.pictures_missing} without (video not readable)"
                   if stats.pictures_missing else ""))
    if not serve:
        return
    try:
        serve_page(store, open_tables(store), port,
                   lambda url: click.echo(f"serving {url} (Ctrl-C to stop)"), selection)
    except OSError as exc:
        raise click.UsageError(f"cannot serve on 127.0.0.1:{port}: {exc}; "
                               "try another --port") from exc
    except KeyboardInterrupt:
        click.echo("stopped")


VERDICT_FLAGS = {"accept": "accept the shot (over the shot-level checks that rejected it)",
                 "reject": "reject the shot, or with no --shot the whole video",
                 "native": "the shot's second view was shot by a second camera: not `converted`",
                 "swap-eyes": "the video's eyes are stored the other way round: redo its shots",
                 "not-stereo": "the video is not stereo: reject it",
                 "clear": "remove the verdict given to the shot (or video)"}


def _verdict_options(command: Callable[..., None]) -> Callable[..., None]:
    for flag, help_text in reversed(VERDICT_FLAGS.items()):
        command = click.option(f"--{flag}", "verdict", flag_value=flag.replace("-", "_"),
                               help=help_text)(command)
    return command


@main.command(epilog=examples(
    "wsvdcurate override dataset/ clip.mp4 --shot 3 --reject --note \"warped\"",
    "wsvdcurate override dataset/ clip.mp4 --swap-eyes   # VIDEO: a file name or id prefix",
    "wsvdcurate override dataset/ clip.mp4 --shot 2 --native   # judged converted, it is not",
    "wsvdcurate run videos/ --out dataset/   # the same run again: applies them",
))
@click.argument("out")
@click.argument("video", metavar="VIDEO")
@click.option("--shot", type=click.IntRange(min=0), default=None, help="the shot's index")
@_verdict_options
@click.option("--note", default="", help="why (kept in the manifest's reason message)")
@with_storage_options
def override(out: str, video: str, shot: int | None, verdict: str | None, note: str,
             storage_options: str | None) -> None:
    """Give a verdict by hand to a VIDEO (id prefix or file name) or one of its shots; it is
    written to OUT/overrides.json, and the next run into OUT honours it."""
    from ..inspect import find_video
    from ..overrides import set_override

    if verdict is None:
        raise click.UsageError(f"give one of {', '.join('--' + f for f in VERDICT_FLAGS)}")
    store = out_store(out, options=storage_options)
    try:
        m = store.read_manifest(find_video(open_tables(store), video))
        if shot is not None and shot not in {s.index for s in m.shots}:
            raise LookupError(f"{m.video.path} has no shot {shot} (it has "
                              f"{len(m.shots)}: `wsvdcurate inspect {out} --video {m.video.id}`)")
        set_override(store, m.video.id, shot, None if verdict == "clear" else verdict, note)
    except (LookupError, OverridesError, OSError, ValueError) as exc:
        raise click.UsageError(str(exc)) from exc
    what = f"{m.video.path} (id {m.video.id})" + (f" shot {shot}" if shot is not None else "")
    done = "cleared" if verdict == "clear" else verdict
    click.echo(f"{what}: {done}; written to {store.url(OVERRIDES)}. Rerun into {out} "
               "(the same `wsvdcurate run` command) to apply it")


@main.command(epilog=examples("wsvdcurate frames dataset/ > train.jsonl"))
@click.argument("out")
@click.option("--absolute", is_flag=True, help="absolute paths (or URLs, for an OUT on a store), "
              "not paths relative to OUT")
@with_storage_options
def frames(out: str, absolute: bool, storage_options: str | None) -> None:
    """Every kept frame as a JSON line: its video, shot, frame number and time, the left view and
    disparity EXR (the list a training loader reads)."""
    from ..inspect import frame_lines

    store = out_store(out, options=storage_options)
    root = store.resolved().url() if absolute else None
    try:
        for lines in frame_lines(open_tables(store), root):
            sys.stdout.write(lines)
        sys.stdout.flush()
    except BrokenPipeError:  # `frames OUT | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # (Python's docs' way)
        sys.exit(0)


@main.command(epilog=examples(
    "wsvdcurate tables dataset/",
    "duckdb -c \"select count(*) from 'dataset/tables/frames.parquet' where valid_fraction > 0.8\"",
))
@click.argument("out")
@with_storage_options
def tables(out: str, storage_options: str | None) -> None:
    """Rebuild OUT/tables (videos, shots, reasons, frames, recipes) from OUT's manifests alone:
    for an OUT copied from elsewhere, made by an older version, or whose tables were deleted.
    A run keeps them up to date itself."""
    from ..tables import rebuild

    store = out_store(out, options=storage_options)

    def skipped(key: str, why: str) -> None:
        click.echo(f"skipped {store.url(key)}: {why}", err=True)

    try:
        with store.run_lock():
            stats = rebuild(store, skipped)
    except RunLockedError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)
    rows = ", ".join(f"{name} {n}" for name, n in stats.rows.items())
    click.echo(f"tables of {stats.videos} videos in {store.url('tables')}: {rows}" + (
        f"; {len(stats.skipped)} manifests skipped (above)" if stats.skipped else ""))


@main.command(epilog=examples(
    "wsvdcurate export dataset/ --webdataset shards/",
    "wsvdcurate export dataset/ --webdataset shards/val --split val --shard-size 100",
))
@click.argument("out")
@click.option("--webdataset", "directory", required=True, type=click.Path(path_type=Path),
              help="folder for the tar shards (WebDataset conventions: KEY.jpg, KEY.next.jpg, "
              "KEY.disparity.npy, KEY.valid.png, KEY.json)")
@click.option("--shard-size", type=click.IntRange(min=1), default=None,
              help="samples per shard [default: 200, about 220 MB at 640 px, 330 MB with flow]")
@click.option("--split", type=click.Choice(["train", "val", "test"]), default=None,
              help="only the videos of this split (by video id, 80/10/10) [default: all]")
@with_storage_options
def export(out: str, directory: Path, shard_size: int | None, split: str | None,
           storage_options: str | None) -> None:
    """Write OUT's training pairs (each kept frame with the next kept frame of its shot, less
    manual rejects in OUT/overrides.json) as WebDataset tar shards."""
    from ..train.shards import DEFAULT_SHARD_SIZE, write_shards

    store = out_store(out, options=storage_options)
    shards, samples = write_shards(store, directory, shard_size or DEFAULT_SHARD_SIZE, split)
    if not shards:
        click.echo(f"no training pairs in {out}: no accepted shot has two kept frames", err=True)
        return
    pattern = directory / f"wsvd-{{000000..{len(shards) - 1:06d}}}.tar"
    click.echo(f"wrote {samples} samples in {len(shards)} shards: {pattern}")


