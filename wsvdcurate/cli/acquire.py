"""The commands that make a dataset: `fetch` (videos from the web) and `run` (the pipeline)."""

from __future__ import annotations

import dataclasses
import signal
import sys
from collections import Counter
from pathlib import Path

import click

from ..executors import EXECUTORS, ExecutorError, ExecutorSpec
from ..fetch import (
    RECORDS_FILE,
    RETRYABLE,
    STATUS_MEANING,
    FetchOptions,
    FetchSummary,
    SourceError,
    SourceRecord,
    expand,
    is_web_source,
)
from ..fetch import fetch as fetch_sources
from ..ingest import discover
from ..out import MANIFESTS, VIDEOS, OutStore
from ..overrides import OverridesError
from ..recipe import Recipe, RecipeError, load_recipe
from ..remote import StorageError, find_videos, is_url, parse_options
from ..run import EXIT_FAILED, EXIT_OK, EXIT_USAGE, Run, RunLockedError, RunSummary
from ..units.tasks import CHUNK_FRAMES
from ..video import VIDEO_EXTENSIONS
from .group import (
    OUT_HELP,
    examples,
    log_to_stderr,
    main,
    out_store,
    with_storage_options,
)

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
        recipe = load_recipe(*recipes)
    except RecipeError as exc:
        raise click.UsageError(str(exc)) from exc
    stereo_format = recipe.stereo_format
    options = FetchOptions(
        max_height=max_height, retries=retries, timeout_s=timeout_s,
        rate_bytes_s=rate_bytes / jobs if rate_bytes else None, max_per_source=max_per_source,
        screen=screen, screen_seconds=screen_seconds, stereo_format=stereo_format,
        origin=recipe.origin if recipe.origin.enabled else None, cookies=cookies,
        cookies_from_browser=_browser_cookies(cookies_from_browser),
        sleep_s=sleep_s, max_per_hour=max_per_hour)
    log_to_stderr(log_level)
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


def _fetch(sources: list[str], folder: Path, options: FetchOptions, jobs: int,
           retry_unavailable: bool) -> FetchSummary:
    """Fetch with a line per source as it ends and a summary; exits 2 or 130/143 itself."""
    try:
        wanted = expand(sources)
    except SourceError as exc:
        raise click.UsageError(str(exc)) from exc

    from ..fetch.progress import FetchProgress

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
@with_storage_options
def run(paths: tuple[str, ...], out: str, recipes: tuple[Path, ...], workers: int | None,
        threads: int | None, executor: str, ray_address: str | None, chunk_frames: int,
        force: bool, log_level: str, storage_options: str | None) -> None:
    """Process videos (files or folders, searched recursively) into OUT. Source lists, URLs,
    video ids and searches (as `wsvdcurate fetch` takes them) are fetched into OUT/videos
    first."""
    if ray_address is not None and executor != "ray":
        raise click.UsageError("--ray-address is for --executor ray")
    store = out_store(out, for_run=True, options=storage_options)
    try:
        recipe = load_recipe(*recipes)
    except RecipeError as exc:
        raise click.UsageError(str(exc)) from exc
    stored = [p for p in paths if is_url(p)]
    web = [p for p in paths if p not in stored and is_web_source(p)]
    local = [Path(p) for p in paths if p not in web and p not in stored]
    for path in (p for p in local if not p.exists()):
        click.echo(f"warning: {path} does not exist (skipped)", err=True)
    fetched = None
    if web:
        if is_url(out):
            raise click.UsageError(f"web sources are fetched into OUT/videos, which needs a "
                                   f"local --out: `wsvdcurate fetch {' '.join(web)} --to DIR` "
                                   "first, then run DIR")
        log_to_stderr(log_level)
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
    from ..progress import Progress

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


