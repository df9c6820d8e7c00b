"""The command line: fetch, run, inspect, review, override, frames, tables, export, recipe show,
sample, schema. `main` is the group (`group.py`); the modules `acquire`, `read` and `tools` add
their commands to it, each imported when one of its commands is asked for."""

from .group import main

__all__ = ["main"]
