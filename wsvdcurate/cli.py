"""The command line: fetch, run, inspect, review, override, frames, export, recipe show, sample,
schema."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, get_args

import click

from .executors import EXECUTORS, ExecutorError, ExecutorSpec
from .fetch import (
    RECORDS_FILE,
    RETRYABLE,
    STATUS_MEANING,
    FetchOptions,
    FetchSummary,
    SourceError,
    SourceRecord,
    expand,
    is_list_file,
)
from .fetch import fetch as fetch_sources
from .ingest import discover
from .manifest import ReasonCode, write_schema
from .overrides import OverridesError, read_overrides
from .recipe import Recipe, RecipeError, load_recipe, recipe_to_toml
from .run import EXIT_FAILED, EXIT_OK, EXIT_USAGE, Run, RunLockedError, RunSummary
from .storage import StorageError, find_videos, is_url, parse_options
from .store import MANIFESTS, OVERRIDES, VIDEOS, OutError, OutStore
from .units.tasks import CHUNK_FRAMES
from .video import VIDEO_EXTENSIONS

if TYPE_CHECKING:
    from .tables import Tables


def _out_store(out: str, for_run: bool = False, options: str | None = None) -> OutStore:
    """OUT's store (a folder, or a URL on object storage with `--storage-options`), or exit 2
    with one line that says what was given and what to pass."""
    try:
        parsed = parse_options(options)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        return OutStore.for_run(out, parsed) if for_run else OutStore.existing(out, parsed)
    except (OutError, StorageError) as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)


def _tables(store: OutStore) -> Tables:
    """OUT's tables, or exit 2 saying how to build them."""
    from .tables import Tables, TablesMissing

    try:
        return Tables(store)
    except TablesMissing as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)


def _tables_behind(tables: Tables, tabled: set[str]) -> None:
    """A line on stderr where OUT holds manifests its tables do not (yet)."""
    missing = tables.missing_manifests(tabled)
    if missing:
        click.echo(f"note: {missing} manifests in {tables.store} are not in its tables (a run "
                   f"still going, or written by an older version): `wsvdcurate tables "
                   f"{tables.store}` brings them in", err=True)


OUT_HELP = "output folder, or a URL on object storage (s3://bucket/prefix, gs://..., memory://)"


def _storage_options(command: Callable[..., None]) -> Callable[..., None]:
    """`--storage-options JSON`: what the store's filesystem takes beyond the standard places
    (AWS_* variables and profiles, AWS_ENDPOINT_URL, GOOGLE_APPLICATION_CREDENTIALS)."""
    return click.option(
        "--storage-options", "storage_options", default=None, metavar="JSON",
        help="keyword arguments of the fsspec filesystem of s3://, gs://, az:// paths, as a JSON "
        "object, e.g. '{\"endpoint_url\": \"http://127.0.0.1:9000\"}' (never written anywhere)",
    )(command)


def examples(*lines: str) -> str:
    """A command's epilog: its examples, one per line, as `--help` shows them."""
    return "\b\nExamples:\n" + "\n".join(f"  {line}" for line in lines) + "\n"


MAIN_EPILOG = examples(
    "wsvdcurate sample videos/sample.mp4      # a short half-SBS clip to try it on",
    "wsvdcurate run videos/ --out dataset/    # curate every video under videos/",
    "wsvdcurate inspect dataset/              # what was kept, what was rejected and why",
    "wsvdcurate review dataset/               # dataset/review/index.html: every shot pictured",
) + "\nEach command's --help has its own. Docs: README.md and docs/ beside the package's source."

RUN_EPILOG = examples(
    "wsvdcurate run videos/ --out dataset/",
    "wsvdcurate run a.mp4 b.mkv --out dataset/ --recipe stages/preview.toml --workers 2",
    "wsvdcurate run /shared/videos --out /shared/dataset --executor ray --ray-address HEAD:6379",
) + f"""\b
Exit status:
  {EXIT_OK}  every video was processed (accepted or rejected)
  {EXIT_FAILED}  at least one video failed (see its manifest's error, or `wsvdcurate inspect`)
  {EXIT_USAGE}  bad arguments, a bad recipe, --out in use by another run, or a Ray cluster
     that cannot run it (a node without the inputs or OUT, no cluster at --ray-address)
  130, 143  interrupted (Ctrl-C, SIGTERM): what finished is kept; run it again to resume
"""


@click.group(context_settings={"help_option_names": ["-h", "--help"]}, epilog=MAIN_EPILOG)
@click.version_option(package_name="wsvdcurate")
def main() -> None:
    """Curate a depth-supervision dataset from stereo 3D videos (the WSVD pipeline)."""


FAILURES_SHOWN = 20  # at the end of a run; inspect lists them all

FETCH_EPILOG = """\b
Examples:
  wsvdcurate fetch dQw4w9WgXcQ https://vimeo.com/76979871 --to videos/
  wsvdcurate fetch wsvd_list.csv --to videos/ --jobs 4 --rate 4M
  wsvdcurate fetch "ytsearch50:vr180 3d" --to candidates/ --screen --sleep 5
\b
A SOURCE is a URL, a YouTube id, a playlist, channel or page of several videos (expanded into its
videos), a yt-dlp search (ytsearchN:QUERY, ytsearchdateN:QUERY), or a list file of them: plain
text (one a line, optionally with start and end), CSV/TSV with a header, or JSON Lines, with a
`url` or `id` column and optional `start`/`end` (seconds or HH:MM:SS.mmm): only that clip is
downloaded where the site allows it. --screen judges a few seconds of each video with the
stereo-format stage first: mono ones are recorded not_stereo and not downloaded.
DIR/sources.jsonl says what became of each video; run the same command again to resume (a
playlist is expanded again, and only its new videos are fetched). A site's terms of use apply
to what you fetch.
\b
Exit status:
  0  every source was fetched, or failed in a way a rerun will not change (removed, 403, ...)
  1  some failed in a way a rerun may fix (timeout, network, truncated, blocked by a bot
     check): run it again
  2  bad arguments
  130, 143  interrupted: run it again to complete
"""


def _bandwidth(value: str | None) -> float | None:
    if value is None:
        return None
    from yt_dlp.utils import parse_bytes

    rate = parse_bytes(value)
    if not rate:
        raise click.BadParameter(f"{value!r} is not a rate: give bytes a second, e.g. 500K or 4M")
    return float(rate)


@main.command(epilog=FETCH_EPILOG)
@click.argument("sources", nargs=-1, required=True)
@click.option("--to", "folder", required=True, type=click.Path(path_type=Path),
              help="folder for the videos and sources.jsonl")
@click.option("--jobs", type=click.IntRange(min=1), default=2, show_default=True,
              help="downloads at once")
@click.option("--rate", default=None, metavar="BYTES/S",
              help="bandwidth cap for all downloads together, e.g. 4M [default: none]")
@click.option("--max-height", type=click.IntRange(min=1), default=1080, show_default=True,
              help="the tallest video format taken (the best single file up to it)")
@click.option("--retries", type=click.IntRange(min=0), default=5, show_default=True,
              help="retries of a failed transfer, 1 s apart and doubling")
@click.option("--timeout", "timeout_s", type=click.FloatRange(min=0.1), default=30.0,
              show_default=True, help="seconds without an answer before a transfer fails")
@click.option("--retry-unavailable", is_flag=True,
              help="try again the sources a site said are gone, forbidden or not stereo")
@click.option("--max-per-source", type=click.IntRange(min=1), default=None,
              help="videos taken from one playlist, channel, page or search [default: all]")
@click.option("--screen", is_flag=True, help="judge a few seconds of each video with the "
              "stereo-format stage before fetching it; mono ones are not downloaded")
@click.option("--screen-seconds", type=click.FloatRange(min=0.5), default=4.0,
              show_default=True, help="how much of a video --screen reads, from its middle")
@click.option("--recipe", "recipes", multiple=True, type=click.Path(path_type=Path),
              help="TOML recipe whose [stereo_format] thresholds --screen uses (repeatable)")
@click.option("--cookies", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              default=None, help="a Netscape cookies.txt for the sites (yt-dlp's --cookies)")
@click.option("--cookies-from-browser", default=None,
              metavar="BROWSER[+KEYRING][:PROFILE][::CONTAINER]",
              help="the sites' cookies from a browser's profile, as yt-dlp reads them")
@click.option("--sleep", "sleep_s", type=click.FloatRange(min=0), default=0.0,
              show_default=True, help="seconds between requests to a site, and before each "
              "download")
@click.option("--max-per-hour", type=click.IntRange(min=1), default=None,
              help="sources started an hour at most, evenly spaced [default: no limit]")
@click.option("--log-level", default="info", show_default=True,
              type=click.Choice(["debug", "info", "warning", "error"]))
def fetch(sources: tuple[str, ...], folder: Path, jobs: int, rate: str | None, max_height: int,
          retries: int, timeout_s: float, retry_unavailable: bool, max_per_source: int | None,
          screen: bool, screen_seconds: float, recipes: tuple[Path, ...], cookies: Path | None,
          cookies_from_browser: str | None, sleep_s: float, max_per_hour: int | None,
          log_level: str) -> None:
    """Download videos from the web (URLs, YouTube ids, playlists, channels, searches, or lists
    of them) into DIR with yt-dlp, recording what became of each in DIR/sources.jsonl."""
    rate_bytes = _bandwidth(rate)
    try:
        stereo_format = load_recipe(*recipes).stereo_format
    except RecipeError as exc:
        raise click.UsageError(str(exc)) from exc
    options = FetchOptions(
        max_height=max_height, retries=retries, timeout_s=timeout_s,
        rate_bytes_s=rate_bytes / jobs if rate_bytes else None, max_per_source=max_per_source,
        screen=screen, screen_seconds=screen_seconds, stereo_format=stereo_format,
        cookies=cookies, cookies_from_browser=_browser_cookies(cookies_from_browser),
        sleep_s=sleep_s, max_per_hour=max_per_hour)
    _logging(log_level)
    summary = _fetch(list(sources), folder, options, jobs, retry_unavailable)
    sys.exit(EXIT_FAILED if summary.retryable else EXIT_OK)


def _browser_cookies(value: str | None) -> tuple | None:
    """--cookies-from-browser as yt-dlp parses its own option of that name."""
    if value is None:
        return None
    import yt_dlp

    try:
        return yt_dlp.parse_options(["--cookies-from-browser", value]).ydl_opts[
            "cookiesfrombrowser"]
    except BaseException as exc:  # optparse exits with SystemExit on a bad value
        raise click.BadParameter(f"{value!r}: give BROWSER[+KEYRING][:PROFILE][::CONTAINER], "
                                 "BROWSER one of brave, chrome, chromium, edge, firefox, "
                                 "opera, safari, vivaldi, whale",
                                 param_hint="--cookies-from-browser") from exc


def _logging(level: str) -> None:
    import logging

    logger = logging.getLogger("wsvdcurate")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
        logger.addHandler(handler)
    logger.setLevel(level.upper())


def _fetch(sources: list[str], folder: Path, options: FetchOptions, jobs: int,
           retry_unavailable: bool) -> FetchSummary:
    """Fetch with a line per source as it ends and a summary; exits 2 or 130/143 itself."""
    try:
        wanted = expand(sources)
    except SourceError as exc:
        raise click.UsageError(str(exc)) from exc

    from .fetch.progress import FetchProgress

    def report(record: SourceRecord, reused: bool) -> None:
        name = record.file or record.url or record.source
        where = f" ({record.where})" if record.where and record.status != "ok" else ""
        listed = f" [{record.from_} #{record.position}]" if record.from_ else ""
        detail = "already fetched" if reused and record.status == "ok" else (
            record.title or "" if record.status == "ok" else record.error or "")
        if reused and record.status != "ok":
            detail += " [kept from an earlier fetch; --retry-unavailable tries again]"
        progress.ended(record, reused)
        progress.echo(f"{record.status:<13} {name}{where}{listed}: {detail}",
                      err=record.status in RETRYABLE)

    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with FetchProgress(len(wanted)) as progress:
            options = dataclasses.replace(options, on_bytes=progress.bytes)
            summary = fetch_sources(wanted, folder, options, jobs, retry_unavailable, report,
                                    progress.listed)
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
        click.echo(f"interrupted: finished sources are in {folder / RECORDS_FILE}; partial "
                   "downloads resume when you run the same command again", err=True)
        sys.exit(128 + signum)
    finally:
        signal.signal(signal.SIGTERM, previous)
    counts = ", ".join(f"{n} {s}" for s, n in sorted(summary.counts.items()))
    click.echo(f"{len(summary.records)} sources: {counts}; recorded in {folder / RECORDS_FILE}")
    for status in sorted(set(summary.counts) - {"ok"}):
        click.echo(f"  {status}: {STATUS_MEANING[status]}")
    if summary.retryable:
        click.echo(f"{len(summary.retryable)} may succeed on a rerun: run the same command "
                   "again", err=True)
    return summary


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: the run stops at once and keeps what finished."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _interrupt(signum: int, _frame: object) -> None:
    raise Terminated(signum)


@main.command(epilog=RUN_EPILOG)
@click.argument("paths", nargs=-1, required=True)
@click.option("--out", required=True, help=OUT_HELP)
@click.option("--recipe", "recipes", multiple=True, type=click.Path(path_type=Path),
              help="TOML recipe overriding the defaults (repeatable; later wins)")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="worker processes, or Ray tasks in flight [default: cores, the cluster's "
              "CPUs / threads on Ray]")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="threads per worker (OpenCV, decoder, models), the CPUs a Ray task asks "
              "for [default: cores / workers; 1 on Ray]")
@click.option("--executor", type=click.Choice(EXECUTORS), default="local", show_default=True,
              help="what runs the work units: the local process pool, or Ray tasks")
@click.option("--ray-address", default=None, metavar="HOST:PORT",
              help="the Ray cluster's head (`ray start --head` prints it) [default: start a "
              "local Ray instance for the run]")
@click.option("--chunk-frames", type=click.IntRange(min=2), default=CHUNK_FRAMES,
              show_default=True, help="frames per work unit of an accepted shot (a long shot is "
              "shared out between the workers; the results do not depend on it)")
@click.option("--force", is_flag=True, help="redo videos already done with this recipe")
@click.option("--log-level", default="info", show_default=True,
              type=click.Choice(["debug", "info", "warning", "error"]))
@_storage_options
def run(paths: tuple[str, ...], out: str, recipes: tuple[Path, ...], workers: int | None,
        threads: int | None, executor: str, ray_address: str | None, chunk_frames: int,
        force: bool, log_level: str, storage_options: str | None) -> None:
    """Process videos (files or folders, searched recursively) into OUT. Source lists and URLs
    (as `wsvdcurate fetch` takes them) are fetched into OUT/videos first."""
    if ray_address is not None and executor != "ray":
        raise click.UsageError("--ray-address is for --executor ray")
    store = _out_store(out, for_run=True, options=storage_options)
    try:
        recipe = load_recipe(*recipes)
    except RecipeError as exc:
        raise click.UsageError(str(exc)) from exc
    stored = [p for p in paths if is_url(p)]
    web = [p for p in paths if p not in stored and (is_list_file(Path(p)) or "://" in p)]
    local = [Path(p) for p in paths if p not in web and p not in stored]
    for path in (p for p in local if not p.exists()):
        click.echo(f"warning: {path} does not exist (skipped)", err=True)
    fetched = None
    if web:
        if is_url(out):
            raise click.UsageError(f"web sources are fetched into OUT/videos, which needs a "
                                   f"local --out: `wsvdcurate fetch {' '.join(web)} --to DIR` "
                                   "first, then run DIR")
        _logging(log_level)
        fetched = _fetch(web, store.path(VIDEOS), FetchOptions(), 2, False)
    inputs = discover((p for p in local if p.exists()),
                      exclude=None if is_url(out) else Path(out))
    inputs += fetched.files(store.path(VIDEOS)) if fetched else []
    inputs += _stored_inputs(stored, parse_options(storage_options))
    if not inputs:
        raise click.UsageError("no input videos found: pass video files or folders holding them")
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        summary = _run(store, recipe, workers, threads, chunk_frames, force, log_level, inputs,
                       ExecutorSpec(executor, ray_address))
    finally:  # called as a library (the tests), the caller's handler comes back
        signal.signal(signal.SIGTERM, previous)
    counts = Counter(m.status for m in summary.manifests.values())
    click.echo(f"{len(summary.manifests)} videos: " + ", ".join(
        f"{n} {s}" for s, n in sorted(counts.items())) + f"; manifests in {store.url(MANIFESTS)}")
    failed = [m for m in summary.manifests.values() if m.error is not None]
    for m in failed[:FAILURES_SHOWN]:
        click.echo(f"failed: {m.video.path}: {m.error.code}: {m.error.message}", err=True)
    if len(failed) > FAILURES_SHOWN:
        click.echo(f"... and {len(failed) - FAILURES_SHOWN} more failed", err=True)
    click.echo(f"inspect them with: wsvdcurate inspect {out}")
    if fetched is not None and fetched.retryable:
        click.echo(f"{len(fetched.retryable)} sources are not fetched yet (see "
                   f"{store.path(VIDEOS) / RECORDS_FILE}): run the same command again", err=True)
        sys.exit(max(summary.exit_code, EXIT_FAILED))
    sys.exit(summary.exit_code)


def _stored_inputs(urls: list[str], options: dict) -> list:
    """The videos under object URLs or prefixes (listed recursively, by extension); exit 2 where
    one cannot be listed or holds no video."""
    found = []
    for url in urls:
        try:
            videos = find_videos(url, options, VIDEO_EXTENSIONS)
        except StorageError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(EXIT_USAGE)
        except Exception as exc:  # botocore's connection errors are not OSErrors
            click.echo(f"error: cannot list {url} ({type(exc).__name__}): check the endpoint "
                       "(AWS_ENDPOINT_URL or --storage-options) and the credentials", err=True)
            sys.exit(EXIT_USAGE)
        if not videos:
            click.echo(f"error: no videos under {url} (objects named *.mp4, *.mkv, ...): check "
                       "the prefix", err=True)
            sys.exit(EXIT_USAGE)
        found += videos
    return found


def _run(out: OutStore, recipe: Recipe, workers: int | None, threads: int | None, chunk_frames: int,
         force: bool, log_level: str, inputs: list[Path], executor: ExecutorSpec) -> RunSummary:
    from .progress import Progress

    with Progress(log_level) as progress:
        try:
            summary = Run(out, recipe, workers, force, progress.update, threads, chunk_frames,
                          executor).execute(inputs)
        except (RunLockedError, ExecutorError) as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(EXIT_USAGE)
        except (RecipeError, OverridesError) as exc:
            raise click.UsageError(str(exc)) from exc
        except KeyboardInterrupt as exc:
            signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
            click.echo(f"interrupted: what finished is kept in {out}; run the same command "
                       "again to resume", err=True)
            sys.exit(128 + signum)
        except OSError as exc:  # the run's own writes (a manifest, a cache entry), retried
            click.echo(f"error: the run stopped: {exc}; what finished is kept in {out}: fix "
                       "the output (space, the store's endpoint), then run the same command "
                       "again to resume", err=True)
            sys.exit(EXIT_FAILED)
    return summary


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
@_storage_options
def inspect(out: str, video: str | None, reason: str | None, what_if: tuple[str, ...],
            as_json: bool, storage_options: str | None) -> None:
    """Summarise a dataset: videos by status and format, reason counts, one line per video."""
    from .inspect import (
        find_video,
        reason_rows,
        render_reason,
        render_text,
        render_video,
        summarise,
    )

    store = _out_store(out, options=storage_options)
    tables = _tables(store)
    if what_if:
        from .tables.whatif import WhatIfError, parse, render
        from .tables.whatif import what_if as answer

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
    _tables_behind(tables, {v["id"] for v in summary["per_video"]})
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(render_text(summary))


@main.command(epilog=examples(
    "wsvdcurate review dataset/           # then open dataset/review/index.html",
    "wsvdcurate review dataset/ --serve   # http://127.0.0.1:8765, with verdict buttons",
))
@click.argument("out")
@click.option("--serve", is_flag=True, help="serve the page on 127.0.0.1, with buttons that "
              "give verdicts by hand (written to OUT/overrides.json)")
@click.option("--port", type=click.IntRange(min=0, max=65535), default=8765, show_default=True,
              help="with --serve (0: any free port)")
@click.option("--page-dir", type=click.Path(path_type=Path), default=Path("review"),
              show_default=True, help="for an OUT on a store: the local folder the page and its "
              "pictures are copied to, to open from disk")
@_storage_options
def review(out: str, serve: bool, port: int, page_dir: Path, storage_options: str | None
           ) -> None:
    """Write OUT/review/index.html: every video and shot with its pictures, metrics against
    their thresholds and reasons (pictures a run did not make are made first). For an OUT on a
    store, the page and its pictures are copied to --page-dir too."""
    from .review.build import build_review
    from .review.page import copy_page
    from .review.server import serve as serve_page

    store = _out_store(out, options=storage_options)
    _tables(store)  # exits saying how to build them where they are missing
    page, stats = build_review(store)
    if is_url(out):
        page = copy_page(store, page_dir)
    click.echo(f"{page}: {stats.shots} shots; pictures made now: "
               f"{stats.pictures_from_frames} from kept frames, {stats.pictures_decoded} "
               f"decoded again, {stats.strips} strips" + (
                   f"; {stats.pictures_missing} without (video not readable)"
                   if stats.pictures_missing else ""))
    if not serve:
        return
    try:
        serve_page(store, _tables(store), port,
                   lambda url: click.echo(f"serving {url} (Ctrl-C to stop)"))
    except OSError as exc:
        raise click.UsageError(f"cannot serve on 127.0.0.1:{port}: {exc}; "
                               "try another --port") from exc
    except KeyboardInterrupt:
        click.echo("stopped")


VERDICT_FLAGS = {"accept": "accept the shot (over the shot-level checks that rejected it)",
                 "reject": "reject the shot, or with no --shot the whole video",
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
    "wsvdcurate run videos/ --out dataset/   # the same run again: applies them",
))
@click.argument("out")
@click.argument("video", metavar="VIDEO")
@click.option("--shot", type=click.IntRange(min=0), default=None, help="the shot's index")
@_verdict_options
@click.option("--note", default="", help="why (kept in the manifest's reason message)")
@_storage_options
def override(out: str, video: str, shot: int | None, verdict: str | None, note: str,
             storage_options: str | None) -> None:
    """Give a verdict by hand to a VIDEO (id prefix or file name) or one of its shots; it is
    written to OUT/overrides.json, and the next run into OUT honours it."""
    from .inspect import find_video
    from .overrides import set_override

    if verdict is None:
        raise click.UsageError(f"give one of {', '.join('--' + f for f in VERDICT_FLAGS)}")
    store = _out_store(out, options=storage_options)
    try:
        m = store.read_manifest(find_video(_tables(store), video))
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
@_storage_options
def frames(out: str, absolute: bool, storage_options: str | None) -> None:
    """Every kept frame as a JSON line: its video, shot, frame number and time, the left view and
    disparity EXR (the list a training loader reads)."""
    from .inspect import frame_lines

    store = _out_store(out, options=storage_options)
    root = store.resolved().url() if absolute else None
    try:
        for lines in frame_lines(_tables(store), root):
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
@_storage_options
def tables(out: str, storage_options: str | None) -> None:
    """Rebuild OUT/tables (videos, shots, reasons, frames, recipes) from OUT's manifests alone:
    for an OUT copied from elsewhere, made by an older version, or whose tables were deleted.
    A run keeps them up to date itself."""
    from .tables import rebuild

    store = _out_store(out, options=storage_options)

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
@_storage_options
def export(out: str, directory: Path, shard_size: int | None, split: str | None,
           storage_options: str | None) -> None:
    """Write OUT's training pairs (each kept frame with the next kept frame of its shot, less
    manual rejects in OUT/overrides.json) as WebDataset tar shards."""
    from .train.shards import DEFAULT_SHARD_SIZE, write_shards

    store = _out_store(out, options=storage_options)
    shards, samples = write_shards(store, directory, shard_size or DEFAULT_SHARD_SIZE, split)
    if not shards:
        click.echo(f"no training pairs in {out}: no accepted shot has two kept frames", err=True)
        return
    pattern = directory / f"wsvd-{{000000..{len(shards) - 1:06d}}}.tar"
    click.echo(f"wrote {samples} samples in {len(shards)} shards: {pattern}")


@main.group(epilog=examples("wsvdcurate recipe show --recipe my.toml"))
def recipe() -> None:
    """Recipes: the settings of every stage."""


@recipe.command("show", epilog=examples(
    "wsvdcurate recipe show                                   # the defaults",
    "wsvdcurate recipe show --recipe stages/wsvd.toml --recipe my.toml",
))
@click.option("--recipe", "recipes", multiple=True, type=click.Path(path_type=Path),
              help="TOML recipe overriding the defaults (repeatable; later wins)")
def recipe_show(recipes: tuple[Path, ...]) -> None:
    """Print the effective recipe (defaults overridden by --recipe files) and its hash."""
    try:
        effective = load_recipe(*recipes)
    except RecipeError as exc:
        raise click.UsageError(str(exc)) from exc
    click.echo(f"# recipe hash: {effective.digest()}")
    click.echo(recipe_to_toml(effective), nl=False)


@main.command(epilog=examples(
    "wsvdcurate sample videos/sample.mp4 && wsvdcurate run videos/ --out dataset/"))
@click.argument("path", type=click.Path(path_type=Path))
def sample(path: Path) -> None:
    """Write the embedded sample clip (half-SBS, made from the Middlebury pair) to PATH."""
    from .sample import make_sample

    make_sample(path)
    click.echo(f"wrote {path}")


@main.command(epilog=examples(
    "wsvdcurate schema manifests/schema/manifest.schema.json   # what `make schema` runs"))
@click.argument("path", type=click.Path(path_type=Path),
                default=Path("manifests/schema/manifest.schema.json"))
def schema(path: Path) -> None:
    """Write the manifest JSON Schema (generated from the models)."""
    write_schema(path)
    click.echo(f"wrote {path}")



if __name__ == "__main__":
    main()
