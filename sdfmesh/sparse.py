"""Narrow-band meshing: only the bricks near the surface are sampled and meshed.

The grid is cut into bricks of BRICK cells.  A brick whose centre is farther
from the surface than L times its half-diagonal cannot contain the surface
(|f(p) - f(c)| <= L |p - c|), so it is skipped: never sampled, never meshed.
The kept bricks are sampled with the dense kernel's positions and tie rule, so
their samples equal the dense grid's bit for bit; marching cubes is local to
each cube, so every brick gives exactly the dense grid's triangles for its
cubes.  Vertices on the faces between bricks are computed by both neighbours
and welded by the grid edge they lie on.  The result equals the dense mesh
triangle for triangle (tests/test_sparse.py), with memory that grows with the
surface instead of the volume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import NothingToMesh
from .meshing import near_surface_samples
from .sampling import Evaluator, Grid

BRICK = 32  # cells per brick edge: 0.6 ms of marching cubes each, ~144 KiB of samples
BATCH_BYTES = 64 * 2 ** 20  # samples evaluated per kernel launch
NEAR_SAMPLES = 200_000  # kept (spread over the bricks) for the float32 sign check


@dataclass
class Band:
    """A narrow-band mesh in grid index units, before it is placed in the scene."""

    verts: np.ndarray  # (V, 3) float64, grid index units
    faces: np.ndarray  # (F, 3) int32
    bricks: int  # in the whole grid
    kept: int  # near enough to the surface to sample
    meshed: int  # with a sign change, so meshed
    samples: int
    near_values: np.ndarray  # samples within 2 voxels of the surface (a subset) ...
    near_index: np.ndarray  # ... and their grid indices, for the float32 check
    sample_seconds: float = 0.0  # evaluating the SDF (brick centres and samples)
    mesh_seconds: float = 0.0  # marching cubes and welding


def brick_starts(grid: Grid, brick: int = BRICK) -> np.ndarray:
    """Grid index of the first sample of every brick, (N, 3)."""
    counts = [-(-(s - 1) // brick) for s in grid.shape]
    return (np.indices(counts).reshape(3, -1).T * brick).astype(np.int64)


def near_surface(evaluator: Evaluator, grid: Grid, starts: np.ndarray, brick: int,
                 lipschitz: float, tie: float):
    """Which bricks may hold surface, and the SDF at every brick centre."""
    last = np.asarray(grid.shape) - 1
    ends = np.minimum(starts + brick, last)
    centres = grid.origin + grid.h * (starts + ends) / 2.0
    half_diagonal = 0.5 * grid.h * np.linalg.norm(ends - starts, axis=1)
    d = evaluator.points(centres)
    # Room for float32 rounding of the centre value and for the tie rule.
    margin = 2 * tie + 1e-5 * (np.abs(d) + np.linalg.norm(centres, axis=1) + grid.h)
    keep = np.abs(d) <= lipschitz * half_diagonal + margin
    return keep, d


def _touches_boundary(starts, grid, brick):
    last = np.asarray(grid.shape) - 1
    return np.any(starts == 0, axis=1) | np.any(starts + brick >= last, axis=1)


def _check_skipped_boundary(starts, keep, d, grid, brick):
    """A skipped brick at the grid's edge is all inside or all outside; inside means the
    outer layer is not outside, so the mesh could not close (as in the dense check)."""
    edge = _touches_boundary(starts, grid, brick) & ~keep
    if np.any(d[edge] < 0):
        if np.all(d < 0) and not keep.any():
            raise NothingToMesh("every sample is inside the solid: the surface is outside the "
                                "bounds, so there is nothing to mesh in these bounds")
        raise NothingToMesh("the surface reaches the edge of the grid, so the mesh would be open; "
                            "the scene's bounds are too small for it (give larger [mesh] bounds)")


def _check_block_boundary(block, start, grid):
    last = np.asarray(grid.shape) - 1
    faces = []
    for axis in range(3):
        if start[axis] == 0:
            faces.append(np.take(block, 0, axis=axis))
        if start[axis] + block.shape[axis] - 1 == last[axis]:
            faces.append(np.take(block, -1, axis=axis))
    if any(float(f.min()) <= 0 for f in faces):
        raise NothingToMesh("the surface reaches the edge of the grid, so the mesh would be open; "
                            "the scene's bounds are too small for it (give larger [mesh] bounds)")


def _edge_keys(local: np.ndarray, start: np.ndarray, grid: Grid) -> np.ndarray:
    """The grid edge each vertex lies on, as one integer: ((i * ny + j) * nz + k) * 3 + axis.

    Computed in the brick's own coordinates (0..BRICK), where float32 keeps the
    fraction along the edge well apart from the integers at any resolution.
    """
    fraction = np.abs(local - np.round(local))
    axis = np.argmax(fraction, axis=1)
    base = np.floor(local).astype(np.int64) + start
    _, ny, nz = grid.shape
    return ((base[:, 0] * ny + base[:, 1]) * nz + base[:, 2]) * 3 + axis


def mesh_band(evaluator: Evaluator, grid: Grid, lipschitz: float, tie: float,
              brick: int = BRICK, progress=None, seed: int = 0) -> Band:
    """Sample and mesh the bricks near the surface; weld the seams."""
    import time

    from skimage import measure

    started = clock = time.perf_counter()
    starts = brick_starts(grid, brick)
    keep, d = near_surface(evaluator, grid, starts, brick, lipschitz, tie)
    _check_skipped_boundary(starts, keep, d, grid, brick)
    kept = starts[keep]
    n = brick + 1
    per_batch = max(1, BATCH_BYTES // (n ** 3 * np.dtype(evaluator.dtype).itemsize))
    shape = np.asarray(grid.shape)
    edge = _touches_boundary(kept, grid, brick)
    rng = np.random.default_rng(seed)
    near_per_brick = max(64, NEAR_SAMPLES // max(1, len(kept)))
    verts, faces, seam_rows, seam_keys, near_v, near_i = [], [], [], [], [], []
    count = meshed = 0
    sample_seconds = time.perf_counter() - clock
    for first in range(0, len(kept), per_batch):
        batch = kept[first:first + per_batch]
        clock = time.perf_counter()
        values = evaluator.bricks(grid, batch, n, tie)
        sample_seconds += time.perf_counter() - clock
        for b, start in enumerate(batch):
            extent = np.minimum(n, shape - start)
            block = values[b, :extent[0], :extent[1], :extent[2]]
            if edge[first + b]:
                _check_block_boundary(block, start, grid)
            values_near, index_near = near_surface_samples(block, grid.h, near_per_brick, rng)
            near_v.append(values_near)
            near_i.append(index_near + start)
            if not (float(block.min()) < 0 < float(block.max())):
                continue
            v, f, _, _ = measure.marching_cubes(block, 0.0, allow_degenerate=True)
            on_seam = np.any((v == 0) | (v == brick), axis=1)
            seam_rows.append(np.flatnonzero(on_seam) + count)
            seam_keys.append(_edge_keys(v[on_seam], start, grid))
            verts.append(v.astype(np.float64) + start)
            faces.append(f.astype(np.int64) + count)
            count += len(v)
            meshed += 1
        if progress:
            progress(min(first + per_batch, len(kept)), len(kept))
    if not verts:
        raise NothingToMesh("the SDF does not change sign in these bounds: nothing to mesh")
    clock = time.perf_counter()
    verts_all, faces_all = _weld(np.concatenate(verts), np.concatenate(faces),
                                 np.concatenate(seam_rows), np.concatenate(seam_keys))
    total = time.perf_counter() - started
    return Band(verts=verts_all, faces=faces_all, bricks=len(starts), kept=len(kept),
                meshed=meshed, samples=len(kept) * n ** 3,
                near_values=np.concatenate(near_v), near_index=np.concatenate(near_i),
                sample_seconds=sample_seconds, mesh_seconds=total - sample_seconds)


def _weld(verts, faces, seam_rows, seam_keys):
    """Merge the seam vertices that lie on the same grid edge; drop the copies."""
    unique, first, inverse = np.unique(seam_keys, return_index=True, return_inverse=True)
    target = np.arange(len(verts))
    target[seam_rows] = seam_rows[first][inverse]  # every copy points at the first one
    used = np.zeros(len(verts), dtype=bool)
    used[target] = True
    renumber = np.cumsum(used) - 1
    faces = renumber[target[faces]]
    index_type = np.int32 if used.sum() < 2 ** 31 - 1 else np.int64
    return verts[used], faces.astype(index_type)
