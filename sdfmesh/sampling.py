"""Evaluating a scene's SDF with OpenCL: at arbitrary points, or on a dense grid."""

from __future__ import annotations

import numpy as np

from .codegen import GeneratedSdf
from .compiled import CompiledScene
from .errors import NonFiniteError
from .grid import TIE_SHIFT, Grid
from .interface import LANES, SAMPLE_GRID, SAMPLE_POINTS
from .kernels import read_kernel
from .nodes import Node
from .runtime import Runtime, launch

__all__ = ["LANES", "Evaluator", "raise_first_non_finite"]


class Evaluator:
    """A scene compiled for one device and precision (compiled.CompiledScene with
    kernels/sample.cl), evaluated at points or on a grid."""

    def __init__(self, root: Node, precision: str = "float", runtime: Runtime | None = None,
                 generated: GeneratedSdf | None = None):
        self.compiled = CompiledScene(root, [read_kernel("sample.cl")], precision, runtime,
                                      generated)  # pass `generated` to skip a second codegen
        self.root = root
        self.runtime = self.compiled.runtime
        self.double = self.compiled.double
        self.dtype = self.compiled.real
        self.generated = self.compiled.generated
        self.program = self.compiled.program  # bricks.py and sharp.py fetch their kernels here
        self._params = self.compiled.params
        self.evaluations = 0

    def points(self, p: np.ndarray) -> np.ndarray:
        """SDF at points p (N, 3); returns float64 (N,)."""
        cl = self.runtime.cl
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        padded = max(LANES, -(-n // LANES) * LANES)
        coords = np.zeros((3, padded), dtype=self.dtype)
        coords[:, :n] = p.T
        px, py, pz = (self.compiled.input(c) for c in coords)
        out = np.empty(padded, dtype=self.dtype)
        out_buf = self.compiled.buffer(out.nbytes, cl.mem_flags.WRITE_ONLY)
        kernel = self.compiled.bind(SAMPLE_POINTS, out=out_buf, px=px, py=py, pz=pz)
        launch(self.runtime.queue, kernel, (padded // LANES,))
        cl.enqueue_copy(self.runtime.queue, out, out_buf)
        self.evaluations += n
        return out[:n].astype(np.float64)

    def grid(self, grid: Grid, tie: float = 0.0, progress=None) -> np.ndarray:
        """The SDF on a dense grid, float32 or float64 in C order (x slowest).

        Values with |d| < tie become +-tie, with the sign of the SDF at the sample
        moved by TIE_SHIFT voxels (the tie rule in kernels/sample.cl).  The grid is
        filled in slabs of x so that progress can be shown; each slab is checked
        for NaN and Inf before the next one starts.
        """
        cl = self.runtime.cl
        nx, ny, nz = grid.shape
        out = np.empty(grid.shape, dtype=self.dtype)
        rows_per_slab = max(1, min(nx, (1 << 22) // max(1, ny * nz)))
        z_blocks = -(-nz // LANES)
        ox, oy, oz = grid.origin
        sx, sy, sz = (c * grid.h for c in TIE_SHIFT)
        # A device buffer of its own, copied out after each slab.  USE_HOST_PTR on
        # the NumPy slabs would save that copy, but their addresses are not
        # aligned as the device asks (128 bytes), and PoCL 3.0 then crashed now
        # and then, depending on where the allocator had put the arrays.
        buf = self.compiled.buffer(rows_per_slab * ny * nz * np.dtype(self.dtype).itemsize,
                                   cl.mem_flags.WRITE_ONLY)
        for start in range(0, nx, rows_per_slab):
            stop = min(nx, start + rows_per_slab)
            slab = out[start:stop]
            kernel = self.compiled.bind(SAMPLE_GRID, out=buf, ny=ny, nz=nz, i_start=start,
                                        ox=ox, oy=oy, oz=oz, h=grid.h, tie=tie,
                                        shift_x=sx, shift_y=sy, shift_z=sz)
            launch(self.runtime.queue, kernel, ((stop - start) * ny, z_blocks))
            cl.enqueue_copy(self.runtime.queue, slab, buf)
            _check_finite(slab, start, grid)
            if progress:
                progress(stop, nx)
        self.evaluations += grid.samples
        return out


def _check_finite(slab: np.ndarray, start: int, grid: Grid):
    if not np.isfinite(slab).all():
        raise_first_non_finite(slab, (start, 0, 0), grid)


def raise_first_non_finite(block: np.ndarray, start, grid: Grid):
    """NonFiniteError naming the first NaN or Inf of a block of samples that starts at grid
    index `start`, with its position."""
    bad = np.argwhere(~np.isfinite(block))[0]
    index = tuple(int(v) for v in np.asarray(start) + bad)
    pos = grid.position(index)
    raise NonFiniteError(
        f"the SDF is {block[tuple(bad)]} at grid sample {index}, position "
        f"({pos[0]:.6g}, {pos[1]:.6g}, {pos[2]:.6g}); nothing was meshed")
