"""Truth from outside the code under test: independent constructions of the shapes."""

import itertools

import numpy as np


# -- Menger sponge: membership by base-3 digits, and an exact voxel model ------

def menger_member(p: np.ndarray, level: int) -> np.ndarray:
    """Is each point of [-1, 1]^3 in the level-n sponge?  At each level, a point is
    removed when two or more of its base-3 digits are the middle digit 1."""
    u = (p + 1.0) / 2.0
    inside = np.all((u >= 0) & (u <= 1), axis=1)
    for k in range(1, level + 1):
        digits = np.floor(u * 3 ** k).astype(np.int64) % 3
        inside &= np.sum(digits == 1, axis=1) < 2
    return inside


def menger_occupancy(level: int) -> np.ndarray:
    n = 3 ** level
    centres = (np.indices((n, n, n)).reshape(3, -1).T + 0.5) / n * 2 - 1
    return menger_member(centres, level).reshape(n, n, n)


def cubical_euler(occ: np.ndarray) -> int:
    """Euler characteristic of a union of closed unit cubes: V - E + F - C."""
    o = np.pad(occ, 1).astype(bool)

    def any_of(shifts):
        acc = np.zeros(tuple(s - 1 for s in o.shape), dtype=bool)
        for s in shifts:
            acc |= o[s[0]:s[0] + acc.shape[0], s[1]:s[1] + acc.shape[1], s[2]:s[2] + acc.shape[2]]
        return acc

    # An element at lattice position (i, j, k) belongs to the cubes around it.
    vertices = any_of(list(itertools.product((0, 1), repeat=3))).sum()
    edges = sum(any_of([tuple(s[a] if a != axis else 1 for a in range(3)) for s in
                        itertools.product((0, 1), repeat=3)]).sum() for axis in range(3))
    faces = sum(any_of([tuple(1 if a != axis else s[a] for a in range(3)) for s in
                        itertools.product((0, 1), repeat=3)]).sum() for axis in range(3))
    cubes = occ.sum()
    return int(vertices - edges + faces - cubes)


def solid_genus(occ: np.ndarray) -> int:
    """Genus of the boundary of a connected solid whose boundary is one surface:
    chi(boundary) = 2 chi(solid) = 2 - 2g."""
    return 1 - cubical_euler(occ)


# -- Sierpinski tetrahedron: the explicit set of small tetrahedra ---------------

BASE = np.array([[1, 1, 1], [-1, -1, 1], [1, -1, -1], [-1, 1, -1]], dtype=float)


def sierpinski_tetrahedra(level: int) -> np.ndarray:
    """(4^level, 4, 3) vertices of the pieces."""
    pieces = [BASE]
    for _ in range(level):
        pieces = [(t + t[i]) / 2 for t in pieces for i in range(4)]
    return np.array(pieces)


def point_triangle_distance(p, a, b, c):
    """Exact distance from points p (N, 3) to triangle abc (Ericson's region tests)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ap @ ab, ap @ ac
    bp = p - b
    d3, d4 = bp @ ab, bp @ ac
    cp = p - c
    d5, d6 = cp @ ab, cp @ ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    closest = np.empty_like(p)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v_in, w_in = vb * denom, vc * denom
        choices = [
            (d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (d6 >= 0) & (d5 <= d6),
            (vc <= 0) & (d1 >= 0) & (d3 <= 0), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
            (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    done = np.zeros(len(p), dtype=bool)
    options = [np.broadcast_to(a, p.shape), np.broadcast_to(b, p.shape), np.broadcast_to(c, p.shape),
               a + t_ab[:, None] * ab, a + t_ac[:, None] * ac, b + t_bc[:, None] * (c - b)]
    for cond, value in zip(choices, options):
        sel = cond & ~done
        closest[sel] = value[sel]
        done |= sel
    rest = ~done
    closest[rest] = (a + v_in[:, None] * ab + w_in[:, None] * ac)[rest]
    return np.linalg.norm(p - closest, axis=1)


def tetra_signed_distance(p, t):
    """Exact signed distance to one tetrahedron with vertices t (4, 3)."""
    faces = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]
    centroid = t.mean(axis=0)
    unsigned = np.min([point_triangle_distance(p, t[i], t[j], t[k]) for i, j, k in faces], axis=0)
    inside = np.ones(len(p), dtype=bool)
    for (i, j, k), opposite in zip(faces, range(4)):
        n = np.cross(t[j] - t[i], t[k] - t[i])
        if n @ (centroid - t[i]) < 0:
            n = -n
        inside &= (p - t[i]) @ n >= 0
    return np.where(inside, -unsigned, unsigned)


def sierpinski_distance(p, level):
    """Exact signed distance to the union of the small tetrahedra (they touch only at points,
    so inside one piece the distance to the union's boundary is that piece's)."""
    return np.min([tetra_signed_distance(p, t) for t in sierpinski_tetrahedra(level)], axis=0)


# -- unions of axis-aligned boxes: exact distances, by brute force ------------------

def box_distance(p, lo, hi):
    """Unsigned distance from points p (N, 3) to each closed box (lo, hi): (N, B)."""
    gap = np.maximum(np.maximum(lo[None] - p[:, None], p[:, None] - hi[None]), 0.0)
    return np.linalg.norm(gap, axis=2)


def cells_signed_distance(p, occupied, lo, size, chunk=2048):
    """Exact signed distance to the union of the occupied cells of a lattice of cubes
    of edge `size` starting at `lo`: outside, the nearest occupied cell; inside, the
    nearest empty cell or the lattice's outside."""
    n = np.array(occupied.shape)
    index = np.argwhere(occupied)
    empty = np.argwhere(~occupied)
    full_lo, empty_lo = lo + index * size, lo + empty * size
    top = lo + n * size
    out = np.empty(len(p))
    for s in range(0, len(p), chunk):
        q = p[s:s + chunk]
        to_solid = box_distance(q, full_lo, full_lo + size).min(axis=1)
        to_outside = np.min(np.concatenate([q - lo, top - q], axis=1), axis=1)
        to_empty = (box_distance(q, empty_lo, empty_lo + size).min(axis=1) if len(empty)
                    else np.full(len(q), np.inf))
        inside = to_solid == 0
        out[s:s + chunk] = np.where(inside, -np.minimum(to_empty, np.maximum(to_outside, 0)), to_solid)
    return out


def menger_signed_distance(p, level, size=2.0):
    """The level-n sponge of edge `size`, from its explicit cubes."""
    n = 3 ** level
    return cells_signed_distance(p, menger_occupancy(level), np.full(3, -size / 2), size / n)


# -- self-intersection: a triangle's edge through another triangle ------------------

def crossing_pairs(verts, faces, cell_size):
    """Pairs (edge's triangle, triangle) where an edge of one triangle passes through the
    interior of another that shares no vertex with it.  Only triangles whose centroids
    lie within two cells of each other are compared (every triangle here is smaller)."""
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces)
    key = np.floor(v[f].mean(axis=1) / cell_size).astype(np.int64)
    buckets = {}
    for t, k in enumerate(map(tuple, key)):
        buckets.setdefault(k, []).append(t)
    first, second = [], []
    offsets = [np.array(o) for o in itertools.product((-2, -1, 0, 1, 2), repeat=3)]
    for k, members in buckets.items():
        near = [t for o in offsets for t in buckets.get(tuple(np.array(k) + o), ())]
        first.extend(np.repeat(members, len(near)))
        second.extend(np.tile(near, len(members)))
    first, second = np.array(first), np.array(second)
    found = []
    for e in range(3):
        a, b = f[first, e], f[first, (e + 1) % 3]
        tri = f[second]
        shares = (tri == a[:, None]).any(1) | (tri == b[:, None]).any(1)
        p, q = v[a], v[b]
        x, y, z = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]

        def vol(a_, b_, c_, d_):
            return np.einsum("ij,ij->i", np.cross(b_ - a_, c_ - a_), d_ - a_)

        sp, sq = vol(x, y, z, p), vol(x, y, z, q)
        s1, s2, s3 = vol(p, q, x, y), vol(p, q, y, z), vol(p, q, z, x)
        tiny = 1e-12 * cell_size ** 3
        proper = ((sp > tiny) & (sq < -tiny)) | ((sp < -tiny) & (sq > tiny))
        proper &= (((s1 > tiny) & (s2 > tiny) & (s3 > tiny)) | ((s1 < -tiny) & (s2 < -tiny) & (s3 < -tiny)))
        hit = proper & ~shares
        found.extend(zip(first[hit], second[hit]))
    return found
