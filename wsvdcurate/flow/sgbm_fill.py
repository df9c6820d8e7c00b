"""The membrane fill of a disparity's weakly supported pixels, and the sparse solve behind it.

`fill_weak` takes one direction's raw SGBM disparity, its support (`sgbm_support.match_support`),
the grey view and the other one, and returns the disparity (float32) with its weakly supported
pixels replaced by an edge-aware membrane through the supported ones; large textureless
surfaces whose outline agrees on a plane take that plane instead (`sgbm_planes`). The membrane
is a sparse SPD system, solved by a sparse LDL' factorisation (qdldl) that each thread keeps
for each grid size (`_solve_membrane`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import qdldl
import scipy.sparse

from .sgbm_planes import fit_flat_surfaces
from .sgbm_support import nan_to

_EDGE_CONTRAST = 8.0  # grey levels: neighbours this different are 1/e coupled in the fill
_EDGE_LEAK = 1e-3     # the coupling left across the strongest edge, so no region floats free


def fill_weak(disparity: np.ndarray, support: np.ndarray, gray: np.ndarray, other: np.ndarray,
              smoothness: float, fill_scale: float, plane_min_area: float,
              unsure: np.ndarray | None = None) -> np.ndarray:
    """The disparity with its weakly supported pixels replaced by an edge-aware membrane through
    the supported ones: at `fill_scale` of the size, x minimises
    sum support (x - d)^2 + smoothness sum coupling (x_i - x_j)^2 over 4-neighbours, coupled
    strongly within a surface and weakly across an image edge.

    On a textureless surface (a painted wall, the side of a box) SGBM's paths carry disparity in
    streaks that the left-right check cannot tell from the truth: both directions streak alike.
    The membrane replaces them with what the surface's supported outline implies, and a slanted
    plane between two outlines comes out as that plane. Where a surface's outline is only partly
    in view, the membrane flattens towards the open side; textureless surfaces of at least
    `plane_min_area` of the image take the plane their outline's matches agree on instead, where
    it lines them up with `other`, the other view (`fit_flat_surfaces`); where given, `unsure`
    (bool, in place) marks those that keep a fill that does not line them up either. Fully
    supported pixels keep their match; the others blend it with the fill by their support.
    """
    h, w = disparity.shape
    coarse = (max(4, round(w * fill_scale)), max(4, round(h * fill_scale)))
    weight = (support * np.isfinite(disparity)).astype(np.float32, copy=False)  # support >= 0
    known = nan_to(disparity, 0.0)
    supported = weight * known  # the data term, at full size: resized here, blended at the end
    total = cv2.resize(supported, coarse, interpolation=cv2.INTER_AREA)
    count = cv2.resize(weight, coarse, interpolation=cv2.INTER_AREA)
    guide = cv2.resize(gray, coarse, interpolation=cv2.INTER_AREA).astype(np.float64)
    membrane = _solve_membrane(total.astype(np.float64), count.astype(np.float64), guide,
                               smoothness)
    membrane = membrane.astype(np.float32)
    if coarse != (w, h):
        membrane = cv2.resize(membrane, (w, h), interpolation=cv2.INTER_LINEAR)
    if plane_min_area > 0:
        fit_flat_surfaces(membrane, known, weight, gray, other, plane_min_area, unsure)
    rest = 1 - weight  # float32 in place, as weight * known + (1 - weight) * membrane
    rest *= membrane
    supported += rest
    return supported


def _solve_membrane(weighted: np.ndarray, weight: np.ndarray, guide: np.ndarray,
                    smoothness: float) -> np.ndarray:
    """x of (W + smoothness L) x = weighted, W = diag(weight) and L the coupled grid's
    Laplacian: a sparse SPD system, solved by a sparse LDL' factorisation (qdldl) in a
    fill-reducing order (AMD). The grid's pattern is the same for every system of its size, so
    each thread orders it once and then only refactors the values.

    On the 100 x 56 grid of a 400 x 225 match this takes 6-7 ms a system where LAPACK's banded
    Cholesky (unknowns ordered by column, bandwidth the grid's height) took 12-16 ms: the band
    fills in whole, the AMD order's factor keeps to a fraction of it. Both solve the same system
    (their solutions differ by about 1e-12 px; a chunk's EXRs came out the same to the bit)."""
    h, w = weight.shape
    # coupling to the neighbour above / to the left, 0 at the grid's border (unknowns ordered by
    # column: index j = column * h + row)
    up = np.zeros((w, h))
    up[:, 1:] = _coupling(np.diff(guide, axis=0)).T
    left = np.zeros((w, h))
    left[1:, :] = _coupling(np.diff(guide, axis=1)).T
    up, left = smoothness * up.ravel(), smoothness * left.ravel()
    degree = up + left
    degree[:-1] += up[1:]
    degree[:-h] += left[h:]
    grid = _membrane_grid(h, w)
    values = grid.matrix.data  # refilled in place: the pattern stays
    values[grid.left] = -left[h:]
    values[grid.up] = -up[grid.below]
    values[grid.diagonal] = weight.T.ravel() + degree + 1e-9  # no support at all: solvable
    if grid.solver is None:
        grid.solver = qdldl.Solver(grid.matrix, upper=True)
    else:
        grid.solver.update(grid.matrix, upper=True)
    x = grid.solver.solve(weighted.T.ravel())
    return x.reshape(w, h).T


@dataclass
class _MembraneGrid:
    """The upper triangle of an h x w grid's 5-point system as a CSC matrix whose values are
    refilled for each system (at `left`, `up` and `diagonal` of its data: each column holds the
    coupling to the left, the one above, then the diagonal; `below`: the unknowns that have one
    above), and the factorisation of the last one (its fill-reducing order is the pattern's,
    kept for the next)."""

    matrix: scipy.sparse.csc_matrix
    left: np.ndarray
    up: np.ndarray
    below: np.ndarray
    diagonal: np.ndarray
    solver: Any = None


_GRIDS = threading.local()  # a factorisation is state: one per thread and grid size


def _membrane_grid(h: int, w: int) -> _MembraneGrid:
    grids = _GRIDS.__dict__.setdefault("by_size", {})
    if (h, w) not in grids:
        if len(grids) >= 4:
            grids.clear()
        n = h * w
        j = np.arange(n)
        # Column j of the upper triangle holds row j - h (the unknown to the left, j >= h), row
        # j - 1 (the one above, unless j starts a grid column: the pattern is the grid's alone,
        # which is what the fill-reducing order needs to see) and row j.
        has_left, has_up = j >= h, j % h > 0
        count = 1 + has_up + has_left
        indptr = np.concatenate([[0], np.cumsum(count)])
        diagonal = indptr[1:] - 1
        up = diagonal[has_up] - 1
        left = indptr[:-1][has_left]
        rows = np.empty(indptr[-1], np.int32)
        rows[diagonal], rows[up], rows[left] = j, j[has_up] - 1, j[has_left] - h
        matrix = scipy.sparse.csc_matrix((np.zeros(indptr[-1]), rows, indptr), shape=(n, n))
        grids[(h, w)] = _MembraneGrid(matrix, left, up, j[has_up], diagonal)
    return grids[(h, w)]


def _coupling(step: np.ndarray) -> np.ndarray:
    return np.exp(-(step / _EDGE_CONTRAST) ** 2) + _EDGE_LEAK
