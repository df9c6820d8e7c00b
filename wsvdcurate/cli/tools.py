"""The commands around a run: `recipe show`, `sample` (the embedded clip) and `schema`."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..manifest import manifest_schema
from ..recipe import RecipeError, load_recipe, recipe_to_toml
from .group import (
    examples,
    main,
)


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
    from ..sample import make_sample

    make_sample(path)
    click.echo(f"wrote {path}")


@main.command(epilog=examples(
    "wsvdcurate schema manifests/schema/manifest.schema.json   # what `make schema` runs"))
@click.argument("path", type=click.Path(path_type=Path),
                default=Path("manifests/schema/manifest.schema.json"))
def schema(path: Path) -> None:
    """Write the manifest JSON Schema (generated from the models)."""
    from ..out import atomic_write_text

    atomic_write_text(path, json.dumps(manifest_schema(), indent=2) + "\n")
    click.echo(f"wrote {path}")


