"""Grid planning, memory budgets, parts, and the float32 and projection helpers.

The grid covers the scene's bounds plus PAD_CELLS cells on every side, so the
outermost samples are outside the surface and the mesh closes.  It is shifted by
a fraction of a cell (GRID_OFFSET) so that samples do not fall on the planes that
fractals are built on (thirds for Menger, halves for Sierpinski); samples that
still land within TIE_FRACTION of a cell of the surface take the sign of the
SDF a hair away (the tie rule in kernels/sample.cl).  Together they keep
vertices off grid nodes, so marching cubes makes no zero-area triangles and no
accidental pinches, and interior zeros of a distance bound stay inside.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import NothingToMesh, UsageError
from .sampling import TIE_SHIFT, Grid

PAD_CELLS = 2
GRID_OFFSET = 0.0517  # of a cell; irrational-looking on purpose, not 1/3^k or 1/2^k
TIE_FRACTION = 1e-3  # of a cell
MIN_RESOLUTION = 8


def plan_grid(lo, hi, resolution: int, offset: float = GRID_OFFSET) -> Grid:
    """A grid with `resolution` cells along the longest edge of the padded bounds."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise UsageError("the scene is unbounded (a plane, or a difference from one); intersect it "
                         "with a box or give [mesh] bounds = [[x0, y0, z0], [x1, y1, z1]]")
    if np.any(hi <= lo):
        raise NothingToMesh("the scene's bounds are empty: nothing to mesh")
    if resolution < MIN_RESOLUTION:
        raise UsageError(f"resolution must be >= {MIN_RESOLUTION}, got {resolution}")
    extent = hi - lo
    h = float(extent.max()) / (resolution - 2 * PAD_CELLS)
    cells = np.ceil(extent / h - 1e-9).astype(int) + 2 * PAD_CELLS
    centre = (lo + hi) / 2
    origin = centre - cells * h / 2 + offset * h
    return Grid(origin=origin, h=h, shape=tuple(int(c) + 1 for c in cells))


def drop_unused_vertices(verts: np.ndarray, faces: np.ndarray):
    used = np.zeros(len(verts), dtype=bool)
    used[faces.ravel()] = True
    if used.all():
        return verts, faces
    remap = np.cumsum(used) - 1
    return verts[used], remap[faces]


# Peak bytes per triangle of streamed meshing, on the safe side of what was measured
# on Menger level 3 at 512 and 1024 (about 80 and 47 bytes a triangle in all, README
# "Measurements"): the welded mesh (float32 vertices, int32 faces, about 18 bytes a
# triangle), the certificate's per-brick parts and the export's chunks in this
# process, and manifold3d's MeshGL.merge() in its child (its own copy of the mesh and
# its edge tables).
BYTES_PER_TRIANGLE = 40
BYTES_PER_TRIANGLE_MANIFOLD3D = 75
BRICK_COPIES = 4  # a brick's samples, Flying Edges' scratch and the NumPy temporaries


def triangle_bytes(triangles: int, manifold3d: bool = True) -> int:
    per = BYTES_PER_TRIANGLE + (BYTES_PER_TRIANGLE_MANIFOLD3D if manifold3d else 0)
    return int(per * triangles)


def estimate_peak_bytes(grid: Grid, itemsize: int, triangles: int = 0, manifold3d: bool = True,
                        brick: int = 128) -> int:
    """Peak memory of streamed meshing: one brick of samples and its scratch, and the mesh."""
    cells = min(brick, max(grid.shape) - 1)
    return int(BRICK_COPIES * (cells + 1) ** 3 * itemsize + triangle_bytes(triangles, manifold3d)
               + 64 * 2 ** 20)


def check_stream_memory(grid: Grid, brick: int, itemsize: int, budget: int, triangles: int = 0,
                        judge: bool = True) -> int:
    """Refuse, before anything is allocated, a mesh that would not fit the budget."""
    need = estimate_peak_bytes(grid, itemsize, triangles, judge, brick)
    if need > budget:
        side = max(grid.shape) - 1
        fit = int(side * (budget / need) ** 0.5)  # triangles grow with resolution^2
        raise UsageError(
            f"resolution {side} needs about {format_bytes(need)} for an estimated "
            f"{triangles:,} triangles, more than the memory budget of {format_bytes(budget)}; "
            f"use --resolution {fit} or less, or raise --max-memory"
            + ("" if not judge else " (or --check own, without manifold3d's "
               f"{BYTES_PER_TRIANGLE_MANIFOLD3D} bytes per triangle)"))
    return need


def estimate_triangles(evaluator, lo, hi, resolution: int) -> int:
    """Triangles a mesh at `resolution` will have, from surface cells on two coarse grids.

    Surface cells grow as resolution^D with D = 2 for smooth shapes and more
    for fractals (D is the box-counting dimension, measured here from the two
    coarse grids); each surface cell gives about two triangles.  Extrapolating
    a fractal's D overestimates once the detail is resolved: the estimate errs
    on the safe side.
    """
    # Fine enough that a level-3 sponge's dimension reads close to 2; finer still for
    # large meshes, where an overestimate would refuse what fits.
    coarse = (64, 128) if resolution < 1024 else (128, 256)
    counts = []
    for r in coarse:
        cells, outside = _surface_cells(evaluator, plan_grid(lo, hi, r))
        if not outside:  # the fine grid's samples lie among these coarse ones' cells
            raise NothingToMesh("every sample is inside the solid: the surface is outside the "
                                "bounds, so there is nothing to mesh in these bounds")
        counts.append(max(cells, 1))
    dimension = float(np.clip(np.log2(counts[1] / counts[0]), 2.0, 3.0))
    cells = counts[1] * (resolution / coarse[1]) ** dimension
    return int(2.2 * cells)


def available_memory_bytes() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 4 * 2 ** 30


def default_memory_budget() -> int:
    """A safe share of the machine: 70% of the memory available now."""
    return int(0.7 * available_memory_bytes())


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def parse_bytes(text: str) -> int:
    """'1.5G', '800M', '2GiB', '1000000' -> bytes."""
    import re

    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmMgGtT]?)(i?[bB])?\s*", str(text))
    if not m:
        raise UsageError(f"--max-memory: expected a size such as 1.5G or 800M, got {text!r}")
    scale = {"": 1, "k": 2 ** 10, "m": 2 ** 20, "g": 2 ** 30, "t": 2 ** 40}[m[2].lower()]
    value = float(m[1]) * scale
    if not math.isfinite(value) or value <= 0:
        raise UsageError(f"--max-memory: must be > 0, got {text!r}")
    return int(value)


def component_labels(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Connected parts of a mesh: their count and a label per face."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    start = faces.ravel()
    end = np.roll(faces, -1, axis=1).ravel()
    graph = csr_matrix((np.ones(len(start), dtype=np.int8), (start, end)),
                       shape=(n_vertices, n_vertices))
    count, labels = connected_components(graph, directed=False)
    return count, labels[faces[:, 0]]


def _part_volumes(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A part label per face, and the volume each part encloses."""
    count, face_label = component_labels(faces, len(verts))
    return face_label, volumes_by_label(verts, faces, face_label, count)


def volumes_by_label(verts, faces, face_label, count: int, centre=None, chunk: int = 1 << 20):
    """The volume each labelled part encloses, summed in float64 a chunk of faces at a
    time, about `centre` (which keeps the sums well conditioned far from the origin)."""
    centre = np.zeros(3) if centre is None else np.asarray(centre, dtype=np.float64)
    volumes = np.zeros(count)
    for s in range(0, len(faces), chunk):
        f = faces[s:s + chunk]
        a, b, c = (verts[f[:, i]].astype(np.float64) - centre for i in range(3))
        volumes += np.bincount(face_label[s:s + chunk], minlength=count,
                               weights=np.einsum("ij,ij->i", a, np.cross(b - a, c - a)) / 6.0)
    return volumes


def component_volumes(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Enclosed volume of each connected part, largest first."""
    _, volumes = _part_volumes(verts, faces)
    return np.sort(volumes[volumes != 0])[::-1]


def remove_small_parts(verts, faces, min_volume: float):
    """Drop connected parts that enclose less than min_volume (sampling specks at sharp tips)."""
    face_label, volumes = _part_volumes(verts, faces)
    keep = volumes[face_label] >= min_volume
    removed = int(np.sum(volumes < min_volume))
    verts, faces = drop_unused_vertices(verts, faces[keep])
    return verts, faces, removed


def _surface_cells(evaluator, grid: Grid, rows: int = 32) -> tuple[int, bool]:
    """Cells whose corners differ in sign, counted a slab of x at a time (little memory),
    and whether any sample is outside the solid."""
    from dataclasses import replace

    nx = grid.shape[0]
    total, outside = 0, False
    for start in range(0, nx - 1, rows):
        stop = min(nx, start + rows + 1)  # one shared row with the next slab
        slab = replace(grid, origin=grid.origin + np.array([start * grid.h, 0, 0]),
                       shape=(stop - start,) + tuple(grid.shape[1:]))
        inside = evaluator.grid(slab) < 0
        outside = outside or not inside.all()
        cells = tuple(s - 1 for s in inside.shape)
        first = inside[:-1, :-1, :-1]
        changed = np.zeros(cells, dtype=bool)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    changed |= inside[dx:dx + cells[0], dy:dy + cells[1], dz:dz + cells[2]] != first
        total += int(changed.sum())
    return total, outside


def resolution_for_feature(feature: float, grid: Grid, resolution: int, cells: float = 2.0) -> int:
    """The resolution at which `feature` spans `cells` voxels."""
    return int(math.ceil(resolution * cells * grid.h / feature))


def float32_sign_errors(evaluator_double, near_values: np.ndarray, near_index: np.ndarray,
                        grid: Grid, count: int = 200_000, seed: int = 0) -> tuple[int, int]:
    """Samples whose float32 sign differs from float64's, among those nearest the surface.

    float32 carries about 7 digits: deep fractal levels, or a scene far from the
    origin, lose the sign of the distance near the surface.  This re-evaluates
    samples with small |value| (where a sign can flip) in double precision at
    the exact grid positions.  Returns (mismatches, checked).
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


def project_vertices(evaluate, verts: np.ndarray, h: float, steps: int = 3):
    """Move vertices onto f = 0 along the gradient, never more than one voxel.

    A vertex whose step would leave the voxel around its start is stopped at
    the voxel's edge: where the gradient is not defined (a sharp edge, a crease
    of a distance bound) the step can point anywhere.
    """
    from .geometry import project_to_surface

    return project_to_surface(evaluate, verts, steps=steps, eps=1e-3 * h, max_move=h)
