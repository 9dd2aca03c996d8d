"""The marching-cubes certificate: closed, oriented, manifold, genus, in linear time.

A general validator must sort every edge of the mesh to pair it with its twin.
A marching-cubes mesh needs no sort: each vertex lies on one grid edge (its key),
each triangle in one cell, and each mesh edge on one face of that cell or inside
it.  So a half-edge a -> b can be stored in one of 32 slots of vertex a (one per
grid edge that shares a cell with a's), its twin is found in b's slot for a, and
the fan around a vertex is checked cell by cell (kernels/certify.cl).

The work is per brick, which is how meshes are made (sdfmesh/stream.py):
`Certifier.brick` checks one brick's mesh and returns its counts, its seam
half-edges (those on the brick's outer faces, whose twins are in the next brick)
and its connected parts; `combine` matches the seams by global grid edge, joins
the parts across them and gives genus and components for the whole mesh.
`geometry` adds volume, area and zero-area triangles of the final vertices.

What it proves, given the checks pass: every directed edge occurs once and has
its reverse (closed, consistently oriented, two triangles per edge); at every
vertex the triangles form one fan (no pinch): one segment crosses each face
around the vertex's grid edge, so exactly one fan crosses faces, and no fan
closes inside a cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kernels import read_kernel

SLOTS = 32  # grid edges sharing a cell with a given edge (4 cells x 11 edges, less the shared)
GEOMETRY_CHUNK = 256  # triangles per work-item in mesh_geometry
GROUP = 256  # work-items per work-group
KEY_BITS = 10  # per axis in a brick-local key, so bricks up to 1023 cells
MAX_BRICK_CELLS = (1 << KEY_BITS) - 1

# Error counters, in the order of the E_* indices in kernels/certify.cl.
ERRORS = ("not_in_cell", "repeated_vertex", "duplicated_edges", "nonmanifold_edges",
          "boundary_edges", "wrong_side", "face_slots", "cell_cycles", "seam_overflow", "keys")
E = {name: i for i, name in enumerate(ERRORS)}


def slot_table() -> np.ndarray:
    """SLOT_OF[axis_a * 81 + code * 3 + axis_b]: the slot of b's grid edge around a's, or -1.

    code = ((dx + 1) * 3 + (dy + 1)) * 3 + (dz + 1), the offset of b's first grid
    node from a's.  Slots number the 32 edges of the four cells around a's edge.
    """
    table = np.full(3 * 81, -1, dtype=np.int8)
    for axis in range(3):
        q, r = (axis + 1) % 3, (axis + 2) % 3
        neighbours = set()
        for cq in (-1, 0):
            for cr in (-1, 0):
                cell = np.zeros(3, dtype=int)
                cell[q], cell[r] = cq, cr
                neighbours |= _cell_edges(cell)
        neighbours.discard(((0, 0, 0), axis))
        for slot, (node, b_axis) in enumerate(sorted(neighbours)):
            code = ((node[0] + 1) * 3 + (node[1] + 1)) * 3 + (node[2] + 1)
            table[axis * 81 + code * 3 + b_axis] = slot
        assert len(neighbours) == SLOTS
    return table


def _cell_edges(cell) -> set:
    edges = set()
    for axis in range(3):
        q, r = (axis + 1) % 3, (axis + 2) % 3
        for u in (0, 1):
            for w in (0, 1):
                node = np.array(cell)
                node[q] += u
                node[r] += w
                edges.add((tuple(int(c) for c in node), axis))
    return edges


def certify_source() -> str:
    table = ", ".join(str(int(v)) for v in slot_table())
    return (f"__constant char SLOT_OF[{3 * 81}] = {{{table}}};\n"
            f"#define GEOMETRY_CHUNK {GEOMETRY_CHUNK}\n" + read_kernel("certify.cl"))


def pack_keys(node: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Brick-local keys: i | j << 10 | k << 20 | axis << 30 (uint32)."""
    node = node.astype(np.uint32)
    return (node[:, 0] | (node[:, 1] << 10) | (node[:, 2] << 20)
            | (axis.astype(np.uint32) << 30)).astype(np.uint32)


@dataclass
class BrickTopology:
    """One brick's certificate: counts, seam half-edges and parts."""

    triangles: int
    vertices: int
    errors: np.ndarray  # (len(ERRORS),) int64
    seam_from: np.ndarray  # local vertex ids of the seam half-edges' ends ...
    seam_to: np.ndarray
    seam_part: np.ndarray  # ... and the part (local, 0..parts-1) of each one's triangle
    parts: int
    triangle_part: np.ndarray | None  # (F,) int32 local part of each triangle, when asked for


class Certifier:
    """The certificate kernels, built once on a runtime's device."""

    def __init__(self, runtime):
        self.runtime = runtime
        program = runtime.build(certify_source())
        cl = runtime.cl
        self._scratch_buffers = {}
        # A queue of its own, so that its kernels run beside the sampler's (stream.py).
        self.queue = cl.CommandQueue(runtime.context)
        self._k = {name: cl.Kernel(program, name) for name in (
            "certify_triangles", "certify_edges", "certify_corners", "certify_vertices",
            "label_hook", "label_compress", "mesh_geometry")}

    def _buffer(self, array=None, nbytes=None, fill=None):
        cl = self.runtime.cl
        ctx = self.runtime.context
        if array is not None:
            array = np.ascontiguousarray(array)
            return cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR,
                             hostbuf=array)
        buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, max(4, int(nbytes)))
        if fill is not None:
            cl.enqueue_fill_buffer(self.queue, buf, np.int32(fill), 0, max(4, int(nbytes)))
        return buf

    def _scratch(self, name: str, nbytes: int):
        """A device buffer kept between bricks, grown when a brick needs more.

        The slot tables are never cleared: the kernels check that what a slot
        holds is a half-edge of this brick with the right ends (certify.cl)."""
        have = self._scratch_buffers.get(name)
        if have is None or have.size < nbytes:
            have = self.runtime.cl.Buffer(self.runtime.context, self.runtime.cl.mem_flags.READ_WRITE,
                                          max(4096, int(1.25 * nbytes)))
            self._scratch_buffers[name] = have
        return have

    def _run(self, name, count, *args):
        """One work-item per element, in groups of GROUP (the kernels guard the tail).

        These kernels keep little state per work-item, so large groups are safe,
        and they matter: PoCL pays about a microsecond per group."""
        kernel = self._k[name]
        kernel.set_args(*args)
        size = max(GROUP, -(-int(count) // GROUP) * GROUP)
        self.runtime.cl.enqueue_nd_range_kernel(self.queue, kernel, (size,), (GROUP,))

    def brick(self, keys: np.ndarray, faces: np.ndarray, cells, parts_per_triangle=False
              ) -> BrickTopology:
        """Certify one brick's mesh: keys (V,) uint32 local, faces (F, 3) local ids,
        cells the brick's cell counts (i, j, k)."""
        cl = self.runtime.cl
        q = self.queue
        nv, nf = len(keys), len(faces)
        ci, cj, ck = (np.int32(c) for c in cells)
        i32 = np.int32
        faces_b = self._buffer(np.asarray(faces, dtype=np.int32))
        keys_b = self._buffer(np.asarray(keys, dtype=np.uint32))
        table = self._scratch("table", 4 * SLOTS * nv)
        face_out = self._scratch("face_out", 16 * nv)
        face_in = self._scratch("face_in", 16 * nv)
        tri_cell = self._scratch("tri_cell", 4 * nf)
        twin = self._scratch("twin", 12 * nf)
        room = 3 * nf
        seam = self._scratch("seam", 4 * room)
        errors = self._buffer(nbytes=4 * (len(ERRORS) + 1), fill=0)
        self._run("certify_triangles", nf, faces_b, keys_b, i32(nf), ci, cj, ck, table, tri_cell,
                  face_out, face_in, errors)
        self._run("certify_edges", nf, faces_b, keys_b, i32(nf), ci, cj, ck, table, tri_cell,
                  face_out, face_in, twin, seam, i32(room), errors)
        self._run("certify_corners", nf, faces_b, keys_b, i32(nf), twin, tri_cell, errors)
        self._run("certify_vertices", nv, faces_b, keys_b, i32(nf), i32(nv), ci, cj, ck,
                  face_out, face_in, tri_cell, errors)
        labels = self._labels(twin, nf)
        counts = np.empty(len(ERRORS) + 1, dtype=np.int32)
        cl.enqueue_copy(q, counts, errors)
        n_seam = min(int(counts[-1]), room)
        seam_ids = np.empty(n_seam, dtype=np.int32)
        if n_seam:
            cl.enqueue_copy(q, seam_ids, seam)
        label = np.empty(nf, dtype=np.int32)
        cl.enqueue_copy(q, label, labels)
        # Parts: the roots of the union-find, numbered in order.
        root = label == np.arange(nf, dtype=np.int32)
        number = np.cumsum(root, dtype=np.int32) - 1
        part = number[label]
        faces = np.asarray(faces)
        t, e = seam_ids // 3, seam_ids % 3
        return BrickTopology(
            triangles=nf, vertices=nv, errors=counts[:-1].astype(np.int64),
            seam_from=faces[t, e], seam_to=faces[t, (e + 1) % 3], seam_part=part[t],
            parts=int(root.sum()), triangle_part=part if parts_per_triangle else None)

    def _labels(self, twin, nf):
        """Connected parts over triangles joined by twins: one hooking pass, then every
        label pointed at its root."""
        label = self._buffer(np.arange(nf, dtype=np.int32))
        self._run("label_hook", nf, twin, np.int32(nf), label)
        self._run("label_compress", nf, np.int32(nf), label)
        return label

    def geometry(self, verts: np.ndarray, faces: np.ndarray, centre) -> tuple[float, float, int]:
        """Signed volume, area and zero-area triangles of a mesh (float32 vertices)."""
        cl = self.runtime.cl
        nf = len(faces)
        if not nf:
            return 0.0, 0.0, 0
        acc = np.float64 if self.runtime.info.double else np.float32
        groups = max(GROUP, -(-nf // GEOMETRY_CHUNK // GROUP) * GROUP)  # whole work-groups
        faces_b = self._buffer(np.asarray(faces, dtype=np.int32))
        verts_b = self._buffer(np.asarray(verts, dtype=np.float32))
        volume = self._buffer(nbytes=np.dtype(acc).itemsize * groups)
        area = self._buffer(nbytes=np.dtype(acc).itemsize * groups)
        zeros = self._buffer(nbytes=4 * groups)
        centre = [np.float32(c) for c in centre]
        self._run("mesh_geometry", groups, faces_b, verts_b, np.int32(nf), *centre,
                  volume, area, zeros)
        out = [np.empty(groups, dtype=acc), np.empty(groups, dtype=acc), np.empty(groups, np.int32)]
        for host, dev in zip(out, (volume, area, zeros)):
            cl.enqueue_copy(self.queue, host, dev)
        return float(out[0].sum(dtype=np.float64)), float(out[1].sum(dtype=np.float64)), int(
            out[2].sum())


@dataclass
class Topology:
    """The whole mesh's certificate, from its bricks."""

    triangles: int
    vertices: int
    errors: dict[str, int]
    seam_half_edges: int
    components: int
    euler_characteristic: int
    genus: int | None
    triangle_part: np.ndarray | None = None  # global part of each triangle, when kept
    problems: list[str] = field(default_factory=list)

    @property
    def closed_manifold(self) -> bool:
        return not self.problems


def combine(bricks: list[BrickTopology], seam_keys: list[tuple[np.ndarray, np.ndarray]],
            vertices: int) -> Topology:
    """Join brick certificates: seams matched by global grid edge, parts joined across them.

    seam_keys[b] holds the global keys (int64) of brick b's seam half-edges' ends;
    `vertices` is the welded vertex count of the whole mesh.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    errors = np.sum([b.errors for b in bricks], axis=0) if bricks else np.zeros(len(ERRORS), int)
    offsets = np.cumsum([0] + [b.parts for b in bricks])
    src = np.concatenate([k[0] for k in seam_keys]) if bricks else np.zeros(0, np.int64)
    dst = np.concatenate([k[1] for k in seam_keys]) if bricks else np.zeros(0, np.int64)
    part = (np.concatenate([b.seam_part + offsets[i] for i, b in enumerate(bricks)])
            if bricks else np.zeros(0, np.int64))
    unmatched, repeated, links = _match_seams(src, dst, part)
    errors = dict(zip(ERRORS, (int(v) for v in errors)))
    errors["boundary_edges"] += unmatched
    errors["duplicated_edges"] += repeated
    n_parts = int(offsets[-1])
    graph = coo_matrix((np.ones(len(links[0]), np.int8), links), shape=(n_parts, n_parts))
    components, merged = connected_components(graph, directed=False) if n_parts else (0, None)
    triangles = sum(b.triangles for b in bricks)
    problems = _problems(errors)
    chi = int(vertices - triangles // 2)  # V - E + F with E = 3F/2 on a closed mesh
    genus = (2 * components - chi) // 2 if not problems else None
    triangle_part = None  # only where there are parts to tell apart (specks, volumes)
    if components > 1 and all(b.triangle_part is not None for b in bricks):
        triangle_part = np.concatenate([merged[b.triangle_part + offsets[i]]
                                        for i, b in enumerate(bricks)]).astype(np.int32)
    return Topology(triangles=triangles, vertices=vertices, errors=errors,
                    seam_half_edges=len(src), components=int(components),
                    euler_characteristic=chi, genus=genus, triangle_part=triangle_part,
                    problems=problems)


def _match_seams(src, dst, part):
    """Every seam half-edge a -> b needs exactly one b -> a from the next brick.

    Returns the unmatched and repeated counts and the (part, part) pairs joined.
    """
    if not len(src):
        return 0, 0, (np.zeros(0, np.int64), np.zeros(0, np.int64))
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    forward = src < dst
    order = np.lexsort((forward, hi, lo))
    lo, hi, forward, part = lo[order], hi[order], forward[order], part[order]
    new = np.ones(len(lo), dtype=bool)
    new[1:] = (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])
    starts = np.flatnonzero(new)
    sizes = np.diff(np.append(starts, len(lo)))
    pairs = starts[(sizes == 2)]
    good = ~forward[pairs] & forward[pairs + 1]  # one each way
    unmatched = int(np.sum(sizes == 1))
    repeated = int(np.sum(sizes[sizes > 2] - 2)) + int(np.sum(~good))
    pairs = pairs[good]
    return unmatched, repeated, (part[pairs], part[pairs + 1])


PROBLEM_TEXT = {
    "boundary_edges": "{} boundary edges (the mesh has holes)",
    "nonmanifold_edges": "{} edges shared by more than two triangles",
    "duplicated_edges": "{} edges whose triangles disagree on orientation",
    "face_slots": "{} pinch vertices (the surface passes a grid edge more than once, or not at all)",
    "cell_cycles": "{} pinch vertices (a second fan of triangles closed inside one cell)",
    "repeated_vertex": "{} triangles that use one vertex twice",
    "not_in_cell": "{} triangles whose corners are not on the edges of one cell "
                   "(not a marching-cubes mesh)",
    "wrong_side": "{} edges whose twin lies in the wrong cell (a fold)",
    "keys": "{} vertices sharing a grid edge with another vertex (not welded)",
    "seam_overflow": "{} seam edges beyond the room made for them",
}


def _problems(errors: dict[str, int]) -> list[str]:
    return [PROBLEM_TEXT[name].format(count) for name, count in errors.items() if count]
