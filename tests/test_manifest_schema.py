from __future__ import annotations

import json

from conftest import ROOT, SCHEMA

from wsvdcurate.manifest import manifest_schema
from wsvdcurate.recipe import Recipe, load_recipe


def test_committed_schema_is_up_to_date():
    assert manifest_schema() == SCHEMA, (
        "manifests/schema/manifest.schema.json is stale: run `make schema` and commit it"
    )
    assert json.dumps(SCHEMA)


def test_paper_recipe_file_equals_the_defaults():
    assert load_recipe(ROOT / "stages" / "wsvd.toml") == Recipe()
