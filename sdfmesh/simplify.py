"""Simplify a triangle mesh within a stated distance, keeping its topology exactly.

The engine merges flat regions: adjacent triangles that lie on one plane (within
the tolerance) become one region; each region's boundary loops, with the
vertices that only continue a straight feature line dropped, are triangulated
again (manifold3d's triangulator).  No vertex ever moves: the output's vertices
are a subset of the input's, so locked vertices (a brick's seam) stay exactly
where they were and `source_vertex` maps every output vertex to its input.

Why this keeps topology: a region is a connected piece of surface that is a
graph over its plane, so it is a disk with holes; it is replaced by a
triangulation of the same boundary loops (the same disk with holes), and every
loop vertex that is dropped is dropped from both regions that share it.  Where
that argument would break, faces are set aside (kept as they are) and only the
regions they were in are formed again: the faces at a vertex where a region's
outline touches itself, or at a locked vertex inside it; the faces of a region
that lie too far from its plane or turn away from it.  A region whose new
triangles fail (wrong count, a flat triangle that cannot be flipped away, or
output edges that do not pair up with their reverses: checked for every pass)
keeps all its faces.

Curved surfaces: each face of a sphere is flat enough to join its neighbours, so
the whole sphere joins up into one region far from any plane.  A region too
curved for the budget by its shape alone is split into caps by its faces'
normals (cubes in normal space), and a cap still too curved is split again with
half the spread (_Regions.split_curved); a face alone in its cap beside a region
joins that region's cap, and neighbouring caps whose union still fits join in pairs
(_Regions.merge_caps), so that caps can run along a tube or a fillet; a cap formed
again after faces were set aside stays inside its cap.  Tens of thousands of caps are triangulated at once
where they can be (quadrilaterals, a fan for a strictly convex loop, batches for
the ear clipper), and a region whose fast triangles turn out unsound is tried
again alone before its faces are set aside.

Speed: half-edge pairing sorts the keys with their index packed into the low
bits (a plain sort, several times faster than argsort); faces on one plane are
joined by comparing rounded plane keys (two integers per face), and only the
remaining edges are tested one by one.  Slivers (faces thinner than the
tolerance, common along a sharp mesher's edges) that join nothing otherwise
join the one neighbour whose plane they lie on.  The regions are the connected
components of a graph of three neighbours per face, searched by scipy without
building a sparse matrix; only the edges not joined can lie between regions.
Long chains of per-face arithmetic run block by block (BLOCK faces), so that
their temporaries stay in cache, and a region's deviation comes from its
highest and lowest corner rather than from a distance per corner.  None of
this changes a single bit of the result.

The bound: every region lies within `dev` of its plane and its boundary chains
move by at most `chain` (the largest distance of a dropped vertex to the segment
that replaces it; a chain may use what both its regions leave), so each output
face lies within 2 dev + chain of the input and the input within that of the
output.  Each output face carries that bound
plus the bound the input face already carried (`face_error`), so passes compose
by the triangle inequality: give the next pass the faces' errors and the same
tolerance, and the total stays below it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import triangle_cross

# Two faces are only joined when their normals agree this well; the region's
# plane fit (below) is what bounds the error, this only keeps regions from
# folding over.
MIN_NORMAL_DOT = 0.5

# A new face folds back onto its neighbour when their normals' dot is below this
# (within about 8 degrees of back to back) and the neighbour lies on its plane to
# within FOLD_NOISE float32 roundings of the largest coordinate: see _folds.
FOLD_DOT = -0.99
FOLD_NOISE = 64

# The normal spread of the caps a curved region is first split into, over
# sqrt(tolerance / extent) (see _normal_bin_size), and how many times caps still too
# curved are split again with half of it (_Regions.split_curved).  Measured on a
# sphere at 256 cells, 0.25 voxel, whole pipeline (bricks, then the seams): spread 2
# with 4 rounds 134,110 triangles from 598,472; starting from 1 radian and halving 8
# times gave more on its bricks (156,180 against 141,240).
CAP_SPREAD = 2.0
SPLIT_ROUNDS = 4
MIN_CAP_SPREAD = 1e-3  # radians; no finer (and the caps' keys stay apart, round by round)
# Rounds of joining neighbouring caps whose union still fits (_Regions.merge_caps); the
# caps they make get keys (MERGED_CAP << 36) + a count, above every split_curved key.
# Measured on the bricks at 256 cells, 0.25 voxel: one round, two, four gave the sphere
# 106,384, 97,346, 90,974 triangles (131,170 without), the rock 331,692, 320,230,
# 308,766 (350,534) for 1.1x, 1.3x, 1.5x its simplifier's CPU.
MERGE_ROUNDS = 2
MERGED_CAP = SPLIT_ROUNDS + 1

# Regions whose polygons go to the ear clipper in one call (_triangulate_batches).
BATCH_REGIONS = 256
# A fan is cut only where every corner turns by at least this (radians): a point on a
# straight side would give the fan a triangle of three points on one line.
CONVEX_TURN = 1e-6


@dataclass
class Simplified:
    """The simplified mesh.

    vertices (V', 3), faces (F', 3): the mesh; every vertex is an input vertex.
    source_vertex (V',): the input index of each output vertex.
    face_error (F',): a bound on the distance between each output face and the
        input surface it replaces (including the input faces' own bounds).
    info: counts and the overall bound ("error_bound").
    """

    vertices: np.ndarray
    faces: np.ndarray
    source_vertex: np.ndarray
    face_error: np.ndarray
    info: dict = field(default_factory=dict)


# Rounds of farthest-vertex chain splitting before every vertex still too far
# from its chain is kept at once (see _keep_vertices).
GREEDY_AFTER = 8

# The share of the tolerance the flat-region pass may use.  Exactly flat faces
# (sharp-feature or voxel meshes: flat to float32 rounding) need almost none of
# it; whatever it leaves goes to the curved pass.
FLAT_SHARE = 0.1


def simplify(vertices, faces, tolerance: float, locked=None, face_error=None,
             curved: bool = False, flat_tolerance: float | None = None,
             seams=None, focus=None) -> Simplified:
    """Simplify a closed (or locked-boundary) oriented manifold mesh within `tolerance`.

    vertices (V, 3) float, faces (F, 3) int, counter-clockwise seen from outside.
    locked (V,) bool: vertices that must be kept (with every edge between two of
        them on the mesh boundary).  Vertices on the boundary of an open mesh are
        always kept, locked or not.
    seams (V,) int: for a brick, which of its faces (bits) each locked vertex lies
        on; no new edge joins two vertices on one face (the neighbour across it,
        simplified alone, could make the same edge: four triangles on it).
    focus (V,) bool: merge only regions with a face at one of these vertices, as
        first formed (pieces of them formed again later may merge too), for the
        whole mesh's pass after its bricks': only regions at the seams, which the
        bricks kept, can gain; the others were merged, or set aside, already.
    face_error (F,) float: the distance bound each input face already carries
        (from an earlier pass); the output's bound includes it.
    curved: after merging flat regions, let manifold3d's simplifier (edge
        collapse within the tolerance left) reduce curved parts too.  It runs
        only on a closed mesh with nothing locked, and its result is kept only
        if the genus and the number of parts, counted here, are unchanged and no
        triangle has zero area.  Off by default: its distance is NOT a proven
        bound (measured: 0.066 against simplify(0.03) on the rock, 0.0113
        against 0.01 on a torus), so error_bound is then only its promise.
    flat_tolerance: the total error a merged flat region may reach (including
        its faces' face_error); default FLAT_SHARE * tolerance, or the whole
        tolerance when curved is False and nothing later will use the rest.
        Use the same value for every pass of a brick-then-whole pipeline.
    """
    verts, tris, locked, face_error, seams, focus = _check_arguments(
        vertices, faces, tolerance, locked, face_error, seams, focus)
    if flat_tolerance is None:
        flat_tolerance = tolerance * (FLAT_SHARE if curved else 1.0)
    # Work on the vertices the faces use (a brick's faces may index a whole
    # mesh's vertex array), so that every key and per-vertex array stays small;
    # the flat pass relies on every vertex being used.
    used = np.zeros(len(verts), bool)
    used[tris.ravel()] = True
    source = None
    if not used.all():
        source = np.flatnonzero(used)
        renumber = np.cumsum(used) - 1
        verts, tris, locked = verts[source], np.take(renumber, tris), locked[source]
        seams = None if seams is None else seams[source]
        focus = None if focus is None else focus[source]
    flat = _merge_flat(verts, tris, min(flat_tolerance, tolerance), locked, face_error, seams,
                       focus)
    if source is not None:
        flat.faces = np.take(source, flat.faces)
    out = _compact(vertices, flat.faces, flat.face_error)
    out.info.update(flat.info, input_triangles=int(len(tris)), tolerance=float(tolerance),
                    flat_triangles=int(len(out.faces)))
    if curved:
        out = _curved_pass(vertices, out, tolerance, bool(locked.any()))
    out.info["output_triangles"] = int(len(out.faces))
    out.info["error_bound"] = float(out.face_error.max(initial=0.0))
    return out


def _merge_flat(verts, tris, tolerance, locked, face_error, seams=None,
                focus=None) -> "_PassResult":
    """The flat-region pass, repeated until no region it tries turns out unsuitable.

    Everything that does not depend on which faces are set aside (topology,
    face geometry, which neighbours are flat enough to join) is computed once;
    a repeated attempt only redoes the regions.
    """
    if len(tris) == 0:
        return _PassResult(tris, face_error, np.empty(0, np.int64), {"attempts": 0})
    topo = _Topology(tris, len(verts))
    geometry = _FaceGeometry(verts, tris)
    keep_faces = (geometry.area <= 0) | (face_error > tolerance)  # nothing to spare there
    locked = locked | topo.boundary_vertex
    # Half the budget for the chains, the rest (over two) for the planes; what
    # earlier passes used is taken off first.
    chain_tol = max(tolerance - float(face_error.max(initial=0.0)), 0.0) / 2.0
    joinable = _joinable(topo, geometry, tolerance, chain_tol, face_error)
    cap_spread = _normal_bin_size(tolerance, geometry)
    attempt = 0
    while True:  # each failed attempt keeps more faces as they are, so this ends
        attempt += 1
        result = _merge_pass(verts, tris, topo, geometry, joinable, tolerance, chain_tol,
                             locked, face_error, keep_faces, cap_spread, seams, focus)
        if not result.failed_faces.size:
            break
        if keep_faces[result.failed_faces].all():
            raise RuntimeError("simplify: a failed region was not set aside (a bug)")
        keep_faces[result.failed_faces] = True
    result.info["attempts"] = attempt
    return result


def _curved_pass(vertices, flat: "Simplified", tolerance, any_locked) -> "Simplified":
    """manifold3d's simplifier on what the flat pass left, if it keeps the topology."""
    budget = tolerance - float(flat.face_error.max(initial=0.0))
    why = ("locked vertices" if any_locked else "no tolerance left" if budget <= 0
           else "the mesh is not closed" if not _is_closed(flat.faces, len(flat.vertices))
           else None)
    if why:
        flat.info["curved_pass"] = f"skipped: {why}"
        return flat
    import manifold3d

    n = len(flat.vertices)
    positions = np.ascontiguousarray(flat.vertices, dtype=np.float32)
    mesh = manifold3d.Mesh(vert_properties=positions, tri_verts=flat.faces.astype(np.uint32))
    solid = manifold3d.Manifold(mesh)
    if solid.status() != manifold3d.Error.NoError or solid.num_tri() != len(flat.faces):
        flat.info["curved_pass"] = f"skipped: manifold3d rejects the mesh ({solid.status()})"
        return flat
    result = solid.simplify(budget).to_mesh()
    # Its vertices are a subset of ours, bit for bit: find each one by its position.
    index = _find_positions(positions, np.asarray(result.vert_properties)[:, :3])
    if index is None:
        flat.info["curved_pass"] = "rejected: manifold3d moved or invented vertices"
        return flat
    faces = index[np.asarray(result.tri_verts, dtype=np.int64)]
    problem = _topology_changed(flat.faces, faces, n, flat.vertices)
    if problem:
        flat.info["curved_pass"] = f"rejected: {problem}"
        return flat
    error = np.full(len(faces), flat.face_error.max(initial=0.0) + budget)
    out = _compact(flat.vertices, faces, error)
    out.source_vertex = flat.source_vertex[out.source_vertex]
    out.info = dict(flat.info, curved_pass=f"manifold3d simplify({budget:.6g})")
    return out


def _find_positions(positions, wanted):
    """Index into positions (float32, distinct rows) of each row of wanted, or None."""
    wanted = np.ascontiguousarray(wanted, dtype=np.float32)
    key = positions.view(np.dtype((np.void, 12))).ravel()
    want = wanted.view(np.dtype((np.void, 12))).ravel()
    order = np.argsort(key)
    found = np.minimum(np.searchsorted(key[order], want), len(order) - 1)
    index = order[found]
    return index if np.array_equal(key[index], want) else None


def _is_closed(faces, n_vertices):
    try:
        twin = _twins(faces, n_vertices)
    except ValueError:
        return False
    return bool(np.all(twin >= 0))


def _topology_changed(before, after, n_vertices, vertices):
    """Why `after` is not the same closed surface type as `before`, or None."""
    if not _is_closed(after, n_vertices):
        return "not a closed oriented manifold"
    if _euler_and_parts(before, n_vertices) != _euler_and_parts(after, n_vertices):
        return "the genus or the number of parts changed"
    verts = np.asarray(vertices, np.float64)
    if np.any(_FaceGeometry(verts, after.astype(np.int64)).area <= 0):
        return "zero-area triangles"
    return None


def _euler_and_parts(faces, n_vertices):
    """(Euler characteristic, parts) of a closed mesh, counted from its faces."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    used = np.unique(faces)
    a, b = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    graph = sparse.csr_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n_vertices,) * 2)
    parts = connected_components(graph, directed=False)[0] - (n_vertices - len(used))
    return len(used) - len(a) // 2 + len(faces), int(parts)


def _check_arguments(vertices, faces, tolerance, locked, face_error, seams=None, focus=None):
    verts = np.asarray(vertices, dtype=np.float64)
    tris = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {verts.shape}")
    if tris.ndim != 2 or tris.shape[1] != 3 or (tris.size and not np.issubdtype(tris.dtype,
                                                                                np.integer)):
        raise ValueError(f"faces must be integers of shape (F, 3), got {tris.dtype} {tris.shape}")
    tris = tris.astype(np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= len(verts)):
        raise ValueError("faces refer to vertices that do not exist")
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite distance >= 0, got {tolerance}")
    locked = (np.zeros(len(verts), bool) if locked is None
              else np.asarray(locked, dtype=bool).copy())
    if locked.shape != (len(verts),):
        raise ValueError(f"locked must have shape ({len(verts)},), got {locked.shape}")
    face_error = (np.zeros(len(tris)) if face_error is None
                  else np.asarray(face_error, dtype=np.float64))
    if face_error.shape != (len(tris),):
        raise ValueError(f"face_error must have shape ({len(tris)},), got {face_error.shape}")
    if seams is not None:
        seams = np.asarray(seams)
        if seams.shape != (len(verts),) or not np.issubdtype(seams.dtype, np.integer):
            raise ValueError(f"seams must be integers of shape ({len(verts)},), got "
                             f"{seams.dtype} {seams.shape}")
    if focus is not None:
        focus = np.asarray(focus, dtype=bool)
        if focus.shape != (len(verts),):
            raise ValueError(f"focus must have shape ({len(verts)},), got {focus.shape}")
    return verts, tris, locked, face_error, seams, focus


# Faces (or pairs) per block where a chain of per-face arithmetic runs block
# by block: its temporaries then stay in the core's cache, where whole-array
# passes would stream each one through memory.  Each face's result is the same
# either way.
BLOCK = 1 << 14


def _blocks(n):
    return (slice(lo, lo + BLOCK) for lo in range(0, n, BLOCK))


def _sort_with_order(key):
    """(sorted key, order) of a non-negative int64 key.

    A sort of the key with the index packed into its low bits is several times
    faster than argsort; keys too large for that fall back to argsort.
    """
    m = len(key)
    bits = max(int(m - 1).bit_length(), 1)
    if m and int(key.max()) < (1 << (62 - bits)):
        packed = key << bits
        packed |= np.arange(m, dtype=np.int64)
        packed.sort()
        return packed >> bits, packed & ((1 << bits) - 1)
    order = np.argsort(key, kind="stable")
    return key[order], order


class _Topology:
    """Half-edges (3 f + corner, from corner to the next one), their twins and pairs.

    pair_a < pair_b: the two half-edges of each interior edge, in the order of
    the edges' keys; open: the half-edges without a twin, in index order.
    """

    def __init__(self, tris: np.ndarray, n_vertices: int):
        self.start = tris.ravel()
        self.pair_a, self.pair_b, self.open = _pairs(tris, n_vertices)
        self.pair_face_a, self.pair_face_b = self.pair_a // 3, self.pair_b // 3
        self.boundary_vertex = np.zeros(n_vertices, bool)
        self.boundary_vertex[self.start[self.open]] = True
        self.boundary_vertex[self.end_of(self.open)] = True

    def end_of(self, half_edges):
        """Where the half-edges end: where the next one of their face starts."""
        return self.start[half_edges + _NEXT_STEP[half_edges % 3]]


_NEXT_STEP = np.array([1, 1, -2])


def _next_corners(tris):
    """tris[:, [1, 2, 0]], by two slice copies (a fancy index is several times slower)."""
    out = np.empty_like(tris)
    out[:, :2] = tris[:, 1:]
    out[:, 2] = tris[:, 0]
    return out


def _pairs(tris, n_vertices):
    """(a, b, open): the half-edges that are each other's twins (a < b, in the
    order of their edges' keys), and those that have none (in index order).

    An edge with more than two half-edges, or two that run the same way, is not
    an oriented manifold edge: refuse it rather than simplify nonsense.
    """
    key, shift = _half_edge_keys(tris, n_vertices)
    if shift:  # each key holds its half-edge in the low bits: a plain sort
        key.sort()
        order = None
    else:
        order = np.argsort(key, kind="stable")
        key = key[order]
    # Two half-edges of one edge sort next to each other and differ in the
    # direction bit alone; the same bit too: two that run the same way.
    step = key[1:] ^ key[:-1]
    same_edge = step < (2 << shift)
    if np.any(same_edge[1:] & same_edge[:-1]):
        raise ValueError("the mesh has edges shared by more than two triangles")
    if np.any(step < (1 << shift)):
        raise ValueError("the mesh is not consistently oriented")
    lone = np.ones(len(key), bool)
    lone[:-1] = ~same_edge
    lone[1:] &= ~same_edge

    def half_edges(positions):  # (an index array, then take: a boolean mask is slower)
        if order is not None:
            return np.take(order, positions)
        out = np.take(key, positions)
        out &= (1 << shift) - 1
        return out

    first = np.flatnonzero(same_edge)
    forward, backward = half_edges(first), half_edges(first + 1)
    return (np.minimum(forward, backward), np.maximum(forward, backward),
            np.sort(half_edges(np.flatnonzero(lone))))


def _half_edge_keys(tris, n_vertices):
    """(key, shift): per half-edge (lo, hi) as 2 (lo V + hi), plus 1 if it runs
    from hi to lo, shifted left by `shift` bits that hold the half-edge's
    index (shift 0: the key and the index do not fit in one int64 together).

    Built block by block from the faces (the temporaries stay in cache).
    """
    m = 3 * len(tris)
    shift = _index_bits(m, n_vertices)
    key = np.empty(m, np.int64)
    for part in _blocks(len(tris)):
        start = tris[part]
        end = _next_corners(start)
        lo = 3 * part.start
        out = key[lo:lo + 3 * len(start)].reshape(-1, 3)
        np.minimum(start, end, out=out)
        out *= np.int64(2 * n_vertices)
        hi = np.maximum(start, end, dtype=np.int64)
        hi *= 2
        out += hi
        out += start > end
        if shift:
            out <<= shift
            out += np.arange(lo, lo + out.size).reshape(-1, 3)
    return key, shift


def _index_bits(m, n_vertices):
    """Bits for m half-edge indices below the keys of _half_edge_keys (< 2 V^2),
    0 if both do not fit in 62 bits."""
    bits = max(int(m - 1).bit_length(), 1)
    return bits if 2 * int(n_vertices) ** 2 < 1 << (62 - bits) else 0


def _twins(faces, n_vertices):
    """The opposite half-edge of each half-edge, -1 on the boundary."""
    a, b, _ = _pairs(faces, n_vertices)
    twin = np.full(3 * len(faces), -1, dtype=np.int64)
    twin[a], twin[b] = b, a
    return twin


class _FaceGeometry:
    """Per face, coordinate-major (3, F): cross (the edges' cross product) and
    normal; per face: area and offset (the normal's dot with the first corner).
    columns: the vertices, coordinate-major (3, V).
    """

    def __init__(self, verts, tris):
        self.columns = np.ascontiguousarray(verts.T)
        self._tris = tris
        n = len(tris)
        self.cross, self.normal = np.empty((3, n)), np.empty((3, n))
        self.area, self.offset = np.empty(n), np.empty(n)
        for part in _blocks(n):
            self._compute(part)
        self._area_moment = None

    def area_moment(self):
        """Per face, coordinate-major (3, F): its area times its centroid (computed once)."""
        if self._area_moment is None:
            self._area_moment = self.area * (self.corners(slice(None)).sum(axis=1) / 3.0)
        return self._area_moment

    def corners(self, faces):
        """(3 coords, 3 corners, faces) of the given faces (an index array or a slice)."""
        return np.take(self.columns, self._tris[faces].T, axis=1)

    def _compute(self, part):
        corners = self.corners(part)
        e1 = corners[:, 1] - corners[:, 0]
        e2 = corners[:, 2] - corners[:, 0]
        cross = self.cross[:, part]
        np.multiply(e1[1], e2[2], out=cross[0])
        cross[0] -= e1[2] * e2[1]
        np.multiply(e1[2], e2[0], out=cross[1])
        cross[1] -= e1[0] * e2[2]
        np.multiply(e1[0], e2[1], out=cross[2])
        cross[2] -= e1[1] * e2[0]
        double_area = np.sqrt(np.einsum("kf,kf->f", cross, cross))
        np.multiply(0.5, double_area, out=self.area[part])
        normal = self.normal[:, part]
        np.divide(cross, np.where(double_area > 0, double_area, 1.0), out=normal)
        self.offset[part] = np.einsum("kf,kf->f", normal, corners[:, 0])


@dataclass
class _Joins:
    """Which neighbouring faces may share a region.

    neighbour: per half-edge, the face across it where the two may, its own
    face elsewhere (three neighbours per face: a graph for _components).
    apart: the pairs (indices into topo.pair_*) that may not, ascending.
    """

    neighbour: np.ndarray
    apart: np.ndarray


def _joinable(topo, geometry, tolerance, chain_tol, face_error) -> _Joins:
    """The pairs of faces across an edge that may share a region.

    The normals must agree (MIN_NORMAL_DOT) and the apex of each face must lie
    near the other's plane: a cheap local test of flatness, so that a curved
    surface does not become one huge region that the plane fit must then reject.

    Most edges of a flat-dominated mesh join two faces of one plane; those are
    found first by comparing rounded planes (two integers per face), which
    bounds the apex distance without looking at the apexes; only the other
    edges are tested one by one.
    """
    fa, fb = topo.pair_face_a, topo.pair_face_b
    if np.ptp(face_error) == 0:
        limit = (tolerance - float(face_error[0]) - chain_tol) / 2.0
    else:
        limit = (tolerance - np.maximum(face_error[fa], face_error[fb]) - chain_tol) / 2.0
    keys = _plane_keys(geometry, float(np.min(limit)))
    rest = np.arange(len(fa)) if keys is None else np.flatnonzero(~_same_keys(fa, fb, *keys))
    rest_limit = limit if np.ndim(limit) == 0 else limit[rest]
    test = _PairTest(topo, geometry, rest, rest_limit)
    apart = rest[~test.ok]
    neighbour = _neighbours(topo)  # every pair joined, then those apart undone
    neighbour[topo.pair_a[apart]] = topo.pair_face_a[apart]
    neighbour[topo.pair_b[apart]] = topo.pair_face_b[apart]
    joins = _Joins(neighbour, apart)
    _join_slivers(topo, geometry, test, joins, float(np.min(limit)))
    return joins


def _same_keys(fa, fb, direction, offset):
    """Whether faces fa and fb have the same plane keys (pair by pair, in blocks)."""
    same = np.empty(len(fa), bool)
    for part in _blocks(len(fa)):
        a, b = fa[part], fb[part]
        np.equal(np.take(direction, a), np.take(direction, b), out=same[part])
        same[part] &= np.take(offset, a) == np.take(offset, b)
    return same


def _neighbours(topo):
    """The face across each half-edge, its own face at an open one."""
    neighbour = np.empty(len(topo.start), np.int32)  # scipy's index type (see _components)
    neighbour[topo.pair_a] = topo.pair_face_b
    neighbour[topo.pair_b] = topo.pair_face_a
    neighbour[topo.open] = topo.open // 3
    return neighbour


def _plane_keys(geometry, limit):
    """Two integers per face, equal for faces whose planes are close enough to join.

    Each normal component is rounded to a multiple of dn, the plane's offset to
    a multiple of dd.  Two faces with equal keys have normals within sqrt(3) dn
    and offsets within dd, so a point p of one face lies within
    sqrt(3) dn |p| + dd of the other's plane (plus rounding), which dn and dd
    keep below limit / 2; their normals then also agree far better than
    MIN_NORMAL_DOT.  None when limit leaves no room or the keys do not fit.
    """
    radius = float(np.abs(geometry.columns).max(initial=0.0)) * np.sqrt(3.0)
    if not limit > 0 or radius == 0:
        return None
    dn = 2.0 ** np.floor(np.log2(limit / (4.0 * np.sqrt(3.0) * radius)))
    dd = limit / 4.0
    steps = int(np.ceil(1.0 / dn)) + 1  # rounded components lie in [-steps, steps]
    bits = (2 * steps + 1).bit_length()
    if 3 * bits > 62 or radius / dd > 2.0 ** 60:
        return None
    per_dn = 1.0 / dn  # a power of two: the product is the quotient, bit for bit
    n = len(geometry.area)
    direction, offset = np.empty(n, np.int64), np.empty(n, np.int64)
    for part in _blocks(n):
        rounded = np.rint(geometry.normal[:, part] * per_dn).astype(np.int64)
        rounded += steps
        key = direction[part]
        np.left_shift(rounded[0], 2 * bits, out=key)
        key |= rounded[1] << bits
        key |= rounded[2]
        offset[part] = np.rint(geometry.offset[part] / dd).astype(np.int64)
    flat = np.flatnonzero(geometry.area <= 0)  # no plane: give each its own key
    direction[flat] = -1 - flat
    return direction, offset


class _PairTest:
    """The full test of the given pairs (indices into topo.pair_*): ok where
    the normals agree and each face's apex lies near the other's plane."""

    def __init__(self, topo, geometry, pairs, limit):
        self.pairs = pairs
        self.fa, self.fb = fa, fb = topo.pair_face_a[pairs], topo.pair_face_b[pairs]
        normal_a = np.take(geometry.normal, fa, axis=1)
        normal_b = np.take(geometry.normal, fb, axis=1)
        self.dot = np.einsum("kp,kp->p", normal_a, normal_b)
        columns = geometry.columns
        apex_b = np.take(columns, _apex(topo, topo.pair_b[pairs], fb), axis=1)
        distance_a = np.einsum("kp,kp->p", normal_a, apex_b) - geometry.offset[fa]
        self.near_a = np.abs(distance_a) <= limit  # b's apex near a's plane
        apex_a = np.take(columns, _apex(topo, topo.pair_a[pairs], fa), axis=1)
        distance_b = np.einsum("kp,kp->p", normal_b, apex_a) - geometry.offset[fb]
        self.near_b = np.abs(distance_b) <= limit
        self.ok = (self.dot >= MIN_NORMAL_DOT) & self.near_a & self.near_b


def _apex(topo, half_edges, faces):
    """The vertex of each face that its half-edge does not touch (where the one before starts)."""
    corner = half_edges - 3 * faces
    return topo.start[3 * faces + _PREVIOUS_CORNER[corner]]


_PREVIOUS_CORNER = np.array([2, 0, 1])


def _join_slivers(topo, geometry, test, joins, limit):
    """Join each sliver that joins nothing else to one neighbour (in joins).

    A sliver (a face whose apex lies within the limit of its long edge) has no
    trustworthy normal; it cannot pass the two-way test with a big face at an
    angle, yet lies on that face's plane.  A sliver that joins no neighbour
    otherwise (by plane key or by the full test) joins instead the one
    neighbour whose plane its apex lies near and whose normal it agrees with
    best (dot > 0): one join each, so slivers never bridge two planes.  Its
    region then asks it only to face the same way (geometry.sliver).
    """
    fa, fb, ok, dot = test.fa, test.fb, test.ok, test.dot
    neighbour = joins.neighbour
    failed = np.flatnonzero(~ok)
    faces = np.unique(np.concatenate([fa[failed], fb[failed]]))
    joined_elsewhere = (neighbour.reshape(-1, 3)[faces] != faces[:, None]).any(axis=1)
    faces = faces[~joined_elsewhere]
    sliver = np.zeros(len(geometry.area), bool)
    sliver[faces] = _is_sliver(geometry, faces, limit)
    sliver_a, sliver_b = sliver[fa], sliver[fb]
    # Candidate joins of a sliver s into its neighbour o: (s, o, dot).
    s_a = sliver_a & test.near_b & (dot > 0)  # a's apex near b's plane
    s_b = sliver_b & test.near_a & (dot > 0)
    child = np.concatenate([fa[s_a], fb[s_b]])
    join = np.concatenate([test.pairs[s_a], test.pairs[s_b]])
    score = np.concatenate([dot[s_a], dot[s_b]])
    order = np.lexsort((-score, child))
    first = np.ones(len(order), bool)
    first[1:] = child[order][1:] != child[order][:-1]
    child, join = child[order][first], join[order][first]
    geometry.sliver = np.zeros(len(geometry.area), bool)
    geometry.sliver[child] = True
    neighbour[topo.pair_a[join]] = topo.pair_face_b[join]
    neighbour[topo.pair_b[join]] = topo.pair_face_a[join]
    joins.apart = np.setdiff1d(joins.apart, join)


def _is_sliver(geometry, faces, limit):
    """Whether each face's height over its longest edge is within limit."""
    corners = geometry.corners(faces)
    longest = np.zeros(len(faces))
    for i in range(3):
        edge = corners[:, (i + 1) % 3] - corners[:, i]
        np.maximum(longest, np.einsum("kf,kf->f", edge, edge), out=longest)
    height = 2.0 * geometry.area[faces] / np.sqrt(np.where(longest > 0, longest, 1.0))
    return (geometry.area[faces] > 0) & (height <= limit)


@dataclass
class _PassResult:
    faces: np.ndarray
    face_error: np.ndarray
    failed_faces: np.ndarray
    info: dict


def _merge_pass(verts, tris, topo, geometry, joinable, tolerance, chain_tol, locked,
                face_error, keep_faces, cap_spread, seams=None, focus=None) -> _PassResult:
    """One attempt: regions, their boundary chains, dropped vertices, new triangles.

    Faces that make a region unsuitable (too far from its plane, or where its
    boundary is pinched) are set aside and only the regions they were in are
    formed again.
    """
    regions = _Regions(joinable, geometry, tolerance - chain_tol, face_error, keep_faces)
    regions.split_curved(cap_spread)
    if focus is not None:
        regions.set_aside_unfocused(focus[tris].any(axis=1))
    regions.merge_caps()
    for _ in range(len(tris) + 1):  # each round sets at least one more face aside
        if regions.bad_faces.size:
            regions.set_aside(regions.bad_faces)
            continue
        boundary = _RegionBoundary(topo, regions, locked)
        if not boundary.pinched_faces.size:
            break
        regions.set_aside(boundary.pinched_faces)
    else:
        raise RuntimeError("simplify: regions did not settle (a bug)")
    # A chain may use what both its regions leave (at least chain_tol).
    slack = tolerance - regions.in_error - 2.0 * np.maximum(regions.deviation, 0.0)
    slack -= 4.0 * np.finfo(float).eps * tolerance  # so that the sums below stay <= tolerance
    chain_limit = np.full(len(verts), np.inf)
    np.minimum.at(chain_limit, boundary.start, slack[boundary.region_of])
    kept, chain_dev, chains = _keep_vertices(verts, boundary, chain_limit)
    loops = _Loops(boundary, chains)
    new_faces, new_error, failed = _triangulate_regions(verts, tris, topo, regions, loops,
                                                         chain_dev, face_error, seams)
    if failed.size:
        return _PassResult(tris, face_error, failed, {})
    info = {"regions": int(regions.merged.sum()),
            "dropped_chain_vertices": int(np.count_nonzero(boundary.chain_vertex & ~kept)),
            "error_bound": float(new_error.max(initial=0.0))}
    return _PassResult(new_faces, new_error, np.empty(0, np.int64), info)


def _normal_bin_size(tolerance, geometry):
    """The normal spread of the caps a curved region is first split into
    (_Regions.split_curved, which halves it for caps still too curved).

    A cap of spread theta on a surface of radius R is about R theta across and
    R theta^2 / 8 from its plane; R is often about the mesh's extent D, so theta =
    CAP_SPREAD sqrt(tolerance / D) starts the caps near the budget.  A brick's
    extent is smaller than the surface's radius can be, hence the halving rounds.
    """
    extent = float(np.linalg.norm(np.ptp(geometry.columns, axis=1))) if geometry.columns.size else 0.0
    return CAP_SPREAD * np.sqrt(tolerance / extent) if extent > 0 else 1.0


def _mutual_best(pairs, score, count):
    """Indices of the pairs (a, b) that are each of their regions' lowest-scoring pair."""
    side_of = np.concatenate([pairs[:, 0], pairs[:, 1]])
    index = np.concatenate([np.arange(len(pairs))] * 2)
    # Ties go to the first pair (lowest index), the same for both of its regions, so
    # the lowest-scoring pair of all is always mutual.
    order = np.lexsort((index, np.concatenate([score, score]), side_of))
    first = np.ones(len(order), bool)
    first[1:] = side_of[order[1:]] != side_of[order[:-1]]
    best = np.full(count, -1)
    best[side_of[order[first]]] = index[order[first]]
    p = np.arange(len(pairs))
    return p[(best[pairs[:, 0]] == p) & (best[pairs[:, 1]] == p)]


def _components(graph):
    """Connected components of the faces, graph[3 f + k] (k < 3) being neighbours
    of face f (or f itself): (count, int64 labels).  The graph is already in CSR
    form (three entries a face) and symmetric (faces join in pairs), so its strong
    components are its components: scipy finds those without the transpose it
    builds for an undirected search (the simplifier 9% faster on the 512 sponge's
    bricks, the same labels)."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    n = len(graph) // 3
    indptr = np.arange(0, len(graph) + 1, 3, dtype=np.int32)
    matrix = sparse.csr_matrix((np.ones(len(graph)), graph, indptr), shape=(n, n))
    count, labels = connected_components(matrix, directed=True, connection="strong")
    return int(count), labels.astype(np.int64)  # (int32 * int64 scalar stays int32 in NumPy 1)


class _Regions:
    """Connected sets of faces on one plane: label per face, plane and error per region.

    A region may use in_error + 2 deviation <= budget (the tolerance less what
    the chains are promised).
    """

    def __init__(self, joins, geometry, budget, face_error, keep_faces):
        graph = joins.neighbour
        if keep_faces.any():  # a kept face joins nothing
            own = np.repeat(np.arange(len(keep_faces), dtype=graph.dtype), 3)
            graph = np.where(keep_faces[graph] | keep_faces[own], own, graph)
        self._joins, self._geometry, self._face_error = joins, geometry, face_error
        self._budget, self._keep = budget, keep_faces
        self._cap = None  # per face, the cap split_curved put it in (0: none)
        self._merged_keys = 0  # caps made by merge_caps so far
        self.count, self.label = _components(graph)
        (self.size, self.normal, self.deviation, self.turned, self.in_error, self._offset,
         self._high, self._low, self._face_dot) = _fit_planes(self.label, self.count, geometry,
                                                              face_error, None)
        self._find_bad()

    @property
    def merged(self):
        return self.size >= 2  # per region: a single face keeps itself

    def _bad_regions(self):
        """Merged regions too far from their plane for the budget, or turned."""
        return self.merged & ((self.in_error + 2.0 * self.deviation > self._budget) | self.turned)

    def _curved_regions(self):
        """Merged regions too far from their plane for the budget by their shape alone
        (not by the error their faces carry: setting those faces aside is what helps)."""
        return self.merged & (2.0 * self.deviation > self._budget)

    def _find_bad(self):
        bad_region = self._bad_regions()
        self.bad_faces = np.empty(0, np.int64)
        if bad_region.any():
            # Its faces that break the budget alone (too far from the plane, or
            # turned away from it), or whose own error leaves no room for the
            # region's deviation; a bad region always has one (its farthest or
            # most turned face, or the one that carries its in_error).
            faces = np.flatnonzero(bad_region[self.label])
            error = self._face_error if np.ndim(self._face_error) == 0 else \
                self._face_error[faces]
            worst = ((error + 2.0 * self._face_distance(faces) > self._budget)
                     | (error + 2.0 * self.deviation[self.label[faces]] > self._budget)
                     | (self._face_dot[faces] < MIN_NORMAL_DOT))
            self.bad_faces = faces[worst]

    def pairs_apart(self, topo):
        """The pairs (indices into topo.pair_*) whose faces lie in different
        regions, ascending.  Only pairs not joined can, and pairs at a kept face or
        at a face of a cap (joined pairs there may now lie in two caps)."""
        pairs = self._joins.apart
        loose = self._keep if self._cap is None else self._keep | (self._cap != 0)
        if loose.any():
            at_loose = np.flatnonzero(loose[topo.pair_face_a] | loose[topo.pair_face_b])
            pairs = np.union1d(pairs, at_loose)
        label = self.label
        return pairs[label[topo.pair_face_a[pairs]] != label[topo.pair_face_b[pairs]]]

    def _face_distance(self, faces):
        """The largest distance of each face's corners to its region's plane."""
        offset = self._offset[self.label[faces]]
        return np.maximum(self._high[faces] - offset, offset - self._low[faces])

    def set_aside(self, faces):
        """Keep these faces as they are (in keep_faces) and form again the regions
        they were in."""
        keep_faces = self._keep
        if keep_faces[faces].all():
            raise RuntimeError("simplify: a face to set aside already was (a bug)")
        keep_faces[faces] = True
        self._form_again(self.label[faces])

    def set_aside_unfocused(self, touches):
        """Set aside the merged regions none of whose faces touches (per face)."""
        near = np.zeros(self.count, bool)
        near[self.label[touches]] = True
        far = np.flatnonzero(self.merged[self.label] & ~near[self.label])
        if far.size:
            self.set_aside(far)

    def split_curved(self, theta: float):
        """Split the regions that are too curved for the budget (_curved_regions) by
        their faces' normals (cubes of side theta in normal space), before any face
        is set aside.

        A curved surface's faces are each flat enough to join their neighbours, so
        the whole surface becomes one region, far from any plane; its faces would
        all be set aside, one ring after another.  Split by normal, it becomes
        caps of at most theta's spread.  Caps still too far from their plane are
        split again with half the spread, up to SPLIT_ROUNDS times (a cap's
        distance from its plane goes with the square of its spread, so each
        round divides it by about 4).  Regions flat enough (every flat one, and
        those that are bad only by their faces' own error) are not touched.
        """
        cap = np.zeros(len(self.label), np.int64)
        for round_ in range(1, SPLIT_ROUNDS + 1):
            bad = self._curved_regions()
            if not bad.any() or not theta >= MIN_CAP_SPREAD:  # (a zero tolerance: none)
                break
            faces = np.flatnonzero(bad[self.label])
            bins = np.rint(self._geometry.normal[:, faces] / theta).astype(np.int64)
            span = int(np.ceil(1.0 / theta)) + 1  # |bin| <= span <= 1001: under 2^33 keys a round
            cap[faces] = (round_ << 36) + ((bins[0] + span) * (2 * span + 1) + bins[1] + span) * (
                2 * span + 1) + bins[2] + span
            self._cap = cap
            self._form_again(np.flatnonzero(bad))
            self._adopt_lone_faces()
            theta /= 2.0

    def merge_caps(self, rounds=MERGE_ROUNDS):
        """Join neighbouring caps whose union still fits the budget: each cap with the
        neighbour whose union lies closest to its plane, where that choice is mutual.

        Caps are cubes in normal space, so they are as wide as the surface's sharper
        curvature allows in every direction: on a torus's tube, a cylinder or a
        fillet, a cap could run much farther along the flatter direction.  Joining
        pairs of caps, round after round, lets them (the torus at 256 cells: 144,452
        triangles instead of 165,630).
        """
        if self._cap is None:
            return
        for _ in range(rounds):
            pairs = self._cap_pairs()
            if not len(pairs):
                return
            deviation, fits = self._union_fit(pairs)
            pairs, deviation = pairs[fits], deviation[fits]
            if not len(pairs):
                return
            chosen = _mutual_best(pairs, deviation, self.count)
            if not len(chosen):
                return
            a, b = pairs[chosen, 0], pairs[chosen, 1]
            # Each union gets a key of its own: with a's key it could join a third
            # region of that key beside it, formed again in the same call.
            union = np.full(self.count, -1, np.int64)
            union[a] = union[b] = np.arange(len(a))
            faces = np.flatnonzero(union[self.label] >= 0)
            self._cap[faces] = (MERGED_CAP << 36) + self._merged_keys + union[self.label[faces]]
            self._merged_keys += len(a)
            self._form_again(np.concatenate([a, b]))

    def _cap_pairs(self):
        """(P, 2) distinct pairs (a < b) of merged, sound regions of caps that share a
        joinable edge."""
        neighbour = self._joins.neighbour
        own = np.repeat(np.arange(len(self.label)), 3)
        la, lb = self.label[own], self.label[neighbour]
        good = self.merged & ~self._bad_regions()
        use = (la != lb) & good[la] & good[lb] & (self._cap[own] != 0) & (self._cap[neighbour] != 0)
        use &= ~self._keep[own] & ~self._keep[neighbour]
        low, high = np.minimum(la[use], lb[use]), np.maximum(la[use], lb[use])
        key = np.unique(low.astype(np.int64) * self.count + high)
        return np.stack([key // self.count, key % self.count], axis=1)

    def _union_fit(self, pairs):
        """Each pair's union: its distance from its plane (through the faces' area-weighted
        centroid, normal to their summed cross products, as _fit_planes fits), and whether
        it fits the budget with no face turned away (judged from each region's own
        spread of normals: conservative, except that a sliver, which need only face the
        same way, counts as aligned).  The union is fitted again when it is formed, so
        this only chooses."""
        geometry, label, count = self._geometry, self.label, self.count
        cross = np.stack([np.bincount(label, geometry.cross[k], count) for k in range(3)])
        normal = cross[:, pairs[:, 0]] + cross[:, pairs[:, 1]]
        normal /= np.maximum(np.sqrt(np.einsum("kp,kp->p", normal, normal)), 1e-300)
        # The plane's offset: the normal's dot with the area-weighted sum of centroids.
        moment = np.stack([np.bincount(label, geometry.area_moment()[k], count) for k in range(3)])
        area = np.bincount(label, geometry.area, count)
        offset = np.einsum("kp,kp->p", normal, moment[:, pairs[:, 0]] + moment[:, pairs[:, 1]])
        offset /= np.maximum(area[pairs[:, 0]] + area[pairs[:, 1]], 1e-300)
        # The highest and lowest corner along the normal, over each region's vertices:
        # for pair p, the vertices of a, then of b (segments 2p and 2p + 1).
        region, vertex = self._region_vertices()
        start = np.searchsorted(region, np.arange(count + 1))
        rows, segment, first = _polygon_rows(start[pairs].ravel(), start[pairs + 1].ravel())
        height = np.einsum("kv,kv->v", np.take(normal, segment // 2, axis=1),
                           np.take(geometry.columns, vertex[rows], axis=1))
        cut = first[0::2]
        deviation = np.maximum(np.maximum.reduceat(height, cut) - offset,
                               offset - np.minimum.reduceat(height, cut))
        # A face of region r is within acos(face_dot_min[r]) of r's normal, which is
        # within acos(normal . n_r) of the union's.
        spread = np.arccos(np.clip(self._min_face_dot()[pairs], -1.0, 1.0))
        turn = np.arccos(np.clip(np.einsum("pik,kp->pi", self.normal[pairs], normal), -1.0, 1.0))
        worst = (spread + turn).max(axis=1)
        in_error = np.maximum(self.in_error[pairs[:, 0]], self.in_error[pairs[:, 1]])
        fits = in_error + 2.0 * deviation <= self._budget
        return deviation, fits & (np.cos(np.minimum(worst, np.pi)) >= MIN_NORMAL_DOT)

    def _region_vertices(self):
        """(region, vertex) once per vertex of each region's faces, sorted by region."""
        n_vertices = self._geometry.columns.shape[1]
        key = np.unique(np.repeat(self.label, 3) * np.int64(n_vertices)
                        + self._geometry._tris.ravel())
        return key // n_vertices, key % n_vertices

    def _min_face_dot(self):
        """Per region, the least dot of a face's normal with the region's (not kept faces)."""
        dot = np.where(self._keep, 1.0, self._face_dot)
        return _min_by(self.label, dot, self.count)

    def _adopt_lone_faces(self):
        """A face alone in its cap, with two or three of its neighbours in one region,
        joins that region's cap (the largest such region, if two qualify).

        A face's normal is only as good as its shape: a thin face between
        crossings that lie exactly on a sphere (--sharp refines them onto f = 0)
        can turn a degree or two away from its neighbours, into a bin that none of
        them is in.  Alone, it keeps its three corners and breaks the chains
        around it.  Measured on a sphere's bricks at 256 cells (bricks alone, before
        the whole mesh's pass): 2,287 such faces with --sharp against 876 without,
        and 199,896 triangles against 138,910.  Only a face that fills a notch is
        moved: moving every lone face gave the rock's caps outlines that the
        triangulator failed on, and a fifth more attempts.  Two adjacent lone faces
        may take one key from two regions of the same bin; those then join, which
        is any cap's right.
        """
        cap, keep = self._cap, self._keep
        lone = np.flatnonzero((self.size[self.label] == 1) & (cap != 0) & ~keep)
        if not lone.size:
            return
        around = self._joins.neighbour.reshape(-1, 3)[lone]  # (itself where it may not join)
        joinable = (around != lone[:, None]) & ~keep[around]
        neighbour_region = self.label[around]
        twice = np.sum((neighbour_region[:, :, None] == neighbour_region[:, None, :])
                       & joinable[:, None, :], axis=2) >= 2
        score = np.where(joinable & twice, self.size[neighbour_region], 0)
        rows = np.arange(len(lone))
        best = np.argmax(score, axis=1)
        notch = score[rows, best] >= 2
        lone, into = lone[notch], around[rows, best][notch]
        if lone.size:
            cap[lone] = cap[into]
            self._form_again(np.unique(np.concatenate([self.label[lone], self.label[into]])))

    def _form_again(self, regions):
        """Form again the given regions from their faces not kept, joining only
        faces of one cap (split_curved's): a cap formed again after some of its
        faces were set aside must not grow back into its neighbours."""
        keep_faces = self._keep
        affected = np.zeros(self.count, bool)
        affected[regions] = True
        members = np.flatnonzero(affected[self.label])
        local = np.full(len(self.label), -1, np.int32)
        local[members] = np.arange(len(members))
        neighbour = self._joins.neighbour.reshape(-1, 3)[members]
        own = np.arange(len(members), dtype=np.int32)[:, None]
        use = (local[neighbour] >= 0) & ~keep_faces[neighbour] & ~keep_faces[members][:, None]
        if self._cap is not None:
            use &= self._cap[neighbour] == self._cap[members][:, None]
        graph = np.where(use, local[neighbour], own).ravel()
        count, label = _components(graph)
        fit = _fit_planes(label, count, self._geometry, self._face_error, members)
        self.label[members] = label + self.count
        self.size[affected] = 0  # the old regions are now empty
        self.size, self.normal, self.deviation, self.turned, self.in_error, self._offset = (
            np.concatenate([old, new]) for old, new in
            zip((self.size, self.normal, self.deviation, self.turned, self.in_error,
                 self._offset), fit[:6]))
        self._high[members], self._low[members], self._face_dot[members] = fit[6:]
        self.count += count
        self._find_bad()


def _fit_planes(label, count, geometry, face_error, faces):
    """Per region (size, normal (R, 3), deviation, turned, in_error, offset),
    per face (its highest and lowest corner along its region's normal, and the
    dot of its normal with that normal).  turned: whether one of the region's
    faces turns away from its normal (a dot below MIN_NORMAL_DOT).

    faces: the faces that label is for (None: all).
    """
    def of(x):
        return x if faces is None else np.take(x, faces, axis=-1)

    cross, area = of(geometry.cross), of(geometry.area)
    size = np.bincount(label, minlength=count)
    normal = np.stack([np.bincount(label, cross[k], count) for k in range(3)])
    length = np.sqrt(np.einsum("kr,kr->r", normal, normal))
    normal /= np.where(length > 0, length, 1.0)
    # Heights of the corners along the region's normal; the plane passes
    # through the area-weighted mean height of the faces' centroids.
    n = len(label)
    weighted_height, high, low, face_dot = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for part in _blocks(n):
        these = part if faces is None else faces[part]
        face_normal = np.take(normal, label[part], axis=1)
        corners = geometry.corners(these)
        h0, h1, h2 = (np.einsum("kf,kf->f", face_normal, corners[:, c]) for c in range(3))
        centroid_height = (h0 + h1 + h2) / 3.0
        np.multiply(area[part], centroid_height, out=weighted_height[part])
        np.maximum(np.maximum(h0, h1, out=high[part]), h2, out=high[part])
        np.minimum(np.minimum(h0, h1, out=low[part]), h2, out=low[part])
        face_dot[part] = np.einsum("kf,kf->f", geometry.normal[:, these], face_normal)
    weight = np.bincount(label, area, count)
    offset = np.bincount(label, weighted_height, count) / np.where(weight > 0, weight, 1.0)
    # The largest distance of a corner to the plane: rounding is monotonic, so
    # it is that of the region's highest or lowest corner, the same number
    # as the largest |height - offset| over the corners one by one.
    deviation = np.maximum(_max_by(label, high, count) - offset,
                           offset - _min_by(label, low, count))
    sliver = getattr(geometry, "sliver", None)
    if sliver is not None and sliver.any():  # a sliver need only face the same way
        face_dot = np.where(of(sliver) & (face_dot > 0), 1.0, face_dot)
    turned = np.zeros(count, bool)
    turned[label[np.flatnonzero(face_dot < MIN_NORMAL_DOT)]] = True
    if np.ptp(face_error) == 0:
        in_error = np.full(count, float(face_error[0]))
    else:
        in_error = _max_by(label, of(face_error), count)
    return size, normal.T, deviation, turned, in_error, offset, high, low, face_dot


def _max_by(label, values, count):
    out = np.full(count, -np.inf)
    np.maximum.at(out, label, values)
    return out


def _min_by(label, values, count):
    out = np.full(count, np.inf)
    np.minimum.at(out, label, values)
    return out


class _RegionBoundary:
    """The half-edges where a merged region ends, and what each vertex is on them.

    corner: a vertex that must stay (locked, where three regions meet, or on a
    face that is not merged).  chain_vertex: a vertex where exactly two merged
    regions meet along a line through it, which may go if the line is straight.

    Only the half-edges on region boundaries are looked at.  A vertex that no
    such half-edge leaves is inside one region (an open boundary, and every
    face of a single-face region, has such half-edges).  A vertex that exactly
    two leave sits where two wedges of its fan meet, and the two half-edges lie
    in different wedges, so the vertex touches two regions exactly when their
    regions differ.
    """

    def __init__(self, topo, regions, locked):
        label, merged = regions.label, regions.merged
        n_vertices = len(locked)
        apart = regions.pairs_apart(topo)
        edges = np.concatenate([topo.pair_a[apart], topo.pair_b[apart], topo.open])
        edge_region = label[edges // 3]
        edge_merged = merged[edge_region]
        edge_start = topo.start[edges]

        out_count = np.bincount(edge_start, minlength=n_vertices)
        interior_vertex = out_count == 0  # (every vertex is used: see simplify)
        # Vertices left by exactly two boundary half-edges: their two regions.
        two = out_count[edge_start] == 2
        two_edges = np.flatnonzero(two)
        sorted_start, order = _sort_with_order(edge_start[two_edges])
        first, second = two_edges[order[0::2]], two_edges[order[1::2]]
        chain_like = ((edge_region[first] != edge_region[second])
                      & edge_merged[first] & edge_merged[second])
        self.chain_vertex = np.zeros(n_vertices, bool)
        self.chain_vertex[sorted_start[0::2][chain_like]] = True
        self.chain_vertex &= ~locked
        self.corner = ~interior_vertex & ~self.chain_vertex
        self.region_count = regions.count

        self.half_edges = edges[edge_merged]
        self.region_of = edge_region[edge_merged]
        self.start = edge_start[edge_merged]
        self.end = topo.end_of(self.half_edges)
        self.next = self._next_in_loop(n_vertices)
        # A region whose boundary passes twice through one vertex, or that holds
        # a locked vertex inside, is not a disk with holes whose inner vertices
        # may go: its faces at that vertex are set aside, which makes the vertex
        # a corner of the faces that remain.
        key = self._sorted_key
        pinched = np.unique(key[1:][key[1:] == key[:-1]])
        locked_inside = np.flatnonzero(interior_vertex & locked)
        if pinched.size or locked_inside.size:
            at = topo.start
            corner_key = np.repeat(label, 3) * np.int64(n_vertices) + at
            holding = np.isin(corner_key, pinched) | np.isin(at, locked_inside)
            self.pinched_faces = np.unique(np.flatnonzero(holding) // 3)
        else:
            self.pinched_faces = np.empty(0, np.int64)

    def _next_in_loop(self, n_vertices):
        """Index (into half_edges) of the boundary half-edge that follows each one."""
        key = self.region_of * np.int64(n_vertices) + self.start
        sorted_key, order = _sort_with_order(key)
        self._sorted_key = sorted_key
        want = self.region_of * np.int64(n_vertices) + self.end
        found = np.searchsorted(sorted_key, want)
        found = np.minimum(found, len(order) - 1)
        nxt = order[found]
        nxt[key[nxt] != want] = -1  # only when a region is pinched (then it will not be used)
        return nxt


def _keep_vertices(verts, boundary, chain_limit):
    """Which vertices stay, and each region's largest chain deviation.

    A chain runs along a region's boundary from one kept vertex to the next.
    Its inner vertices go when each lies within its chain_limit (per vertex) of
    the straight segment
    between its ends.  The decision is per vertex, so both regions that share a
    chain see the same kept vertices.
    """
    kept = boundary.corner.copy()
    deviation = np.zeros(len(verts))
    for round_ in range(64):
        chains = _Chains(verts, boundary, kept)
        # Splitting each chain at its farthest vertex keeps the fewest, but a
        # zigzag (slivers along an edge) can take as many rounds as it has
        # teeth: after a few rounds, every vertex still too far stays at once.
        split = chains.to_split(chain_limit, every_far=round_ >= GREEDY_AFTER)
        if not split.size:
            deviation = chains.deviation
            break
        kept[split] = True
    else:
        raise RuntimeError("chain splitting did not settle")  # each round keeps more vertices
    region_dev = np.zeros(boundary.region_count)
    dropped = ~kept[boundary.start]
    np.maximum.at(region_dev, boundary.region_of[dropped], deviation[boundary.start[dropped]])
    return kept, region_dev, chains


class _Chains:
    """The chains between kept vertices, found by pointer jumping along the loops."""

    def __init__(self, verts, boundary, kept):
        self.boundary = boundary
        self._verts = verts
        start_kept = kept[boundary.start]
        n = len(boundary.start)
        index = np.arange(n)
        prev = np.empty(n, np.int64)
        valid = boundary.next >= 0
        prev[boundary.next[valid]] = index[valid]
        # head: the chain's first half-edge (whose start is kept); loops without a
        # kept vertex never reach one and are handled by to_split.
        self.head = _jump(np.where(start_kept, index, prev), start_kept)
        end_kept = kept[boundary.end]
        self.tail = _jump(np.where(end_kept, index, boundary.next), end_kept)
        self.kept = kept
        self.has_head = start_kept[self.head]
        inner = np.flatnonzero(~start_kept & self.has_head)
        p = boundary.start[inner]
        a = boundary.start[self.head[inner]]
        b = boundary.end[self.tail[inner]]
        self.deviation = np.zeros(len(verts))
        self.deviation[p] = _segment_distance(verts[p], verts[a], verts[b])
        self.start_kept = start_kept

    def to_split(self, chain_limit, every_far=False):
        """Vertices to keep so that every chain is straight, distinct and not closed.

        every_far: also every inner vertex too far from its chain's segment.
        """
        b = self.boundary
        inner = ~self.start_kept
        orphan = inner & ~self.has_head  # a whole loop with nothing kept yet
        if np.any(orphan):
            return self._one_per_loop(np.flatnonzero(orphan))
        closed = b.start[self.head] == b.end[self.tail]
        too_far = self.deviation[b.start] > chain_limit[b.start]
        bad = inner & (closed | too_far)
        bad_chain = np.zeros(len(b.start), bool)
        bad_chain[self.head[bad]] = True
        bad_chain |= self._duplicate_segments()
        if not bad_chain.any():
            return np.empty(0, np.int64)
        farthest = self._farthest_inner(np.flatnonzero(bad_chain))
        if every_far:
            return np.union1d(farthest, b.start[inner & too_far])
        return farthest

    def _duplicate_segments(self):
        """Heads of chains that would become the same edge as another chain.

        Two chains with the same ends in the same region (a region's loop of
        just two chains, or a region meeting another along two separate lines)
        would collapse onto one edge: the mesh would no longer be a manifold.
        """
        b = self.boundary
        heads = np.flatnonzero(self.start_kept)
        if not heads.size:
            return np.zeros(len(b.start), bool)
        lo = np.minimum(b.start[heads], b.end[self.tail[heads]])
        hi = np.maximum(b.start[heads], b.end[self.tail[heads]])
        n = np.int64(len(self.kept))
        key = (b.region_of[heads] * n + lo) * n + hi
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        duplicate = (counts[inverse] > 1) & (self.tail[heads] != heads)  # only chains can split
        out = np.zeros(len(b.start), bool)
        out[heads[duplicate]] = True
        return out

    def _farthest_inner(self, chain_heads):
        """For each chain, its inner vertex farthest from the segment (the middle if closed)."""
        b = self.boundary
        inner = np.flatnonzero(~self.start_kept & np.isin(self.head, chain_heads))
        if not inner.size:
            return np.empty(0, np.int64)
        score = self.deviation[b.start[inner]]
        closed = b.start[self.head[inner]] == b.end[self.tail[inner]]
        # On a closed chain the farthest vertex from its (single) end point.
        a = self.verts_of(b.start[self.head[inner]])
        far = np.linalg.norm(self.verts_of(b.start[inner]) - a, axis=1)
        score = np.where(closed, far, score)
        order = np.lexsort((-score, self.head[inner]))
        first = np.ones(len(order), bool)
        first[1:] = self.head[inner][order][1:] != self.head[inner][order][:-1]
        return b.start[inner[order[first]]]

    def _one_per_loop(self, orphans):
        """A first kept vertex on each loop that has none."""
        b = self.boundary
        loop = _cycle_min(b.next)[orphans]
        return np.unique(b.start[np.unique(loop)])

    def verts_of(self, index):
        return self._verts[index]


def _doublings(n):
    """Rounds of pointer doubling that cover any path or cycle of n elements."""
    return int(np.ceil(np.log2(max(n, 2)))) + 1


def _jump(pointer, is_root):
    """Follow pointers to the root each path ends at (a root points to itself).

    Elements on a cycle without a root end anywhere on it; the caller checks
    is_root of the result.
    """
    p = pointer.copy()
    for _ in range(_doublings(len(p))):
        q = p[p]
        if np.array_equal(q, p):
            break
        p = q
    return p


def _cycle_min(nxt):
    """The smallest index on the cycle of nxt through each element (all on cycles)."""
    label = np.arange(len(nxt))
    step = nxt.copy()
    for _ in range(_doublings(len(nxt))):
        label = np.minimum(label, label[step])
        step = step[step]
    return label


def _rank_on_cycle(nxt, leader):
    """Steps from each element's leader along nxt (the leader has rank 0)."""
    n = len(nxt)
    prev = np.empty(n, np.int64)
    prev[nxt] = np.arange(n)
    is_leader = leader == np.arange(n)
    prev[is_leader] = np.flatnonzero(is_leader)
    rank = (~is_leader).astype(np.int64)
    for _ in range(_doublings(n)):
        rank = rank + rank[prev]
        prev = prev[prev]
    return rank


def _segment_distance(p, a, b):
    ab = b - a
    length2 = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(t, 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(p - closest, axis=1)


class _Loops:
    """Each merged region's boundary loops as kept vertices in order.

    vertex, region, loop: one row per kept loop vertex, sorted by region, then
    loop, then position along the loop (region on the left).
    """

    def __init__(self, boundary, chains):
        heads = np.flatnonzero(chains.start_kept)
        position = np.full(len(boundary.start), -1, np.int64)
        position[heads] = np.arange(len(heads))
        successor = position[boundary.next[chains.tail[heads]]]
        leader = _cycle_min(successor)
        rank = _rank_on_cycle(successor, leader)
        region = boundary.region_of[heads]
        order = np.lexsort((rank, leader, region))
        self.vertex = boundary.start[heads][order]
        self.region = region[order]
        self.loop = leader[order]


def _triangulate_regions(verts, tris, topo, regions, loops, chain_dev, face_error, seams):
    """New faces for the merged regions, unmerged faces as they were.

    Returns (faces, their error bounds, faces of regions that failed), a failed
    region being one whose new triangles cannot all be made to face its way or
    do not number what a disk with its holes needs, or that break the output's
    edges or fold back (_unsound_regions).

    The regions are first triangulated the fast way (_triangulate_fast); a region
    whose fast triangles turn out unsound gets a second chance from the ear
    clipper, alone (a fan or a batch can leave slivers along nearly straight
    chains that fold where the ear clipper's triangles, cut for that polygon,
    do not), before its faces are set aside.
    """
    keep = ~regions.merged[regions.label]
    region_error = regions.in_error + 2.0 * np.maximum(regions.deviation, 0.0) + chain_dev
    if not len(loops.region):  # nothing merged
        return tris, face_error, np.empty(0, np.int64)
    flat = _project(verts[loops.vertex], regions.normal[loops.region])
    starts = np.flatnonzero(np.r_[True, loops.region[1:] != loops.region[:-1]])
    ends = np.r_[starts[1:], len(loops.region)]
    polygon_region = loops.region[starts]
    rows, owner, done, quick = _triangulate_fast(loops, flat, starts, ends)
    rest = np.flatnonzero(~done)
    rows, owner, failed = _triangulate_alone(loops, flat, starts, ends, rest, rows, owner)
    # Regions the ear clipper failed on keep their faces for the check below, so that
    # one attempt finds the other unsound regions too; those beside a failed region
    # are left to the next attempt (its faces use vertices their chains dropped).
    lost = polygon_region[failed]
    lost_face = np.isin(regions.label, lost)
    kept_faces = tris[keep | lost_face]
    beside_lost = np.zeros(regions.count, bool)
    if lost.size:
        lost_vertex = np.zeros(len(verts), bool)
        lost_vertex[tris[lost_face]] = True
        beside_lost[regions.label[lost_vertex[tris].any(axis=1)]] = True
    open_start, open_end = topo.start[topo.open], topo.end_of(topo.open)
    while True:
        faces = np.concatenate([kept_faces, loops.vertex[rows]])
        unsound = _unsound_regions(verts, faces, len(kept_faces), polygon_region[owner],
                                   open_start, open_end, seams)
        unsound = unsound[~beside_lost[unsound]]
        again = np.flatnonzero(quick & np.isin(polygon_region, unsound))
        if not again.size:
            break
        quick[again] = False  # once only
        drop = np.isin(owner, again)
        rows, owner, failed = _triangulate_alone(loops, flat, starts, ends, again,
                                                 rows[~drop], owner[~drop])
        if failed.size:  # those, and the unsound regions that had no second chance
            unsound = np.union1d(np.setdiff1d(unsound, polygon_region[again]),
                                 polygon_region[failed])
            break
    unsound = np.union1d(unsound, lost)
    if unsound.size:
        return tris, face_error, np.flatnonzero(np.isin(regions.label, unsound))
    error = np.concatenate([face_error[keep], region_error[polygon_region[owner]]])
    return faces, error, np.empty(0, np.int64)


def _triangulate_fast(loops, flat, starts, ends):
    """The polygons (starts[i]:ends[i] of loops, one per region) that the vectorised
    triangulations take: triangles and quadrilaterals, strictly convex polygons, then
    batches for the ear clipper.  Returns (rows of loops, three per new face), the
    polygon each face is for, which polygons were done, and which of them a fan or a
    batch did (those may be tried again alone)."""
    n = len(starts)
    simple, simple_faces = _triangulate_small(loops, flat, starts, ends)
    todo = np.flatnonzero(~simple)
    convex, convex_faces = _triangulate_convex(loops, flat, starts[todo], ends[todo])
    todo_batch = todo[~convex]
    batched, batch_faces = _triangulate_batches(loops, flat, starts[todo_batch], ends[todo_batch])
    quick = np.zeros(n, bool)
    quick[todo[convex]] = True
    quick[todo_batch[batched]] = True
    rows = np.concatenate([simple_faces, convex_faces, batch_faces]).astype(np.int64)
    owner = np.searchsorted(starts, rows[:, 0], side="right") - 1
    return rows, owner, simple | quick, quick


def _triangulate_alone(loops, flat, starts, ends, polygons, rows, owner):
    """The given polygons by the ear clipper, one call each, added to rows and owner
    (as _triangulate_fast gives them); also the polygons it failed on."""
    new_rows, new_owner, failed = [rows], [owner], []
    for i in polygons:
        s, e = starts[i], ends[i]
        triangles = _triangulate_polygon(flat[s:e], loops.loop[s:e])
        if triangles is None:
            failed.append(i)
        else:
            new_rows.append(s + triangles)
            new_owner.append(np.full(len(triangles), i))
    return (np.concatenate(new_rows).astype(np.int64), np.concatenate(new_owner).astype(np.int64),
            np.asarray(failed, np.int64))


def _unsound_regions(verts, faces, n_kept, new_region, open_start, open_end, seams):
    """Regions whose new faces break the output's edges, however the argument failed.

    Every directed edge of the output must be used once, and have its reverse,
    unless it is a boundary edge of the input (which all stay, since their
    vertices do).  A region whose boundary doubles back on itself (a needle
    that two regions on different planes both fill) would break that.

    Nor may a new face fold back flat onto a face beside it (_folds): a speck
    thinner than the tolerance would become faces back to back, a part of no
    volume; marching-cubes vertices on one grid plane are coplanar to the bit,
    and manifold3d, which gives coplanar neighbours one normal, then swaps or
    collapses the folded faces away.
    Nor may a new edge join two vertices on one face of a brick (seams) other
    than along the input's boundary: the neighbour across that face,
    simplified alone, may make the same edge, which four triangles would then
    share once the bricks are welded.
    """
    n = np.int64(len(verts))
    start, end = faces.ravel().astype(np.int64), faces[:, [1, 2, 0]].ravel().astype(np.int64)
    key, order = _sort_with_order(start * n + end)
    bad = np.zeros(len(start), bool)
    repeated = np.flatnonzero(key[1:] == key[:-1])
    bad[order[repeated]] = bad[order[repeated + 1]] = True
    reverse = end * n + start
    found = np.minimum(np.searchsorted(key, reverse), len(key) - 1)
    lonely = key[found] != reverse
    twin = np.where(lonely, -1, order[found])
    bad[3 * n_kept:] |= _folds(verts, faces, n_kept, twin[3 * n_kept:])
    boundary = np.sort(open_start * n + open_end)

    def on_input_boundary(rows):  # are these half-edges ones the input leaves open?
        if not len(boundary):
            return np.zeros(len(rows), bool)
        want = start[rows] * n + end[rows]
        return boundary[np.minimum(np.searchsorted(boundary, want), len(boundary) - 1)] == want

    if seams is not None:
        new = np.arange(3 * n_kept, len(start))
        across = new[(seams[start[new]] & seams[end[new]]) != 0]
        bad[across[~on_input_boundary(across)]] = True
    lonely = np.flatnonzero(lonely)  # allowed only on the input's own boundary
    bad[lonely[~on_input_boundary(lonely)]] = True
    if not bad.any():
        return np.empty(0, np.int64)
    # Blame the regions whose new faces hold a broken edge, or failing that
    # (only old faces hold one), every region with a new face at its ends.
    bad_face = np.unique(np.flatnonzero(bad) // 3)
    bad_face = bad_face[bad_face >= n_kept] - n_kept
    if bad_face.size:
        return np.unique(new_region[bad_face])
    at = np.zeros(len(verts), bool)
    at[start[bad]] = at[end[bad]] = True
    return np.unique(new_region[at[faces[n_kept:]].any(axis=1)])


def _folds(verts, faces, n_kept, twin):
    """Per half-edge of the new faces (those after the first n_kept; twin: the
    half-edge across each, -1 for none), whether the face across folds back onto
    its face: normals opposite within FOLD_DOT and its far corner on the face's
    plane, to within FOLD_NOISE float32 roundings of the largest coordinate.

    A face that thin itself (three points on one line, rounded) has no normal to
    speak of and folds nothing.
    """
    noise = FOLD_NOISE * np.finfo(np.float32).eps * float(np.abs(verts).max(initial=1.0))
    new = np.arange(n_kept, len(faces))
    across = np.where(twin >= 0, twin // 3, 0)
    which = np.union1d(new, across[twin >= 0])
    normal = np.zeros((len(faces), 3))
    corners = verts[faces[which]]
    edges = corners[:, [1, 2, 0]] - corners
    cross = triangle_cross(corners[:, 0], corners[:, 1], corners[:, 2])
    length = np.linalg.norm(cross, axis=1)
    longest = np.sqrt(np.einsum("fkc,fkc->fk", edges, edges).max(axis=1))
    thick = length > noise * longest  # its height, length / longest, above the rounding
    normal[which] = np.where(thick, 1.0 / np.where(thick, length, 1.0), 0.0)[:, None] * cross
    own = np.repeat(normal[new], 3, axis=0)
    opposite = np.einsum("ij,ij->i", own, normal[across]) < FOLD_DOT
    far = faces.ravel()[3 * across + (np.maximum(twin, 0) % 3 + 2) % 3]  # across, off the edge
    base = np.repeat(faces[n_kept:, 0], 3)
    height = np.abs(np.einsum("ij,ij->i", own, verts[far] - verts[base]))
    return (twin >= 0) & opposite & (height <= noise)


def _project(points, normals):
    """Coordinates in each row's plane, in a frame where the plane normal points at us."""
    helper = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    u = np.cross(helper, normals)
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.cross(normals, u)
    return np.stack([np.einsum("ij,ij->i", points, u), np.einsum("ij,ij->i", points, w)], 1)


def _doubled_area(a, b, c):
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (
        b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def _triangulate_small(loops, flat, starts, ends):
    """Regions bounded by one triangle or one quadrilateral, all at once.

    Most regions of a voxel-like surface are rectangles; a Python call per
    region would dominate the running time.  Returns which regions were done
    and their faces (as rows of loops).
    """
    size = ends - starts
    single = loops.loop[starts] == loops.loop[ends - 1]
    triangle = single & (size == 3)
    quad = single & (size == 4)
    q = starts[quad][:, None] + np.arange(4)
    p = flat[q]
    diag02 = (_doubled_area(p[:, 0], p[:, 1], p[:, 2]) > 0) & (
        _doubled_area(p[:, 0], p[:, 2], p[:, 3]) > 0)
    diag13 = (_doubled_area(p[:, 1], p[:, 2], p[:, 3]) > 0) & (
        _doubled_area(p[:, 1], p[:, 3], p[:, 0]) > 0)
    split02 = np.concatenate([q[diag02][:, [0, 1, 2]], q[diag02][:, [0, 2, 3]]])
    use13 = ~diag02 & diag13
    split13 = np.concatenate([q[use13][:, [1, 2, 3]], q[use13][:, [1, 3, 0]]])
    t = starts[triangle][:, None] + np.arange(3)
    t_ok = _doubled_area(flat[t[:, 0]], flat[t[:, 1]], flat[t[:, 2]]) > 0
    done = np.zeros(len(starts), bool)
    done[np.flatnonzero(triangle)[t_ok]] = True
    done[np.flatnonzero(quad)[diag02 | diag13]] = True
    return done, np.concatenate([t[t_ok], split02, split13]).astype(np.int64)


def _triangulate_convex(loops, flat, starts, ends):
    """Regions bounded by one strictly convex polygon, all at once: a fan from its
    sharpest corner, every triangle of it facing the region's way.

    The caps of a curved surface (_Regions.split_curved) are mostly such polygons,
    tens of thousands of them: one Python call each to the ear clipper took
    longer than everything else.  Returns which of the given regions were done
    and their faces (as rows of loops).
    """
    single = loops.loop[starts] == loops.loop[ends - 1]
    size = ends - starts
    done = np.zeros(len(starts), bool)
    pick = np.flatnonzero(single & (size >= 3))
    if not len(pick):
        return done, np.zeros((0, 3), np.int64)
    n = size[pick]
    row, owner, offsets = _polygon_rows(starts[pick], ends[pick])
    first = starts[pick][owner]
    following = first + (row - first + 1) % n[owner]
    before = first + (row - first - 1) % n[owner]
    a, b = flat[row] - flat[before], flat[following] - flat[row]
    turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.einsum("ij,ij->i", a, b))
    # Every corner a turn to the left, winding once.
    left = np.bincount(owner, turn >= CONVEX_TURN, minlength=len(pick)) == n
    once = np.abs(np.bincount(owner, turn, minlength=len(pick)) - 2 * np.pi) < 1e-6
    order = np.lexsort((-turn, owner))
    apex = order[offsets] - offsets
    ok = left & once
    convex, apex = pick[ok], apex[ok]
    done[convex] = True
    n = size[convex]
    owner = np.repeat(np.arange(len(convex)), n - 2)
    j = 1 + np.arange(owner.size) - np.repeat(np.cumsum(n - 2) - (n - 2), n - 2)
    s0, m, k = starts[convex][owner], n[owner], apex[owner]
    faces = np.stack([s0 + k, s0 + (k + j) % m, s0 + (k + j + 1) % m], axis=1).astype(np.int64)
    area = _doubled_area(flat[faces[:, 0]], flat[faces[:, 1]], flat[faces[:, 2]])
    extent = _polygon_box(flat[row], offsets)[1].max(axis=1)[ok][owner]
    flat_face = area <= 1e-12 * extent * extent  # as _triangulate_polygon's flat triangles
    if flat_face.any():  # (nearly straight corners: the ear clipper decides)
        bad = np.unique(owner[flat_face])
        done[convex[bad]] = False
        faces = faces[~np.isin(owner, bad)]
    return done, faces


def _triangulate_batches(loops, flat, starts, ends, per_call=BATCH_REGIONS):
    """Many regions' polygons in one call of the ear clipper each, side by side.

    Each region's loops are moved to a strip of their own (they do not overlap,
    so the triangulator sees separate polygons) and per_call regions go in one
    call.  A region is done if its triangles number what a disk with its holes
    needs and none is flat; the others are left to _triangulate_polygon, one by
    one.  Returns which regions were done and their faces (rows of loops).
    """
    import manifold3d

    done = np.zeros(len(starts), bool)
    faces = [np.zeros((0, 3), np.int64)]
    # One loop each, counter-clockwise: the triangulator takes a clockwise loop for a
    # hole and would bridge it to the next region's polygon.
    single = loops.loop[starts] == loops.loop[ends - 1]
    fit = np.flatnonzero(single & (_loop_areas(flat, starts, ends) > 0))
    for group in range(0, len(fit), per_call):
        at = fit[group:group + per_call]
        s, e = starts[at], ends[at]
        rows, owner, offsets = _polygon_rows(s, e)
        low, width = _polygon_box(flat[rows], offsets)
        gap = 0.5 * float(width.max(initial=0.0)) + 1.0
        shift = np.cumsum(np.r_[0.0, width[:-1, 0] + gap])
        placed = flat[rows] - low[owner] + np.stack([shift[owner], np.zeros(len(rows))], axis=1)
        loop = loops.loop[rows]
        cut = np.flatnonzero(np.r_[True, (loop[1:] != loop[:-1]) | (owner[1:] != owner[:-1])])
        local = np.asarray(manifold3d.triangulate(np.split(placed, cut[1:])),
                           dtype=np.int64).reshape(-1, 3)
        tri_owner = owner[local[:, 0]]
        whole = np.all(owner[local] == tri_owner[:, None], axis=1)
        want = (e - s) - 2
        got = np.bincount(tri_owner, minlength=len(s))
        extent = width.max(axis=1)
        # flat in the region's own coordinates (shifted, they carry the shift's rounding)
        own = flat[rows]
        area = _doubled_area(own[local[:, 0]], own[local[:, 1]], own[local[:, 2]])
        flat_tri = area <= 1e-12 * extent[tri_owner] ** 2
        ok = (got == want) & (np.bincount(tri_owner, ~whole | flat_tri, minlength=len(s)) == 0)
        done[at[ok]] = True
        keep = ok[tri_owner]
        faces.append(rows[local[keep]])
    return done, np.concatenate(faces)


def _loop_areas(flat, starts, ends):
    """Twice the signed area of each polygon flat[start:end] (one loop each)."""
    if not len(starts):
        return np.zeros(0)
    rows, _, first = _polygon_rows(starts, ends)
    nxt = rows + 1
    nxt[first + (ends - starts) - 1] = starts
    cross = flat[rows, 0] * flat[nxt, 1] - flat[nxt, 0] * flat[rows, 1]
    return np.add.reduceat(cross, first)


def _polygon_rows(starts, ends):
    """The rows starts[i]:ends[i] of every polygon, one polygon after another: (rows,
    the polygon of each, where each polygon's rows begin among them)."""
    size = ends - starts
    first = np.cumsum(size) - size
    rows = np.repeat(starts - first, size) + np.arange(size.sum())
    return rows, np.repeat(np.arange(len(starts)), size), first


def _polygon_box(points, first):
    """Per polygon (its rows of points beginning at first, none empty): the lowest
    corner of its bounding box and the box's size."""
    low = np.minimum.reduceat(points, first, axis=0)
    return low, np.maximum.reduceat(points, first, axis=0) - low


def _triangulate_polygon(flat, loop_ids):
    """Triangles (local rows) of one polygon with holes, or None if it cannot be trusted.

    manifold3d's ear clipper may leave a triangle of three collinear points
    where holes line up; flipping its long edge with the neighbouring triangle
    removes it (the middle point then joins the neighbour's apex).
    """
    import manifold3d

    cut = np.flatnonzero(np.r_[True, loop_ids[1:] != loop_ids[:-1]])
    polygons = np.split(flat, cut[1:])
    local = np.asarray(manifold3d.triangulate(polygons), dtype=np.int64).reshape(-1, 3)
    # A disk with h holes and n boundary vertices has n + 2 h - 2 triangles.
    if len(local) != len(flat) + 2 * (len(cut) - 1) - 2:
        return None
    extent = np.ptp(flat, axis=0).max(initial=0.0)
    return _flip_flat_triangles(flat, local, 1e-12 * extent * extent)


def _flip_flat_triangles(flat, local, min_area, max_flips=1000):
    """Remove flat triangles by flips; None if some cannot be removed.

    Where several flat triangles lie side by side along one line, a flip may
    only work once its neighbour has been fixed, so after every flip the flat
    triangles are tried again from the first.  A flip changes two rows, so the
    rest is kept up to date row by row, in plain Python: a polygon of the
    sponge's faces needs thousands of flips, and whole-array passes per flip
    took most of the whole-mesh pass.
    """
    doubled = _doubled_area(flat[local[:, 0]], flat[local[:, 1]], flat[local[:, 2]])
    if not np.any(doubled <= min_area):
        return local
    polygon = _FlipState(flat, local, min_area)
    for _ in range(max_flips):
        if not polygon.bad:
            return np.asarray(polygon.tris, dtype=local.dtype).reshape(-1, 3)
        if not any(polygon.flip(t) for t in sorted(polygon.bad)):
            return None
    return None


class _FlipState:
    """A triangulation's rows, who holds each directed edge, and its flat rows."""

    def __init__(self, flat, local, min_area):
        self.xy = flat.tolist()
        self.tris = local.tolist()
        self.min_area = min_area
        self.holders: dict[tuple[int, int], set[int]] = {}
        for row, tri in enumerate(self.tris):
            self._hold(row, tri)
        self.bad = {row for row, tri in enumerate(self.tris) if self._area(*tri) <= min_area}

    def _area(self, a, b, c):  # _doubled_area, in the same operations
        (ax, ay), (bx, by), (cx, cy) = self.xy[a], self.xy[b], self.xy[c]
        return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)

    def _hold(self, row, tri, drop=False):
        for k in range(3):
            edge = (tri[k], tri[(k + 1) % 3])
            if drop:
                self.holders[edge].discard(row)
            else:
                self.holders.setdefault(edge, set()).add(row)

    def flip(self, t) -> bool:
        """Split the neighbour across the long edge of flat triangle t at its middle point.

        t = (a, b, m) with m on the segment a b; its neighbour (b, a, x) becomes
        (b, m, x) and (m, a, x), which cover the same area and use every edge of
        the two old triangles' outline once.
        """
        corners = self.tris[t]
        p = [self.xy[c] for c in corners]
        lengths = [(p[(k + 1) % 3][0] - p[k][0]) ** 2 + (p[(k + 1) % 3][1] - p[k][1]) ** 2
                   for k in range(3)]
        k = lengths.index(max(lengths))  # the long edge runs corners[k] -> corners[k+1]
        a, b, m = corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]
        # The neighbour holds the same edge the other way round: b -> a (the first row).
        rows = self.holders.get((b, a))
        if not rows:
            return False  # the long edge is on the region's boundary: the polygon is not valid
        u = min(rows)
        row = self.tris[u]
        j = next(j for j in range(3) if row[j] == b and row[(j + 1) % 3] == a)
        x = row[(j + 2) % 3]
        first, second = [b, m, x], [m, a, x]
        if self._area(*first) <= 0 or self._area(*second) <= 0:
            return False
        for r, new in ((t, first), (u, second)):
            self._hold(r, self.tris[r], drop=True)
            self.tris[r] = new
            self._hold(r, new)
            if self._area(*new) <= self.min_area:
                self.bad.add(r)
            else:
                self.bad.discard(r)
        return True


def _compact(vertices, faces, face_error) -> Simplified:
    """Drop unused vertices; keep the input's own coordinates and dtype."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces, dtype=np.int64)
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    source = np.flatnonzero(used)
    new_index = np.full(len(vertices), -1, np.int64)
    new_index[source] = np.arange(len(source))
    index_type = np.int32 if len(source) < 2 ** 31 - 1 else np.int64
    out_faces = new_index[faces].astype(index_type)
    return Simplified(vertices[source], out_faces, source, np.asarray(face_error, float),
                      {"error_bound": float(np.max(face_error, initial=0.0))})
