from __future__ import annotations

import json
from pathlib import Path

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


def test_the_contract_imports_nothing_of_the_store():
    """The manifest models are the contract: the store writes manifests, not the other way
    round, so `manifest.py` imports nothing of OUT's storage, not even inside a function (it
    did, to write the schema file), and reading one loads no other module of the package."""
    import ast
    import subprocess
    import sys

    import wsvdcurate.manifest

    tree = ast.parse(Path(wsvdcurate.manifest.__file__).read_text())
    imported = {node.module for node in ast.walk(tree)
                if isinstance(node, ast.ImportFrom) and node.level > 0}
    assert not {m for m in imported if m == "out" or m.startswith(("out.", "remote"))}, imported
    probe = ("import sys\nimport wsvdcurate.manifest\n"
             "print(sorted(m for m in sys.modules if m.startswith('wsvdcurate.')))\n")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True).stdout.strip()
    assert loaded == "['wsvdcurate.manifest']", loaded
