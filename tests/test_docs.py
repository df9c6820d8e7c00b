"""The README and docs/ hold what they promise: a short README with the two commands, links that
lead somewhere, generated references that match the code, and an example in every `--help`."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import click
import pytest
from conftest import run_cli

from wsvdcurate.cli import main
from wsvdcurate.reference import reference_markdown

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _tracked(suffixes: tuple[str, ...]) -> list[Path]:
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                            cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / name for name in listed.split() if name.endswith(suffixes)]


def test_the_readme_is_short_and_names_the_two_commands():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "make dataset" in readme and "make test" in readme
    assert "](docs/figures/sample-shot.png)" in readme


def test_every_relative_link_in_the_readme_and_docs_leads_to_a_file():
    pages = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if re.match(r"[a-z]+:", target):
                continue
            path = (page.parent / target).resolve()
            assert path.exists(), f"{page.name}: {target}"


def test_no_design_note_outside_the_project_is_referred_to():
    for path in _tracked((".md", ".py", ".toml", "Makefile", "run")):
        if path.is_file() and path.name != "test_docs.py":
            assert "DESIGN.md" not in path.read_text(errors="replace"), path


def test_the_settings_reference_is_what_the_code_says():
    """docs/recipe-settings.md is `make docs`'s output for this code: rerun it after changing a
    setting or a backend's options."""
    assert (DOCS / "recipe-settings.md").read_text() == reference_markdown()
    text = reference_markdown()
    assert "| `[stereo_checks]` | `min_lr_fraction` | `0.7` | paper: 70 % |" in text
    assert "| `max_disparity` | `0.16` |" in text


def _commands(group: click.Group, prefix: tuple[str, ...] = ()):
    ctx = click.Context(group)
    for name in group.list_commands(ctx):
        command = group.get_command(ctx, name)
        yield (*prefix, name)
        if isinstance(command, click.Group):
            yield from _commands(command, (*prefix, name))


@pytest.mark.parametrize("command", [(), *_commands(main)], ids=lambda c: " ".join(c) or "main")
def test_every_help_gives_an_example(command):
    code, output = run_cli(*command, "--help")
    assert code == 0, output
    examples = output.split("Examples:", 1)[1].splitlines()[1]
    assert examples.strip().startswith("wsvdcurate " + " ".join(command)), output


def test_the_bench_writes_what_it_prints_to_its_figures_file(tmp_path, monkeypatch, capsys):
    """`make bench --figures FILE`: FILE holds the bench's printed tables, as a page includes
    them (the bench itself is stood in for: it takes minutes)."""
    monkeypatch.syspath_prepend(str(ROOT))  # benchmarks/ is the checkout's, not installed
    from benchmarks import run as bench

    monkeypatch.setattr(bench, "main", lambda argv=None: print("table\n1  2"))
    figures = tmp_path / "bench-figures.md"
    bench.main_keeping_figures(["--quick", "--figures", str(figures)])
    assert "table\n1  2" in capsys.readouterr().out
    text = figures.read_text()
    assert text.startswith("<!-- Written by `make bench`")
    assert "Load average (1 min)" in text and "```\ntable\n1  2\n```\n" in text


def test_a_command_loads_its_own_module_and_every_command_is_listed():
    """`wsvdcurate inspect` starts without the pipeline, the executors and the fetcher (the
    group imports a command's module when it is asked for), and the group's map of commands to
    modules names each command the modules add, no more."""
    import importlib
    import subprocess
    import sys

    from wsvdcurate.cli.group import COMMANDS

    probe = ("import sys\nfrom click.testing import CliRunner\nfrom wsvdcurate.cli import main\n"
             "result = CliRunner().invoke(main, ['inspect', '--help'])\n"
             "assert result.exit_code == 0, result.output\n"
             "print(sorted(m for m in sys.modules if m.startswith(('wsvdcurate.run.', "
             "'wsvdcurate.fetch', 'wsvdcurate.executors', 'wsvdcurate.units', 'scipy'))))\n")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True).stdout.strip()
    assert loaded == "[]", loaded
    for module in set(COMMANDS.values()):
        importlib.import_module(f"wsvdcurate.cli.{module}")
    assert set(main.commands) == set(COMMANDS)
