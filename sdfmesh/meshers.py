"""Marching cubes on one block of samples: Flying Edges (VTK, threaded) or scikit-image.

Both take a block of samples (ni, nj, nk) in C order and return vertices in the
block's own index units (float32, (i, j, k)) and faces (int32) counter-clockwise
seen from outside, for a field negative inside.  Flying Edges (the default)
computes each crossed grid edge once, so its output is welded and every vertex
is one grid edge; scikit-image is the reference it is tested against.
"""

from __future__ import annotations

import os

import numpy as np

from .errors import UsageError

MESHERS = ("flying-edges", "skimage")
_threads_set: list[int | None] = [None]


def set_threads(threads: int | None = None):
    """VTK's thread pool: `threads` workers, or one per core.

    VTK's default backend is sequential; the STDThread backend needs no extra
    library.  Set once per process (changing it while a filter runs is unsafe).
    """
    from vtkmodules.vtkCommonCore import vtkSMPTools

    threads = threads or os.cpu_count() or 1
    if _threads_set[0] == threads:
        return
    if threads < 1:
        raise UsageError(f"--threads: must be >= 1, got {threads}")
    vtkSMPTools.SetBackend("STDThread")
    vtkSMPTools.Initialize(int(threads))
    _threads_set[0] = threads


def threads_in_use() -> int:
    return _threads_set[0] or 1


def check_mesher(name: str) -> str:
    if name not in MESHERS:
        raise UsageError(f"--mesher: must be one of {', '.join(MESHERS)}, got {name!r}")
    return name


def mesh_block(values: np.ndarray, mesher: str = "flying-edges") -> tuple[np.ndarray, np.ndarray]:
    """Triangles of the zero level set of one block, in the block's index units."""
    if mesher == "skimage":
        return _skimage(values)
    return _flying_edges(values)


def _flying_edges(values: np.ndarray):
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

    set_threads(_threads_set[0])
    values = np.ascontiguousarray(values)
    image = vtkImageData()
    # VTK's x runs fastest: our k.  So VTK sees the block as (nk, nj, ni), and its
    # points come back as (k, j, i).
    image.SetDimensions(values.shape[2], values.shape[1], values.shape[0])
    scalars = numpy_support.numpy_to_vtk(values.ravel(), deep=False)
    image.GetPointData().SetScalars(scalars)
    fe = vtkFlyingEdges3D()
    fe.SetInputData(image)
    fe.SetValue(0, 0.0)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    out = fe.GetOutput()
    if out.GetNumberOfPoints() == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    points = numpy_support.vtk_to_numpy(out.GetPoints().GetData())
    faces = numpy_support.vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    # (k, j, i) -> (i, j, k) is a reflection, which turns every triangle over; VTK's
    # triangles face the field's decreasing side, so the two turns cancel and the
    # faces point outward for a negative-inside field (tests/test_meshers.py pins it).
    verts = np.ascontiguousarray(points[:, ::-1], dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    return verts, faces


def _skimage(values: np.ndarray):
    from skimage import measure

    # With "ij" sample order and the default gradient_direction="descent",
    # scikit-image orients faces outward for negative-inside fields.
    verts, faces, _normals, _values = measure.marching_cubes(values, level=0.0,
                                                             allow_degenerate=True)
    return verts.astype(np.float32), faces.astype(np.int32)


def edge_of_vertex(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid edge every vertex lies on: its first node (int32, (V, 3)), its axis, and
    whether the vertex is on a grid edge at all.

    In a block's own index units two coordinates of an edge vertex are whole
    numbers and the third lies strictly between two (no sample is exactly zero:
    the tie rule), so the axis is the coordinate farthest from a whole number.
    scikit-image's marching cubes (Lewiner's) also puts vertices inside some
    ambiguous cells; those are on no edge.
    """
    whole = np.round(verts)
    fraction = np.abs(verts - whole)
    axis = np.argmax(fraction, axis=1).astype(np.int8)
    node = whole.astype(np.int32)
    rows = np.arange(len(verts))
    node[rows, axis] = np.floor(verts[rows, axis]).astype(np.int32)
    on_edge = np.count_nonzero(fraction == 0, axis=1) == 2
    return node, axis, on_edge


def weld_by_edge(node, axis, on_edge, verts, faces):
    """Merge vertices on the same grid edge (a mesher that does not weld its output);
    vertices on no edge stay as they are."""
    packed = ((node[:, 0].astype(np.int64) << 42) | (node[:, 1].astype(np.int64) << 21)
              | node[:, 2].astype(np.int64)) * 3 + axis
    packed[~on_edge] = -1 - np.flatnonzero(~on_edge)  # unique, never equal to an edge's
    unique, first, inverse = np.unique(packed, return_index=True, return_inverse=True)
    if len(unique) == len(packed):
        return node, axis, on_edge, verts, faces
    return (node[first], axis[first], on_edge[first], verts[first],
            inverse.astype(np.int32).ravel()[faces])
