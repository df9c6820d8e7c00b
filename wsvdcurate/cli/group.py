"""The `wsvdcurate` command group and what its commands share: OUT's store and tables, the
--storage-options flag, the examples epilogs and the log handler.

The group imports a command's module when that command is asked for (`COMMANDS`): `wsvdcurate
inspect` loads the readers of an OUT, not the pipeline, its executors and the fetcher (0.6 s of
every command's start otherwise)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

import click

from ..exit_codes import EXIT_USAGE
from ..out import OutError, OutStore, open_existing, open_for_run
from ..remote import StorageError, parse_options

if TYPE_CHECKING:
    from ..tables import Tables


def out_store(out: str, for_run: bool = False, options: str | None = None) -> OutStore:
    """OUT's store (a folder, or a URL on object storage with `--storage-options`), or exit 2
    with one line that says what was given and what to pass."""
    try:
        parsed = parse_options(options)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        return open_for_run(out, parsed) if for_run else open_existing(out, parsed)
    except (OutError, StorageError) as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)


def open_tables(store: OutStore) -> Tables:
    """OUT's tables, or exit 2 saying how to build them."""
    from ..tables import Tables, TablesMissing

    try:
        return Tables(store)
    except TablesMissing as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USAGE)


def tables_behind(tables: Tables, tabled: set[str]) -> None:
    """A line on stderr where OUT holds manifests its tables do not (yet)."""
    missing = tables.missing_manifests(tabled)
    if missing:
        click.echo(f"note: {missing} manifests in {tables.store} are not in its tables (a run "
                   f"still going, or written by an older version): `wsvdcurate tables "
                   f"{tables.store}` brings them in", err=True)


OUT_HELP = "output folder, or a URL on object storage (s3://bucket/prefix, gs://..., memory://)"


def with_storage_options(command: Callable[..., None]) -> Callable[..., None]:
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
    "wsvdcurate report dataset/               # dataset/report/index.html: the whole, in figures",
) + "\nEach command's --help has its own. Docs: README.md and docs/ beside the package's source."


# Each command's module in this package, imported when the command is asked for.
COMMANDS = {
    "fetch": "acquire", "run": "acquire",
    "inspect": "read", "review": "read", "override": "read", "frames": "read",
    "tables": "read", "export": "read", "report": "report",
    "recipe": "tools", "sample": "tools", "schema": "tools",
}


class LazyGroup(click.Group):
    """A group whose commands are added by their modules (`COMMANDS`) as they are imported,
    which `get_command` does for the one asked for (`--help` lists them all, so imports all)."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(COMMANDS))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in COMMANDS and name not in self.commands:
            importlib.import_module(f"{__package__}.{COMMANDS[name]}")
        return super().get_command(ctx, name)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]},
             epilog=MAIN_EPILOG)
@click.version_option(package_name="wsvdcurate")
def main() -> None:
    """Curate a depth-supervision dataset from stereo 3D videos (the WSVD pipeline)."""


def log_to_stderr(level: str) -> None:
    import logging

    logger = logging.getLogger("wsvdcurate")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
        logger.addHandler(handler)
    logger.setLevel(level.upper())


