"""Sharp features: one brick's marching-cubes mesh given its edges and corners back.

Marching cubes puts every vertex on a grid edge and cuts a solid's edges and
corners at a chamfer up to a voxel deep.  With Hermite data (the exact crossing
on each grid edge and the SDF's gradient there, kernels/sample.cl edge_hermite)
the features come back in the spirit of Extended Marching Cubes (Kobbelt et
al. 2001), but without its edge flips, so that the mesh keeps its certified
topology:

* **Face points.**  Where the surface crosses a cell face along a segment a-b
  and the tangent lines at a and b (the gradients projected into the face)
  meet at a sharp angle, the segment becomes the polyline a-f-b with f their
  intersection, if f lies strictly inside the face.  f is where a sharp edge
  of the solid pierces the face.  It is decided from that face's data alone
  (the two vertices, read in the order of their global keys), so the two
  bricks that share a face always agree; a face of two crossings on a
  diagonal (ambiguous) gets none, nor a face whose cells are not both single
  sheets.
* **Cell points.**  A cell whose surface is one sheet, and which holds a
  feature (its gradients spread) or a face point, is triangulated as a fan
  from one point p strictly inside it, the minimiser of the quadric error
  sum (n_i . (x - p_i))^2 over its crossings (eigenvalues below a fraction of
  the largest dropped, as in dual contouring), clamped into the cell.

Why nothing can fold: the sheet's boundary is a simple closed polygon on the
cell's surface whose every edge lies in one face, and p is strictly inside the
convex cell, so rays from p meet the cell's surface once each and the fan (the
cone from p over the polygon) is an embedded disk with that same boundary.
Cells only meet on their faces, where the fans' boundaries are the shared
polylines.  So the mesh is the marching-cubes mesh, with the same topology
(each sheet stays a disk with its boundary), and it separates the same
samples.  The construction's premises are checked (`check_fans`); the
marching-cubes mesh is certified before, manifold3d judges the result after.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from .interface import EDGE_HERMITE, LANES, SHARP_TRIANGLES
from .runtime import launch

COS_FLAT = np.cos(np.radians(2.0))  # a triangle whose corners' gradients agree this well
COS_CELL = np.cos(np.radians(30.0))  # a cell's gradients this far from their mean: a feature
COS_FACE = np.cos(np.radians(30.0))  # a face segment's tangents this far apart: a face point
INSIDE = 1e-3  # face and cell points kept this far (in voxels) inside their face or cell
EIGEN_FLOOR = 0.02  # quadric eigenvalues below this fraction of the largest are dropped
GRADIENT_STEP = 0.005  # the gradient's difference step, in voxels
EDGE_STEPS = 10  # regula falsi steps for a grid edge's crossing
CORNER_STEPS = 16  # ... and for a ray through a corner, where f has a kink at the root
KINK = 0.05  # a gradient whose stencil is this far from linear straddles an edge of the solid
OFF_SURFACE = 0.02  # voxels: a feature point farther from f = 0 than this is not used
ON_SURFACE = 1e-4  # |f| under this many voxels (/ L): a feature point already on the surface
HALO = 1  # layers of samples read around a brick to know its neighbours' cells


@dataclass
class SharpMesh:
    """A brick's mesh with its features: marching-cubes vertices (refined onto f = 0),
    then face points, then cell points."""

    local: np.ndarray  # (V, 3) float64, in the brick's voxel coordinates
    faces: np.ndarray  # (F, 3) int32
    face_keys: np.ndarray  # (P,) local face keys of the face points: node key * 3 + normal axis
    face_on_seam: np.ndarray  # (P,) bool
    origin: np.ndarray  # (F,) the marching-cubes triangle each triangle replaces (or is)
    split: np.ndarray  # (S, 3) half-edges a -> b that became a -> f -> b: a, b, f
    stats: dict


class HermiteSampler:
    """The crossing and the gradient on each crossed grid edge (kernel edge_hermite)."""

    def __init__(self, evaluator):
        self.evaluator = evaluator
        self._kernel = evaluator.runtime.cl.Kernel(evaluator.program, "edge_hermite")
        self._triangles = evaluator.runtime.cl.Kernel(evaluator.program, "sharp_triangles")

    def edges(self, first: np.ndarray, axis: np.ndarray, fa: np.ndarray, fb: np.ndarray,
              grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """first: (V, 3) global grid nodes; axis (V,); fa, fb the samples at both ends.
        Returns t (V,) in (0, 1) along the edge, unit gradients (V, 3) and how far each
        gradient's stencil is from linear (see KINK), float64."""
        # The kernel's columns written axis by axis: the same values as the (V, 3) starts
        # and steps that _run takes, without building and transposing them.
        n = len(first)
        columns = self._columns(n)
        for d in range(3):
            columns[d, :n] = grid.origin[d] + grid.h * first[:, d]
            columns[3 + d, :n] = np.where(axis == d, grid.h, 0.0)
        t, normals, kink = self._launch(columns, n, fa, fb, GRADIENT_STEP * grid.h, EDGE_STEPS)
        # A mixed gradient again with a stencil ten times smaller: unless the crossing is
        # on the solid's edge itself, it then sees one face.
        mixed = np.flatnonzero(kink > KINK)
        if len(mixed):
            step = np.zeros((len(mixed), 3))
            step[np.arange(len(mixed)), axis[mixed]] = grid.h
            at = grid.origin + grid.h * first[mixed] + t[mixed, None] * step
            _, closer, closer_kink = self._run(at, np.zeros_like(at), -np.ones(len(mixed)),
                                               np.ones(len(mixed)), 0.1 * GRADIENT_STEP * grid.h, 0)
            better = closer_kink <= KINK
            normals[mixed[better]] = closer[better]
            kink[mixed[better]] = closer_kink[better]
        return t, normals, kink

    def triangles(self, faces: np.ndarray, local: np.ndarray, normals: np.ndarray,
                  cells) -> tuple[np.ndarray, np.ndarray]:
        """Each triangle's flat cell id and whether it bends (kernel sharp_triangles)."""
        ev = self.evaluator
        cl, ctx, queue = ev.runtime.cl, ev.runtime.context, ev.runtime.queue
        n = len(faces)
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        inputs = [cl.Buffer(ctx, flags, hostbuf=np.ascontiguousarray(a, dtype=dt))
                  for a, dt in ((faces, np.int32), (local, np.float32), (normals, np.float32))]
        cell = np.empty(max(n, 1), np.int32)
        bent = np.empty(max(n, 1), np.uint8)
        outs = [cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, a.nbytes) for a in (cell, bent)]
        SHARP_TRIANGLES.bind(self._triangles, ev.dtype, cell=outs[0], bent=outs[1],
                             faces=inputs[0], position=inputs[1], normals=inputs[2], cj=cells[1],
                             ck=cells[2], cos_flat=COS_FLAT, n=n)
        launch(queue, self._triangles, (-(-n // 64) * 64,))
        cl.enqueue_copy(queue, cell, outs[0])
        cl.enqueue_copy(queue, bent, outs[1])
        return cell[:n].astype(np.int64), bent[:n].astype(bool)

    def onto_surface(self, inner: np.ndarray, point: np.ndarray, far: np.ndarray,
                     tolerance: float, plane: np.ndarray,
                     gradient_step: float) -> np.ndarray:
        """Each point where |f| <= tolerance; else where the segment inner -> far crosses
        f = 0; else one Newton step towards f = 0 along the gradient, kept in the plane
        normal to axis `plane` (-1: free).  Scene units, (N, 3).  Every point's answer
        depends on its own inputs alone (the bricks that share a face must agree)."""
        if not len(point):
            return point
        n = len(point)
        values = self.evaluator.points(np.concatenate([point, inner, far]))
        fp, fa, fb = values[:n], values[n:2 * n], values[2 * n:]
        off = np.abs(fp) > tolerance
        search = off & ((fa < 0) != (fb < 0))
        out = point.copy()
        if search.any():
            t, _, _ = self._run(inner[search], far[search] - inner[search], fa[search],
                                fb[search], 1e-6, CORNER_STEPS)
            out[search] = inner[search] + t[:, None] * (far[search] - inner[search])
        newton = np.flatnonzero(off & ~search)
        if len(newton):  # a point pushed against its cell's side: onto the nearest surface
            _, g, _ = self._run(point[newton], np.zeros((len(newton), 3)), -np.ones(len(newton)),
                                np.ones(len(newton)), gradient_step, 0)
            flat = plane[newton] >= 0
            g[flat, plane[newton][flat]] = 0
            norm2 = np.maximum(np.sum(g * g, axis=1), 1e-12)
            out[newton] = point[newton] - (fp[newton] / norm2)[:, None] * g
        return out

    def _run(self, start, step, fa, fb, gradient_step, steps):
        """Kernel edge_hermite on segments start -> start + step (N, 3), f = fa, fb at
        their ends: the crossing t, the unit gradient there, its stencil's kink."""
        n = len(start)
        columns = self._columns(n)
        columns[0:3, :n], columns[3:6, :n] = start.T, step.T
        return self._launch(columns, n, fa, fb, gradient_step, steps)

    def _columns(self, n):
        """The kernel's inputs, a row each (x0 y0 z0 dx dy dz fa fb), padded to whole lanes."""
        return np.zeros((8, max(LANES, -(-n // LANES) * LANES)), self.evaluator.dtype)

    def _launch(self, columns, n, fa, fb, gradient_step, steps):
        ev = self.evaluator
        cl, ctx, queue = ev.runtime.cl, ev.runtime.context, ev.runtime.queue
        padded = columns.shape[1]
        real = ev.dtype
        columns[6, :n], columns[7, :n] = fa, fb
        columns[6, n:], columns[7, n:] = -1, 1  # padding: any bracket
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        inputs = {name: cl.Buffer(ctx, flags, hostbuf=np.ascontiguousarray(c))
                  for name, c in zip(("x0", "y0", "z0", "dx", "dy", "dz", "fa", "fb"), columns)}
        outs = {name: cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, padded * np.dtype(real).itemsize)
                for name in ("t_out", "gx_out", "gy_out", "gz_out", "kink_out")}
        count = np.zeros(1, np.int32)
        count_b = cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=count)
        EDGE_HERMITE.bind(self._kernel, real, **outs, P=ev._params, **inputs, step=gradient_step,
                          steps=steps, evaluations=count_b)
        launch(queue, self._kernel, (padded // LANES,))
        result = np.empty((5, padded), real)
        for row, buf in zip(result, outs.values()):
            cl.enqueue_copy(queue, row, buf)
        cl.enqueue_copy(queue, count, count_b)
        ev.evaluations += int(count[0])  # the steps each work-item took, all its lanes
        return (result[0, :n].astype(np.float64), result[1:4, :n].T.astype(np.float64),
                result[4, :n].astype(np.float64))


def sharpen(samples: np.ndarray, node: np.ndarray, axis: np.ndarray, faces: np.ndarray,
            local: np.ndarray, normals: np.ndarray, order: np.ndarray, surface=None,
            triangles=None, kink=None, distance=None) -> SharpMesh:
    """The brick's mesh with face and cell points.

    samples: the brick's samples with HALO layers around them; node, axis: each
    vertex's grid edge in the brick (first node, axis); faces: marching cubes'
    triangles; local, normals: the Hermite data per vertex (its crossing in the brick's
    voxel coordinates, its unit gradient); order: a number per
    vertex that the neighbouring bricks give the same vertex (its global key),
    so that a shared face is computed from its two vertices in the same order;
    surface(start, end): where segments (brick voxel coordinates) cross f = 0, as a
    fraction of the way (NaN: they do not), to put feature points on the surface;
    triangles: each triangle's flat cell id and whether its corners' gradients
    disagree (HermiteSampler.triangles; computed here when not given); kink: per
    vertex, how far its gradient's stencil is from linear (> KINK: a mixed normal,
    left out of its cell's quadric where the cell has others); distance(points): |f| / L
    in voxels at brick voxel coordinates, to refuse feature points that stayed off the
    surface.
    """
    cells = np.asarray(samples.shape) - 2 * HALO - 1
    signs = samples < 0

    n_cells = int(np.prod(cells))
    if triangles is None:
        triangles = _triangle_info(node, axis, faces, normals, cells)
    cell_id, bent = triangles
    # Only cells with a bent triangle can hold a feature or a face point: a sheet of
    # triangles that each bend by under FLAT bends by under 6 FLAT (no polygon has more
    # corners), and a face point needs its two ends' gradients far apart.
    marked = np.zeros(n_cells, bool)
    marked[cell_id[bent]] = True
    near = np.flatnonzero(marked[cell_id])
    # The cells looked at get compact numbers ("slots"): per-cell arrays are that long.
    ids, tri_slot = np.unique(cell_id[near], return_inverse=True)
    tri_slot = tri_slot.ravel()
    tri_cell = np.stack(np.unravel_index(ids[tri_slot], cells), axis=1)
    edges = _boundary_half_edges(node, axis, faces[near], tri_cell)
    edges.slot = tri_slot[edges.triangle]
    edges.triangle = near[edges.triangle]
    m = len(ids)
    single = (np.bincount(edges.slot, minlength=m) - np.bincount(tri_slot, minlength=m)) == 2
    # (one disk: T = B - 2)

    mixed = np.zeros(len(local), bool) if kink is None else kink > KINK
    face_points = _face_points(edges, local, normals, order, cells, signs, single, ids, surface,
                               distance, mixed)
    feature = _feature_cells(edges, normals, m)
    feature_cells = int(np.sum(single & feature))
    feature[face_points.cells] = True
    fan = single & feature
    centres, mass = _cell_points(edges, local, normals, fan, ids, cells, surface, mixed)
    if distance is not None and len(centres):
        centres, keep = _closest_centres(centres, mass, distance, surface)
        # Still off the surface: marching cubes' triangles, unless a face point needs the fan.
        fan_slots = np.flatnonzero(fan)
        forced = np.zeros(m, bool)
        forced[face_points.cells] = True
        drop = ~keep & ~forced[fan_slots]
        fan[fan_slots[drop]] = False
        centres = centres[~drop]
    fan_triangle = np.zeros(len(faces), bool)
    fan_triangle[near] = fan[tri_slot]
    mesh = _assemble(local, faces, fan_triangle, edges, fan, face_points, centres)
    mesh.stats.update(feature_cells=feature_cells)
    return mesh


def _triangle_info(node, axis, faces, normals, cells):
    """What kernels/sample.cl sharp_triangles gives, in NumPy."""
    cell_id = np.ravel_multi_index(_triangle_cells(node, axis, faces).T, cells)
    n = normals[faces]
    dots = np.stack([np.sum(n[:, i] * n[:, (i + 1) % 3], axis=1) for i in range(3)], axis=1)
    return cell_id, dots.min(axis=1) < COS_FLAT


@dataclass
class _HalfEdges:
    """The triangles' half-edges a -> b that lie on a face of their cell."""

    triangle: np.ndarray  # (H,) the triangle each belongs to
    a: np.ndarray
    b: np.ndarray
    cell: np.ndarray  # (H, 3) the cell
    axis: np.ndarray  # (H,) the face's normal axis
    side: np.ndarray  # (H,) 0: the cell's low face on that axis, 1: its high face
    slot: np.ndarray | None = None  # (H,) the cell's compact number


def _triangle_cells(node, axis, faces) -> np.ndarray:
    """The one cell each triangle lies in: on every axis, the cells around a vertex's edge
    start at node - 1 (node, along the edge's own axis); the triangle's is the highest."""
    low = node[faces] - (axis[faces][..., None] != np.arange(3))
    return low.max(axis=1)


def _boundary_half_edges(node, axis, faces, tri_cell) -> _HalfEdges:
    """Two vertices are on one face of their cell when, on some axis that neither edge
    runs along, their nodes agree; that axis is the face's normal."""
    a, b = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    triangle = np.repeat(np.arange(len(faces)), 3)
    others = np.arange(3)
    on = np.take(node, a, axis=0) == np.take(node, b, axis=0)
    on &= (others != axis[a][:, None]) & (others != axis[b][:, None])
    keep = on.any(axis=1)
    face_axis = np.argmax(on[keep], axis=1)
    cell = tri_cell[triangle[keep]]
    side = node[a[keep], face_axis] - cell[np.arange(len(cell)), face_axis]
    return _HalfEdges(triangle[keep], a[keep], b[keep], cell, face_axis, side)


@dataclass
class _FacePoints:
    edge: np.ndarray  # (H,) for each boundary half-edge, its face point's index or -1
    position: np.ndarray  # (P, 3) in the brick's voxel coordinates
    key: np.ndarray  # (P,) local face key
    on_seam: np.ndarray  # (P,) bool
    cells: np.ndarray  # flat ids of the cells that hold one


@cache
def sheets_per_case() -> np.ndarray:
    """How many separate sheets marching cubes (Flying Edges' table) makes in a cell, for
    each of the 256 inside/outside patterns of its corners (bit i*4 + j*2 + k).

    One Flying Edges call meshes all of them: case c in the cell at z = 3c of a row of
    cells (a cell's triangles depend on its own corners only; the cells between hold
    what their corners make and are not counted).  254 calls, one a case, took 0.3 s
    at the start of every sharp run."""
    from . import meshers

    block = np.ones((2, 2, 3 * 256 - 1), np.float32)
    for bit, (i, j, k) in enumerate(np.indices((2, 2, 2)).reshape(3, -1).T):
        inside = (np.arange(256) >> bit) & 1 == 1
        block[i, j, 3 * np.flatnonzero(inside) + k] = -1.0
    verts, faces = meshers.mesh_block(block, "flying-edges")
    node, axis, _ = meshers.edge_of_vertex(verts)
    cell = _triangle_cells(node, axis, faces)
    edges = _boundary_half_edges(node, axis, faces, cell)
    cells = block.shape[2] - 1
    counts = (np.bincount(cell[edges.triangle, 2], minlength=cells)
              - np.bincount(cell[:, 2], minlength=cells)) // 2
    return counts[::3].astype(np.int8)


def _case(signs: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """Marching-cubes case of cells (N, 3) (brick cell coordinates) from the halo'd signs."""
    case = np.zeros(len(cell), np.int32)
    for bit, (i, j, k) in enumerate(np.indices((2, 2, 2)).reshape(3, -1).T):
        c = cell + HALO + (i, j, k)
        case |= signs[c[:, 0], c[:, 1], c[:, 2]].astype(np.int32) << bit
    return case


def _face_points(edges: _HalfEdges, local, normals, order, cells, signs, single, ids,
                 surface, distance, mixed) -> _FacePoints:
    """Face points for the half-edges whose ends' gradients turn by more than the
    flat limit, about half of them: the rest cannot pass the tangent test below
    (unit gradients 2 degrees apart whose projections into the face are at least 0.2
    long are at most asin(0.035 / 0.2) = 10 degrees apart there, not 30), so they
    are left out before the costlier tests."""
    na, nb = normals[edges.a], normals[edges.b]
    cosine = np.einsum("ij,ij->i", na, nb) / np.maximum(
        np.linalg.norm(na, axis=1) * np.linalg.norm(nb, axis=1), 1e-30)
    turned = np.flatnonzero(~(cosine >= COS_FLAT))
    some = _HalfEdges(*(x[turned] for x in (edges.triangle, edges.a, edges.b, edges.cell,
                                            edges.axis, edges.side, edges.slot)))
    found = _tangent_face_points(some, local, normals, order, cells, signs, single, ids,
                                 surface, distance, mixed)
    edge = np.full(len(edges.a), -1)
    edge[turned] = found.edge
    found.edge = edge
    return found


def _tangent_face_points(edges: _HalfEdges, local, normals, order, cells, signs, single, ids,
                         surface, distance, mixed) -> _FacePoints:
    h = len(edges.a)
    none = _FacePoints(np.full(h, -1), np.zeros((0, 3)), np.zeros(0, np.int64),
                       np.zeros(0, bool), np.zeros(0, np.int64))
    if not h:
        return none
    d = edges.axis
    u, v = (d + 1) % 3, (d + 2) % 3
    rows = np.arange(h)
    face_node = edges.cell.copy()
    face_node[rows, d] += edges.side
    # Read the face's two vertices in the order of their global keys: both bricks then
    # compute the same point bit for bit.
    swap = order[edges.a] > order[edges.b]
    first, second = np.where(swap, edges.b, edges.a), np.where(swap, edges.a, edges.b)
    origin2 = np.stack([face_node[rows, u], face_node[rows, v]], axis=1).astype(np.float64)
    pa = np.stack([local[first, u], local[first, v]], axis=1) - origin2
    pb = np.stack([local[second, u], local[second, v]], axis=1) - origin2
    na = np.stack([normals[first, u], normals[first, v]], axis=1)
    nb = np.stack([normals[second, u], normals[second, v]], axis=1)
    la, lb = np.linalg.norm(na, axis=1), np.linalg.norm(nb, axis=1)
    ok = (la > 0.2) & (lb > 0.2)  # a surface almost parallel to the face has no tangent line
    na, nb = na / np.maximum(la, 1e-30)[:, None], nb / np.maximum(lb, 1e-30)[:, None]
    ok &= np.sum(na * nb, axis=1) < COS_FACE
    det = na[:, 0] * nb[:, 1] - na[:, 1] * nb[:, 0]
    ok &= np.abs(det) > 1e-6
    ca, cb = np.sum(na * pa, axis=1), np.sum(nb * pb, axis=1)
    safe = np.where(ok, det, 1.0)
    y = np.stack([(ca * nb[:, 1] - cb * na[:, 1]) / safe, (na[:, 0] * cb - nb[:, 0] * ca) / safe], 1)
    # A sharp edge that runs close outside the face still bends the face's curve towards
    # it: clamp its point into the face.  Any point strictly inside will do for the
    # topology (the triangle a-f-b then holds no corner of the face, so no sample
    # changes side); farther than a voxel out, the tangents belong to something else.
    ok &= np.all((y > -1) & (y < 2), axis=1)
    y = np.clip(y, INSIDE, 1 - INSIDE)
    ok &= single[edges.slot]
    # The two tests that read the samples, on the rows still in the running only.
    rest = np.flatnonzero(ok)
    ok[rest] = ~_ambiguous(signs, face_node[rest], d[rest])
    rest = rest[ok[rest]]
    across = edges.cell[rest].copy()
    across[np.arange(len(rest)), d[rest]] += 2 * edges.side[rest] - 1
    ok[rest] = _single_across(across, cells, signs, single, ids)
    if not ok.any():
        return none
    samples = cells + 1
    key = np.ravel_multi_index(face_node.T, samples).astype(np.int64) * 3 + d
    unique, first_row = np.unique(key[ok], return_index=True)
    picked = np.flatnonzero(ok)[first_row]
    if distance is not None:  # one end's gradient mixes two faces': follow the other's line
        one = np.flatnonzero(mixed[first[picked]] != mixed[second[picked]])
        if len(one):
            rows_ = picked[one]
            use_a = ~mixed[first[rows_]]
            start = np.where(use_a[:, None], pa[rows_], pb[rows_])
            normal = np.where(use_a[:, None], na[rows_], nb[rows_])
            towards = np.where(use_a[:, None], pb[rows_], pa[rows_]) - start
            y[rows_] = _kink_along(start, normal, towards, distance,
                                   lambda q: _face_to_brick(q, face_node[rows_], d[rows_]))
    y = _onto_surface(surface, (pa[picked] + pb[picked]) / 2, y[picked],
                      lambda q: _face_to_brick(q, face_node[picked], d[picked]),
                      lambda b: _brick_to_face(b, face_node[picked], d[picked]), d[picked])
    position = _face_to_brick(y, face_node[picked], d[picked])
    if distance is not None:  # a point the search could not put on the surface: no point
        on = distance(position) <= OFF_SURFACE
        ok &= np.isin(key, unique[on])
        unique, picked, position = unique[on], picked[on], position[on]
        if not ok.any():
            return none
    index = np.searchsorted(unique, key[ok])
    edge = np.full(h, -1)
    edge[ok] = index.ravel()
    on_seam = (face_node[picked, d[picked]] == 0) | (face_node[picked, d[picked]] == cells[d[picked]])
    holders = np.unique(edges.slot[ok])  # both sides' half-edges
    return _FacePoints(edge, position, unique, on_seam, holders)


def _kink_along(start, normal, towards, distance, to_brick, steps=24):
    """Where the surface leaves the tangent line at `start` (face coordinates), walking
    into the face on the side of `towards`: bisection on "still on the surface"."""
    direction = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    direction *= np.where(np.sum(direction * towards, axis=1) < 0, -1.0, 1.0)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(direction > 0, (1 - INSIDE - start) / direction,
                        np.where(direction < 0, (INSIDE - start) / direction, np.inf))
    lo, hi = np.zeros(len(start)), np.maximum(np.min(room, axis=1), 0.0)
    on = lambda s_: distance(to_brick(start + s_[:, None] * direction)) <= OFF_SURFACE / 4  # noqa: E731
    leaves = ~on(hi)
    for _ in range(steps):
        mid = (lo + hi) / 2
        stays = on(mid)
        lo, hi = np.where(stays, mid, lo), np.where(stays, hi, mid)
    point = start + np.where(leaves, lo, hi)[:, None] * direction
    return np.clip(point, INSIDE, 1 - INSIDE)


def _face_to_brick(q, face_node, d):
    """Points q (N, 2) of faces (their first node and normal axis) in brick coordinates."""
    rows = np.arange(len(q))
    out = face_node.astype(np.float64)
    out[rows, (d + 1) % 3] += q[:, 0]
    out[rows, (d + 2) % 3] += q[:, 1]
    return out


def _brick_to_face(b, face_node, d):
    rows = np.arange(len(b))
    return np.stack([b[rows, (d + 1) % 3] - face_node[rows, (d + 1) % 3],
                     b[rows, (d + 2) % 3] - face_node[rows, (d + 2) % 3]], axis=1)


def _onto_surface(surface, inner, point, to_brick, from_brick, plane):
    """Feature points from tangents are exact where the sides are flat, and off the
    surface by their curvature otherwise.  The ray from `inner` (a chord's midpoint, on
    the chamfer) through the point crosses f = 0 near the true corner: take that
    crossing, searched as far as the unit square or cube allows (kept INSIDE it)."""
    if surface is None or not len(point):
        return point
    direction = point - inner
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(direction > 0, (1 - INSIDE - inner) / direction,
                        np.where(direction < 0, (INSIDE - inner) / direction, np.inf))
    reach = np.min(room, axis=1)  # >= 1: the point itself is inside
    far = inner + reach[:, None] * direction
    moved = from_brick(surface(to_brick(inner), to_brick(point), to_brick(far), plane))
    return np.clip(moved, INSIDE, 1 - INSIDE)


def _ambiguous(signs, face_node, d) -> np.ndarray:
    """Faces whose inside corners are on a diagonal: two segments cross them."""
    u, v = (d + 1) % 3, (d + 2) % 3
    rows = np.arange(len(d))
    corner = []
    for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
        c = face_node + HALO
        c[rows, u] += du
        c[rows, v] += dv
        corner.append(signs[c[:, 0], c[:, 1], c[:, 2]])
    s00, s10, s01, s11 = corner
    return (s00 == s11) & (s10 == s01) & (s00 != s10)


def _single_across(across, cells, signs, single, ids) -> np.ndarray:
    """Is the cell on the other side of each face one sheet?  In the brick: counted from
    its triangles; beyond the brick's faces: from its corners' case (the halo)."""
    inside = np.all((across >= 0) & (across < cells), axis=1)
    result = np.zeros(len(across), bool)
    flat = np.ravel_multi_index(across[inside].T, cells)
    slot = np.minimum(np.searchsorted(ids, flat), len(ids) - 1)
    result[inside] = (ids[slot] == flat) & single[slot]  # a cell not looked at: not a feature
    result[~inside] = sheets_per_case()[_case(signs, across[~inside])] == 1
    return result


def _feature_cells(edges: _HalfEdges, normals, m) -> np.ndarray:
    """Cells (slots) whose crossings' gradients spread: one far from their mean."""
    n = normals[edges.a]
    mean = np.stack([np.bincount(edges.slot, weights=n[:, i], minlength=m) for i in range(3)],
                    1).astype(np.float64)  # (bincount of nothing is integer)
    mean /= np.maximum(np.linalg.norm(mean, axis=1), 1e-30)[:, None]
    spread = np.ones(m)
    np.minimum.at(spread, edges.slot, np.sum(n * mean[edges.slot], axis=1))
    return spread < COS_CELL


def _cell_points(edges: _HalfEdges, local, normals, fan, ids, cells, surface,
                 mixed) -> np.ndarray:
    """The quadric error minimiser of every fan cell's crossings, clamped into the cell
    (in the brick's voxel coordinates); one row per fan cell, in slot order."""
    fan_slots = np.flatnonzero(fan)
    if not len(fan_slots):
        return np.zeros((0, 3)), np.zeros((0, 3))
    take = fan[edges.slot]
    slot = np.searchsorted(fan_slots, edges.slot[take])
    corner = np.stack(np.unravel_index(ids[fan_slots], cells), axis=1).astype(np.float64)
    p = local[edges.a[take]] - corner[slot]  # each crossing once per sheet: the starts
    n = normals[edges.a[take]]
    m = len(fan_slots)
    # Mixed normals (their stencil straddled an edge) pull the quadric off the edge; they
    # count only in a cell where every normal is mixed.
    bad = mixed[edges.a[take]]
    all_bad = np.bincount(slot, weights=~bad, minlength=m) == 0
    weight = np.where(bad & ~all_bad[slot], 0.0, 1.0)
    n = n * weight[:, None]
    a = np.zeros((m, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            a[:, i, j] = a[:, j, i] = np.bincount(slot, weights=n[:, i] * n[:, j], minlength=m)
    nd = np.sum(n * p, axis=1)
    b = np.stack([np.bincount(slot, weights=n[:, i] * nd, minlength=m) for i in range(3)], 1)
    count = np.bincount(slot, minlength=m)[:, None]
    mass = np.stack([np.bincount(slot, weights=p[:, i], minlength=m) for i in range(3)], 1) / count
    value, vector = np.linalg.eigh(a)
    kept = value > EIGEN_FLOOR * value[:, -1:]
    residual = b - np.einsum("mij,mj->mi", a, mass)
    along = np.einsum("mji,mj->mi", vector, residual)  # residual in the eigenbasis
    step = np.where(kept, along / np.where(kept, value, 1.0), 0.0)
    x = np.clip(mass + np.einsum("mij,mj->mi", vector, step), INSIDE, 1 - INSIDE)
    moved = np.linalg.norm(x - mass, axis=1) > 1e-9
    x[moved] = _onto_surface(surface, mass[moved], x[moved], lambda q: corner[moved] + q,
                             lambda b: b - corner[moved], np.full(int(moved.sum()), -1))
    return corner + x, corner + mass


def _closest_centres(centres, mass, distance, surface):
    """Where the quadric's point stayed off the surface (its tangent planes disagree),
    the crossings' mean moved onto f = 0 may do better: the nearer of the two to the
    surface, and whether it is within OFF_SURFACE."""
    off = distance(centres)
    worse = np.flatnonzero(off > OFF_SURFACE)
    if len(worse) and surface is not None:
        corner = np.floor(centres[worse])
        other = surface(mass[worse], mass[worse], mass[worse], np.full(len(worse), -1))
        other = corner + np.clip(other - corner, INSIDE, 1 - INSIDE)
        other_off = distance(other)
        better = other_off < off[worse]
        centres[worse[better]] = other[better]
        off[worse[better]] = other_off[better]
    return centres, off <= OFF_SURFACE


def _assemble(local, faces, fan_triangle, edges, fan, fp: _FacePoints, centres) -> SharpMesh:
    """Marching cubes' triangles outside fan cells, then each fan cell's boundary
    half-edges a -> b (or a -> f -> b) joined to its point: (a, b, p) keeps a -> b, so
    the fans are oriented as the triangles they replace."""
    v_mc, v_face = len(local), len(fp.position)
    fan_slots = np.flatnonzero(fan)
    kept_rows = np.flatnonzero(~fan_triangle)
    kept = np.take(faces, kept_rows, axis=0)  # (faster than faces[kept_rows])
    take = fan[edges.slot]
    centre = v_mc + v_face + np.searchsorted(fan_slots, edges.slot[take])
    a, b, f = edges.a[take], edges.b[take], fp.edge[take]
    plain = f < 0
    split = ~plain
    fans = [np.stack([a[plain], b[plain], centre[plain]], 1),
            np.stack([a[split], v_mc + f[split], centre[split]], 1),
            np.stack([v_mc + f[split], b[split], centre[split]], 1)]
    out = np.concatenate([kept, *fans], dtype=np.int32)
    from_triangle = edges.triangle[take]
    origin = np.concatenate([kept_rows, from_triangle[plain], from_triangle[split],
                             from_triangle[split]])
    verts = np.concatenate([local, fp.position, centres])
    stats = {"fan_cells": int(len(fan_slots)), "face_points": int(v_face)}
    split_edges = np.stack([a[split], b[split], v_mc + f[split]], axis=1)
    return SharpMesh(verts, out, fp.key, fp.on_seam, origin, split_edges, stats)


def check_fans(mesh: SharpMesh, marching_vertices: int, cells) -> list[str]:
    """The premises of the no-fold argument: every face point strictly inside its face,
    every cell point strictly inside its cell, and each new triangle with one vertex
    of each kind it should have.  Returns what failed (empty: none)."""
    problems = []
    fp = mesh.local[marching_vertices:marching_vertices + len(mesh.face_keys)]
    axis = mesh.face_keys % 3
    node = np.stack(np.unravel_index(mesh.face_keys // 3, np.asarray(cells) + 1), axis=1)
    rows = np.arange(len(fp))
    off = fp - node
    in_plane = np.abs(off[rows, axis]) == 0
    others = np.ones_like(off, bool)
    others[rows, axis] = False
    within = np.all(np.where(others, (off > 0) & (off < 1), True), axis=1)
    if not np.all(in_plane & within):
        problems.append(f"{int(np.sum(~(in_plane & within)))} face points outside their faces")
    # (np.take: several times faster than fancy indexing for rows of a 2-D array)
    centre_rows = np.flatnonzero((mesh.faces >= marching_vertices + len(fp)).ravel()) // 3
    if np.any(centre_rows[1:] == centre_rows[:-1]):
        problems.append("fan triangles with two cell points")
    tri = np.take(mesh.faces, centre_rows, axis=0)
    centre = np.take(mesh.local, tri[:, 2], axis=0)
    base = np.floor(centre)
    if not np.all((centre - base > 0) & (centre - base < 1)):
        problems.append("cell points on their cell's faces")
    corners = np.take(mesh.local, tri[:, :2], axis=0)
    if not np.all((corners >= base[:, None] - 1e-9) & (corners <= base[:, None] + 1 + 1e-9)):
        problems.append("fan triangles reaching outside their cell")
    return problems
