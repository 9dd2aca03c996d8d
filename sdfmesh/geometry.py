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


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The closest point of triangle (a[k], b[k], c[k]) to p[k], for every k.

    Region tests on the barycentric coordinates: vertex, edge or face region.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = 1.0 / (va + vb + vc)
        face = a + (vb * inside)[:, None] * ab + (vc * inside)[:, None] * ac
        on_ab = a + (d1 / (d1 - d3))[:, None] * ab
        on_ac = a + (d2 / (d2 - d6))[:, None] * ac
        on_bc = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b)
    regions = [((d1 <= 0) & (d2 <= 0), a), ((d3 >= 0) & (d4 <= d3), b), ((d6 >= 0) & (d5 <= d6), c),
               ((vc <= 0) & (d1 >= 0) & (d3 <= 0), on_ab), ((vb <= 0) & (d2 >= 0) & (d6 <= 0), on_ac),
               ((va <= 0) & (d4 >= d3) & (d5 >= d6), on_bc)]
    out = face.copy()
    decided = np.zeros(len(p), dtype=bool)
    for mask, point in regions:
        pick = mask & ~decided
        out[pick] = point[pick]
        decided |= pick
    degenerate = ~np.all(np.isfinite(out), axis=1)  # zero-area triangles: their edges
    if degenerate.any():
        out[degenerate] = _closest_on_edges(p[degenerate], a[degenerate], b[degenerate],
                                            c[degenerate])
    return out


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


def distance_to_mesh(points: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                     neighbours: int = 8, chunk: int = 20000) -> np.ndarray:
    """Distance from each point to the nearest point of the mesh.

    The candidates are the faces around the `neighbours` nearest vertices (a KD-tree):
    exact whenever the closest triangle touches one of them, which holds for the
    well-shaped triangles of marching cubes at any point nearer than a few edges.
    """
    from scipy.sparse import csr_matrix
    from scipy.spatial import cKDTree

    tree = cKDTree(verts)
    nf = len(faces)
    incidence = csr_matrix((np.ones(3 * nf, dtype=np.int8),
                            (faces.ravel(), np.repeat(np.arange(nf), 3))), shape=(len(verts), nf))
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk]
        _, near = tree.query(p, k=min(neighbours, len(verts)))
        near = near.reshape(len(p), -1)
        rows, cand = [], []
        for col in range(near.shape[1]):
            sub = incidence[near[:, col]]
            counts = np.diff(sub.indptr)
            rows.append(np.repeat(np.arange(len(p)), counts))
            cand.append(sub.indices)
        rows, cand = np.concatenate(rows), np.concatenate(cand)
        tri = faces[cand]
        q = closest_on_triangles(p[rows], verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]])
        dist = np.linalg.norm(q - p[rows], axis=1)
        best = np.full(len(p), np.inf)
        np.minimum.at(best, rows, dist)
        out[s:s + chunk] = best
    return out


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


def project_to_surface(evaluate, points: np.ndarray, steps: int = 4, eps: float = 1e-4,
                       max_move: float | None = None) -> np.ndarray:
    """Newton steps p <- p - f(p) grad f / |grad f|^2, onto f = 0 (gradient by central
    differences).  With max_move, no point ends farther than that from where it started."""
    p = points.copy()
    for _ in range(steps):
        f = evaluate(p)
        grad = np.stack([(evaluate(p + eps * e) - evaluate(p - eps * e)) / (2 * eps)
                         for e in np.eye(3)], axis=1)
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
