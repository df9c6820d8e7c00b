"""The run: `schedule.Run` schedules the units (`..units`) through an executor, asks the cache
(`cache`, with the keys of `keys`) first, and writes each video's manifest (`assemble`,
`record`) once all its shots are in; `jobs` is the ingest and what the run knows of each video.
"""

from ..exit_codes import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from ..out import RunLockedError
from .jobs import RunSummary
from .schedule import Run

__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_USAGE", "Run", "RunLockedError", "RunSummary"]
