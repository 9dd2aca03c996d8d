"""Memory budgets: what a mesh will need, what the machine can give, and sizes in bytes.

A job is refused before anything is allocated when its estimate is over the
budget; the refusal is a MemoryBudgetExceeded (a UsageError, exit code 2), so a
caller can tell it apart by type (the live view answers it with HTTP 413).
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np

from .errors import NothingToMesh, UsageError
from .grid import Grid, plan_grid

# Peak bytes per triangle of streamed meshing, on the safe side of what was measured
# on Menger level 3 at 512 and 1024 (about 80 and 47 bytes a triangle in all, README
# "Measurements"): the welded mesh (float32 vertices, int32 faces, about 18 bytes a
# triangle), the certificate's per-brick parts and the export's chunks in this
# process, and manifold3d's MeshGL.merge() in its child (its own copy of the mesh and
# its edge tables).
BYTES_PER_TRIANGLE = 40
BYTES_PER_TRIANGLE_MANIFOLD3D = 75
# A brick's samples, Flying Edges' scratch and the NumPy temporaries, and with sharp
# features the brick before's samples, kept while it is sharpened (stream.py).
BRICK_COPIES = 5


class MemoryBudgetExceeded(UsageError):
    """A job whose estimated peak memory is over the memory budget, refused before it starts."""


def triangle_bytes(triangles: int, manifold3d: bool = True) -> int:
    per = BYTES_PER_TRIANGLE + (BYTES_PER_TRIANGLE_MANIFOLD3D if manifold3d else 0)
    return int(per * triangles)


def estimate_peak_bytes(grid: Grid, itemsize: int, triangles: int = 0, manifold3d: bool = True,
                        brick: int = 128) -> int:
    """Peak memory of streamed meshing: a brick of samples and its scratch (BRICK_COPIES),
    and the mesh."""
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
        raise MemoryBudgetExceeded(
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


def _surface_cells(evaluator, grid: Grid, rows: int = 32) -> tuple[int, bool]:
    """Cells whose corners differ in sign, counted a slab of x at a time (little memory),
    and whether any sample is outside the solid."""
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


def peak_memory_bytes() -> int:
    """Peak resident memory of this process so far (Linux reports kibibytes)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def proc_bytes(path: str, field: str) -> int | None:
    """A "Field:   N kB" line of a /proc file in bytes; None where there is none."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def available_memory_bytes() -> int:
    found = proc_bytes("/proc/meminfo", "MemAvailable")
    return 4 * 2 ** 30 if found is None else found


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
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmMgGtT]?)(i?[bB])?\s*", str(text))
    if not m:
        raise UsageError(f"--max-memory: expected a size such as 1.5G or 800M, got {text!r}")
    scale = {"": 1, "k": 2 ** 10, "m": 2 ** 20, "g": 2 ** 30, "t": 2 ** 40}[m[2].lower()]
    value = float(m[1]) * scale
    if not math.isfinite(value) or value <= 0:
        raise UsageError(f"--max-memory: must be > 0, got {text!r}")
    return int(value)
