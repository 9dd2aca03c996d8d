"""Evaluating a scene's SDF with OpenCL: at arbitrary points, or on a dense grid."""

from __future__ import annotations

import numpy as np

from .codegen import GeneratedSdf, generate
from .errors import NonFiniteError
from .grid import TIE_SHIFT, Grid
from .kernels import read_kernel
from .nodes import Node
from .runtime import Runtime, default_runtime, launch

LANES = 16


class Evaluator:
    """A scene compiled for one device and precision."""

    def __init__(self, root: Node, precision: str = "float", runtime: Runtime | None = None,
                 generated: GeneratedSdf | None = None):
        self.root = root
        self.runtime = runtime or default_runtime()
        self.double = precision == "double"
        self.dtype = np.float64 if self.double else np.float32
        self.generated = generated or generate(root)  # pass it to skip a second codegen
        self.program = self.runtime.build(self.generated.source + "\n" + read_kernel("sample.cl"),
                                          double=self.double)
        cl = self.runtime.cl
        params = self.generated.params.astype(self.dtype)
        self._params = cl.Buffer(self.runtime.context,
                                 cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=params)
        self.evaluations = 0
        # Fetch each kernel once: pyopencl builds a new kernel object per attribute access.
        self._grid_kernel = cl.Kernel(self.program, "sample_grid")
        self._points_kernel = cl.Kernel(self.program, "sample_points")

    def points(self, p: np.ndarray) -> np.ndarray:
        """SDF at points p (N, 3); returns float64 (N,)."""
        cl = self.runtime.cl
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        padded = max(LANES, -(-n // LANES) * LANES)
        coords = np.zeros((3, padded), dtype=self.dtype)
        coords[:, :n] = p.T
        ctx, q = self.runtime.context, self.runtime.queue
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        bufs = [cl.Buffer(ctx, flags, hostbuf=np.ascontiguousarray(c)) for c in coords]
        out = np.empty(padded, dtype=self.dtype)
        out_buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
        self._points_kernel.set_args(out_buf, self._params, *bufs)
        launch(q, self._points_kernel, (padded // LANES,))
        cl.enqueue_copy(q, out, out_buf)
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
        kernel = self._grid_kernel
        ox, oy, oz = (self.dtype(v) for v in grid.origin)
        shift = [self.dtype(c * grid.h) for c in TIE_SHIFT]
        # A device buffer of its own, copied out after each slab.  USE_HOST_PTR on
        # the NumPy slabs would save that copy, but their addresses are not
        # aligned as the device asks (128 bytes), and PoCL 3.0 then crashed now
        # and then, depending on where the allocator had put the arrays.
        buf = cl.Buffer(self.runtime.context, cl.mem_flags.WRITE_ONLY,
                        rows_per_slab * ny * nz * np.dtype(self.dtype).itemsize)
        for start in range(0, nx, rows_per_slab):
            stop = min(nx, start + rows_per_slab)
            slab = out[start:stop]
            kernel.set_args(buf, self._params, np.int32(ny), np.int32(nz), np.int32(start),
                            ox, oy, oz, self.dtype(grid.h), self.dtype(tie), *shift)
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
