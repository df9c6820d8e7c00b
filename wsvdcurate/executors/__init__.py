"""Executors: what runs the work units of a run, behind one small interface (`base.Executor`).

`local` is the crash-proof process pool on this machine (the default); `ray` runs the same units
as Ray tasks, on a cluster or on a local Ray instance. The run, its cache and its manifests are
the same whichever runs the units.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from ..out import OutStore
from .base import Executor, ExecutorError, Unit

__all__ = ["EXECUTORS", "Executor", "ExecutorError", "ExecutorSpec", "Unit", "open_executor"]

EXECUTORS = ("local", "ray")
GPUS_PER_UNIT = 1.0  # what a unit whose flow runs on a GPU asks Ray for


@dataclass(frozen=True)
class ExecutorSpec:
    """Which executor runs the units: `local`, or `ray` (at `address`; without one, a local Ray
    instance started for the run)."""

    kind: str = "local"
    address: str | None = None


def open_executor(spec: ExecutorSpec, workers: int | None, threads: int | None, out: OutStore,
                  gpu: bool = False) -> Executor:
    """The executor for spec. `workers`: units at once (default: one per core, the cluster's on
    Ray); `threads`: each unit's (default: cores / workers here, one on Ray); `gpu`: the units
    run their flow on a GPU (Ray then gives each one)."""
    if spec.kind == "ray":
        from .ray import RayExecutor

        return RayExecutor(workers, threads, out, spec.address, GPUS_PER_UNIT if gpu else 0.0)
    if spec.kind != "local":
        raise ExecutorError(f"unknown executor {spec.kind!r}: use one of {list(EXECUTORS)}")
    from .local import LocalPool

    return LocalPool(workers or os.cpu_count() or 1, threads)
