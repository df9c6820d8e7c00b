"""The command line: fetch, run, inspect, review, override, frames, tables, export, recipe show,
sample, schema. `main` is the group (`group.py`); each module below adds its commands to it."""

from . import acquire, read, tools  # noqa: F401  (each adds its commands to main)
from .group import main

__all__ = ["main"]
