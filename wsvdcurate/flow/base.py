"""What every flow backend is and gives: the protocol, the stereo match of a view pair and the
pixel grid the backends sample with. The backends (`sgbm.py`, `dis.py`, `onnx.py`) import it;
the package's face (`__init__.py`) names them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol

import numpy as np


class FlowBackend(Protocol):
    BACKEND_NAME: str

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray: ...

    def flow_many(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]: ...

    def provenance(self) -> dict[str, Any]: ...


def stereo_flows(
    backend: FlowBackend, left: np.ndarray, right: np.ndarray,
    rig: tuple[float, ...] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[float, ...] | None]:
    """The left-to-right and right-to-left flows of a view pair, and the rig's vertical
    misalignment where the backend models one (else None). A stereo matcher that uses each
    direction to vet the other (`stereo_flows_on_rig` on the backend) computes them together,
    on `rig` where given (another frame's, of the same shot); one that computes both directions
    itself (`stereo_flows`: an ONNX model, a stereo network on the pair and its mirror) does so
    with its own vertical component; any other backend runs both flows as one batch."""
    on_rig = getattr(backend, "stereo_flows_on_rig", None)
    if on_rig is not None:
        return on_rig(left, right, rig)
    together = getattr(backend, "stereo_flows", None)
    if together is not None:
        flow_lr, flow_rl = together(left, right)
        return flow_lr, flow_rl, None
    flow_lr, flow_rl = backend.flow_many([(left, right), (right, left)])
    return flow_lr, flow_rl, None


@dataclass(frozen=True)
class StereoMatch:
    """A view pair's two flows (left to right, right to left), the rig's misalignment where the
    backend models one, and where the backend says so, which of the left view's pixels rest on
    a match of their own (`matched`: cross-checked, with texture under it) and which it filled
    where the other view confirmed no match (`unsure`); None where it does not say."""

    flow_lr: np.ndarray
    flow_rl: np.ndarray
    rig: tuple[float, ...] | None = None
    matched: np.ndarray | None = None
    unsure: np.ndarray | None = None


def stereo_match(
    backend: FlowBackend, left: np.ndarray, right: np.ndarray,
    rig: tuple[float, ...] | None = None,
) -> StereoMatch:
    """`stereo_flows`, with the masks of what rests on a match where the backend gives them
    (its `stereo_match`: sgbm)."""
    own = getattr(backend, "stereo_match", None)
    if own is not None:
        return own(left, right, rig)
    return StereoMatch(*stereo_flows(backend, left, right, rig))


@lru_cache(maxsize=4)
def pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """x and y of every pixel (float32, read-only): where a flow's (u, v) is added to sample."""
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    xs.flags.writeable = ys.flags.writeable = False
    return xs, ys
