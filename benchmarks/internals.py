"""Everything the bench takes from inside the package's work units, in one place.

The bench profiles and calls work-unit internals that the public API does not offer (a chunk
run in line, the analysis pass alone, the sizes a unit works at). When those modules move, this
file is the one to change: the sections import from here, and `STEPS` names the profiled
functions by the objects themselves, so a moved function is an ImportError here rather than a
step that silently reads 0 ms.
"""

from __future__ import annotations

from collections.abc import Callable

from wsvdcurate.flow import misalignment, sgbm, sgbm_edges, sgbm_fill, sgbm_planes, sgbm_support
from wsvdcurate.out import LocalStore
from wsvdcurate.stages.rectify import Correction
from wsvdcurate.stages.stereo_checks import lr_consistent
from wsvdcurate.units.analysis import ANALYSIS_SCALER, analyse_video
from wsvdcurate.units.check import read_frames, start_shot
from wsvdcurate.units.chunk import _TemporalFlow, process_chunk
from wsvdcurate.units.geometry import decode_size, views, working_sizes
from wsvdcurate.units.tasks import CHUNK_FRAMES, ChunkTask, shot_tasks
from wsvdcurate.units.worker import set_worker_threads
from wsvdcurate.video import iter_frames, to_rgb

__all__ = [
    "ANALYSIS_SCALER",
    "CHUNK_FRAMES",
    "NESTED",
    "STEPS",
    "ChunkTask",
    "analyse_video",
    "decode_size",
    "process_chunk",
    "read_frames",
    "set_worker_threads",
    "shot_tasks",
    "start_shot",
    "views",
    "working_sizes",
]

# The steps of a kept frame in the profile of a chunk: each row is the cumulative time of the
# functions it names.
STEPS: tuple[tuple[str, tuple[Callable[..., object], ...]], ...] = (
    ("decode (FFmpeg, 1 thread)", (iter_frames,)),
    ("scale to the working size (swscale)", (to_rgb,)),
    ("SGBM matching, both directions", (sgbm.SgbmStereo._match,)),
    ("cross-check + match support", (sgbm_support.cross_checked, sgbm_support.match_support)),
    ("membrane fill (with the solve)", (sgbm_fill.fill_weak,)),
    ("  of it: plane fit", (sgbm_planes.fit_flat_surfaces,)),
    ("  of it: the sparse solve", (sgbm_fill._solve_membrane,)),
    ("vertical search + misalignment fit",
     (misalignment.vertical_offset, misalignment.fit_misalignment)),
    ("vertical from the misalignment field", (sgbm.SgbmStereo.vertical,)),
    ("depth-edge reselection", (sgbm_edges.reselect_at_edges,)),
    ("left-right check", (lr_consistent,)),
    ("right view correction (a corrected shot's)", (Correction.apply,)),
    ("temporal flow (static check)", (_TemporalFlow.__call__, _TemporalFlow.prepare)),
    ("EXR write", (LocalStore.put_exr,)),
    ("image write", (LocalStore.put_image,)),
)
NESTED = "  of it:"  # rows inside the row above: not added to the total
