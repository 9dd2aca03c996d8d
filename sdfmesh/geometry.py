"""Triangle-mesh geometry in NumPy: cross products, index types, distances, samples, projection.

Vectorised over faces or points: face cross products, the index type a mesh
needs, distances to a mesh, samples on it, and steps onto a surface.
"""

from __future__ import annotations

import numpy as np


def index_dtype(count: int):
    """int32 for indices below 2^31 - 1 (half the memory, and what SciPy and the exporters
    take without a copy), else int64."""
    return np.int32 if count < 2 ** 31 - 1 else np.int64


def triangle_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(b - a) x (c - a) for every triangle (N, 3): along its normal (counter-clockwise
    corners: outward), twice its area long.  Written out: np.cross is slower."""
    u, w = b - a, c - a
    return np.stack([u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1],
                     u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2],
                     u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]], axis=1)


def face_cross(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """triangle_cross of every face (F, 3) of a mesh, in float64."""
    return triangle_cross(*(verts[faces[:, k]].astype(np.float64, copy=False) for k in range(3)))


def face_cross_chunks(verts: np.ndarray, faces: np.ndarray, chunk: int = 1 << 20, centre=None):
    """(first face, corners a, cross products) a chunk of faces at a time: the corner
    gathers and cross products of all faces at once would take about 150 bytes per
    triangle.  With `centre`, corners are float64 about it (which keeps sums of volumes
    well conditioned far from the origin)."""
    for s in range(0, len(faces), chunk):
        f = faces[s:s + chunk]
        if centre is None:
            a, b, c = verts[f[:, 0]], verts[f[:, 1]], verts[f[:, 2]]
        else:
            a, b, c = (verts[f[:, i]].astype(np.float64) - centre for i in range(3))
        yield s, a, triangle_cross(a, b, c)


def _closest_on_edges(p, a, b, c):
    """The closest point of the three edges (for triangles with no area)."""
    best, best_d = None, None
    for s, e in ((a, b), (b, c), (c, a)):
        d = e - s
        length2 = np.einsum("ij,ij->i", d, d)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(length2 > 0, np.einsum("ij,ij->i", p - s, d) / length2, 0.0)
        q = s + np.clip(t, 0, 1)[:, None] * d
        dist = np.linalg.norm(q - p, axis=1)
        if best is None:
            best, best_d = q, dist
        else:
            closer = dist < best_d
            best[closer], best_d[closer] = q[closer], dist[closer]
    return best


def polydata(verts: np.ndarray, faces: np.ndarray):
    """The mesh as a pyvista PolyData of triangles."""
    import pyvista as pv

    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64),
                       np.asarray(faces).astype(np.int64)]).ravel()
    return pv.PolyData(np.asarray(verts, dtype=np.float64), cells)


def exact_distance_to_mesh(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest point of the mesh, exact for any triangles
    (VTK's cell locator), for any triangles: a simplified mesh's are large, and a
    shortcut through the nearest vertices would miss the nearest face.  Zero-area
    triangles (VTK's locator can crash on them) are measured here as their edges."""
    points = np.asarray(points, np.float64)
    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces)
    cross = face_cross(verts, faces)
    flat = np.linalg.norm(cross, axis=1) <= 1e-12 * max(
        1.0, float(np.abs(verts).max(initial=0.0))) ** 2
    best = np.full(len(points), np.inf)
    if (~flat).any():
        best = _locator_distance(points, verts, faces[~flat])
    for a, b in ((0, 1), (1, 2), (2, 0)):  # the flat ones' edges, few
        for t in faces[flat]:
            best = np.minimum(best, _segment_distance(points, verts[t[a]], verts[t[b]]))
    return best


def _locator_distance(points, verts, faces) -> np.ndarray:
    """|distance| from points to triangles by VTK's vtkImplicitPolyDataDistance (its cell
    locator), called directly: importing pyvista for it cost 0.3 s at the end of a run."""
    from vtkmodules.util import numpy_support as ns
    from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkFiltersCore import vtkImplicitPolyDataDistance

    corners = vtkPoints()
    corners.SetData(ns.numpy_to_vtk(np.ascontiguousarray(verts, np.float64), deep=True))
    cells = vtkCellArray()
    ids = np.ascontiguousarray(faces, np.int64).ravel()
    offsets = np.arange(0, len(ids) + 1, 3, dtype=np.int64)
    cells.SetData(ns.numpy_to_vtkIdTypeArray(offsets, deep=True),
                  ns.numpy_to_vtkIdTypeArray(ids, deep=True))
    surface = vtkPolyData()
    surface.SetPoints(corners)
    surface.SetPolys(cells)
    distance = vtkImplicitPolyDataDistance()
    distance.SetInput(surface)
    out = vtkDoubleArray()
    distance.FunctionValue(ns.numpy_to_vtk(np.ascontiguousarray(points), deep=True), out)
    return np.abs(ns.vtk_to_numpy(out))


def _segment_distance(p, a, b):
    ab = b - a
    length2 = float(ab @ ab)
    t = np.clip((p - a) @ ab / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(p))
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def sample_faces(verts: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """`count` points spread over the faces, area-weighted, uniformly within each face."""
    rng = np.random.default_rng(seed)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    area = 0.5 * np.linalg.norm(triangle_cross(a, b, c), axis=1)
    pick = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[pick] + u[:, None] * (b[pick] - a[pick]) + v[:, None] * (c[pick] - a[pick])


def gradient(evaluate, points: np.ndarray, eps: float) -> np.ndarray:
    """(N, 3): the gradient of evaluate at points, by central differences of step eps."""
    return np.stack([(evaluate(points + eps * e) - evaluate(points - eps * e)) / (2 * eps)
                     for e in np.eye(3)], axis=1)


def project_to_surface(evaluate, points: np.ndarray, steps: int = 4, eps: float = 1e-4,
                       max_move: float | None = None) -> np.ndarray:
    """Newton steps p <- p - f(p) grad f / |grad f|^2, onto f = 0 (gradient by central
    differences).  With max_move, no point ends farther than that from where it started."""
    p = points.copy()
    for _ in range(steps):
        f = evaluate(p)
        grad = gradient(evaluate, p, eps)
        g2 = np.maximum(np.einsum("ij,ij->i", grad, grad), 1e-20)
        p -= (f / g2)[:, None] * grad
        if max_move is not None:
            moved = p - points
            length = np.linalg.norm(moved, axis=1)
            too_far = length > max_move
            p[too_far] = points[too_far] + moved[too_far] * (max_move / length[too_far])[:, None]
    return p


def project_vertices(evaluate, verts: np.ndarray, h: float, steps: int = 3):
    """Move vertices onto f = 0 along the gradient, never more than one voxel `h`.

    A vertex whose step would leave the voxel around its start is stopped at
    the voxel's edge: where the gradient is not defined (a sharp edge, a crease
    of a distance bound) the step can point anywhere.
    """
    return project_to_surface(evaluate, verts, steps=steps, eps=1e-3 * h, max_move=h)
