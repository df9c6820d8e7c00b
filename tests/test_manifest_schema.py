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


def test_every_error_and_reason_code_is_documented():
    """The codes a user meets in a manifest are all in manifests/README.md."""
    import re
    import typing

    from wsvdcurate.manifest import ReasonCode

    readme = (ROOT / "manifests" / "README.md").read_text()
    source = "\n".join(p.read_text() for p in (ROOT / "wsvdcurate").rglob("*.py"))
    errors = set(re.findall(r'VideoError\(\s*"([a-z_]+)"', source))
    assert {"empty_file", "not_a_video", "decode_error", "worker_crashed"} <= errors
    for code in errors | set(typing.get_args(ReasonCode)):
        assert f"| `{code}` |" in readme, f"{code} is not documented in manifests/README.md"
