"""Where the samples lie: the grid, its planning, padding and offset, and the tie rule.

The grid covers the scene's bounds plus PAD_CELLS cells on every side, so the
outermost samples are outside the surface and the mesh closes.  It is shifted by
a fraction of a cell (GRID_OFFSET) so that samples do not fall on the planes that
fractals are built on (thirds for Menger, halves for Sierpinski); samples that
still land within TIE_FRACTION of a cell of the surface take the sign of the
SDF a hair away (TIE_SHIFT: the tie rule in kernels/sample.cl).  Together they
keep vertices off grid nodes, so marching cubes makes no zero-area triangles and
no accidental pinches, and interior zeros of a distance bound stay inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import NothingToMesh, UsageError

PAD_CELLS = 2
GRID_OFFSET = 0.0517  # of a cell; irrational-looking on purpose, not 1/3^k or 1/2^k
TIE_FRACTION = 1e-3  # of a cell
# The tie rule's direction, in voxels: a hundredth of a voxel, generic enough
# not to lie in the planes fractals are built on (axes, thirds, x+y=0, ...).
TIE_SHIFT = (0.00577, 0.00618, 0.00532)
MIN_RESOLUTION = 8


@dataclass(frozen=True)
class Grid:
    """Sample positions origin + h * (i, j, k) for i < shape[0], ..."""

    origin: np.ndarray  # (3,) float64
    h: float
    shape: tuple[int, int, int]

    @property
    def samples(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def position(self, index) -> np.ndarray:
        return self.origin + self.h * np.asarray(index, dtype=float)


def check_resolution(resolution: int, name: str = "resolution") -> int:
    """`resolution`, or a UsageError naming `name` when it is under MIN_RESOLUTION."""
    if resolution < MIN_RESOLUTION:
        raise UsageError(f"{name} must be >= {MIN_RESOLUTION}, got {resolution}")
    return resolution


def plan_grid(lo, hi, resolution: int, offset: float = GRID_OFFSET) -> Grid:
    """A grid with `resolution` cells along the longest edge of the padded bounds."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise UsageError("the scene is unbounded (a plane, or a difference from one); intersect it "
                         "with a box or give [mesh] bounds = [[x0, y0, z0], [x1, y1, z1]]")
    if np.any(hi <= lo):
        raise NothingToMesh("the scene's bounds are empty: nothing to mesh")
    check_resolution(resolution)
    extent = hi - lo
    h = float(extent.max()) / (resolution - 2 * PAD_CELLS)
    cells = np.ceil(extent / h - 1e-9).astype(int) + 2 * PAD_CELLS
    centre = (lo + hi) / 2
    origin = centre - cells * h / 2 + offset * h
    return Grid(origin=origin, h=h, shape=tuple(int(c) + 1 for c in cells))


def resolution_for_feature(feature: float, grid: Grid, resolution: int, cells: float = 2.0) -> int:
    """The resolution at which `feature` spans `cells` voxels."""
    return int(math.ceil(resolution * cells * grid.h / feature))


def float32_sign_errors(evaluator_double, near_values: np.ndarray, near_index: np.ndarray,
                        grid: Grid, count: int = 200_000, seed: int = 0) -> tuple[int, int]:
    """Samples whose float32 sign differs from float64's, among those nearest the surface.

    float32 carries about 7 digits: deep fractal levels, or a scene far from the
    origin, lose the sign of the distance near the surface.  This re-evaluates
    samples with small |value| (where a sign can flip) in double precision at
    the exact grid positions, with the grid's tie rule.  Returns (mismatches, checked).
    """
    if len(near_values) > count:
        pick = np.random.default_rng(seed).choice(len(near_values), count, replace=False)
        near_values, near_index = near_values[pick], near_index[pick]
    if not len(near_values):
        return 0, 0
    positions = grid.position(near_index)
    exact = evaluator_double.points(positions)
    tied = np.abs(exact) < TIE_FRACTION * grid.h
    if tied.any():  # the same tie rule as the kernel: the sign a hair away
        shifted = evaluator_double.points(positions[tied] + np.asarray(TIE_SHIFT) * grid.h)
        exact[tied] = np.where(shifted < 0, -1.0, 1.0)
    return int(np.sum((near_values < 0) != (exact < 0))), int(len(near_values))
