"""Is the mesh a closed, oriented 2-manifold?  The project's own counts, and manifold3d's.

manifold3d's `status()` alone can be fooled (pinch vertices pass it, and it may
drop triangles silently), so the counts here are computed from the faces
directly: boundary edges, non-manifold edges, edges whose two faces disagree on
orientation, pinch vertices (more than one fan of faces around a vertex), and
zero-area triangles; and manifold3d's triangle count and volume are compared
with ours.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .geometry import face_cross_chunks, index_dtype


@dataclass
class MeshCheck:
    triangles: int
    vertices: int
    edges: int
    boundary_edges: int
    nonmanifold_edges: int
    misoriented_edges: int
    pinch_vertices: int
    degenerate_triangles: int
    components: int
    euler_characteristic: int
    genus: int | None
    volume: float
    area: float
    manifold3d_status: str
    manifold3d_triangles: int | None
    manifold3d_volume: float | None
    problems: list[str] = field(default_factory=list)
    checks: list[str] = field(default_factory=list)  # the checks that ran, by name

    @property
    def watertight(self) -> bool:
        return self.boundary_edges == 0 and self.nonmanifold_edges == 0

    @property
    def manifold(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        d = asdict(self)
        d["watertight"] = self.watertight
        d["manifold"] = self.manifold
        return d


def _half_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end vertex of every half-edge, in the order (face, corner)."""
    end = np.empty_like(faces)
    end[:, :2] = faces[:, 1:]
    end[:, 2] = faces[:, 0]
    return faces.ravel(), end.ravel()


@dataclass
class _Edges:
    count: int
    boundary: int
    nonmanifold: int
    misoriented: int
    twin: np.ndarray | None  # twin half-edge of each half-edge, when every edge has exactly two
    adjacency: object  # the vertex adjacency as a scipy CSR matrix


def _edge_topology(start: np.ndarray, end: np.ndarray, n_vertices: int) -> _Edges:
    """Edge counts and twins from a sparse matrix of half-edges.

    A[a, b] holds the id (+1) of the half-edge a -> b.  SciPy builds it with a
    counting sort, several times faster than sorting edge keys.  On a closed,
    consistently oriented edge-manifold mesh, A and its transpose have the same
    pattern with one half-edge per entry, and then the aligned data arrays pair
    every half-edge with its twin.  Only when that fails are the slower
    diagnostic counts made.
    """
    from scipy import sparse

    n = len(start)
    index_type = index_dtype(n)
    ids = np.arange(1, n + 1, dtype=index_type)
    a = sparse.csr_matrix((ids, (start, end)), shape=(n_vertices, n_vertices))  # sums duplicates
    a.sort_indices()
    at = a.T.tocsr()
    at.sort_indices()
    if (a.nnz == n and at.nnz == n and np.array_equal(a.indptr, at.indptr)
            and np.array_equal(a.indices, at.indices)):
        twin = np.empty(n, dtype=index_type)
        twin[a.data - 1] = at.data - 1
        return _Edges(n // 2, 0, 0, 0, twin, a)
    return _diagnose_edges(start, end, n_vertices, a)


def _diagnose_edges(start, end, n_vertices, adjacency) -> _Edges:
    lo = np.minimum(start, end).astype(np.int64)
    hi = np.maximum(start, end).astype(np.int64)
    _, counts = np.unique(lo * n_vertices + hi, return_counts=True)
    _, dcounts = np.unique(start.astype(np.int64) * n_vertices + end, return_counts=True)
    return _Edges(len(counts), int(np.sum(counts == 1)), int(np.sum(counts > 2)),
                  int(np.sum(dcounts > 1)), None, adjacency)


def _fans_per_vertex(twin: np.ndarray, start: np.ndarray, n_vertices: int) -> np.ndarray:
    """Number of separate fans of faces around each vertex (1 on a manifold).

    The corners around a vertex form cycles under "cross the incoming edge to the
    neighbouring face"; each cycle is one fan.  Corner c of a face starts
    half-edge c, its incoming half-edge is the one before it in the face, and the
    twin of that starts at the same vertex.  Cycles are labelled by their
    smallest corner with pointer doubling: a few vectorised passes.
    """
    n = len(start)
    index = np.arange(n, dtype=twin.dtype)
    to_previous = np.tile(np.array([2, -1, -1], dtype=twin.dtype), n // 3)
    nxt = twin[index + to_previous]
    label = index
    step = nxt
    doublings = 0
    while True:  # after d doublings, fans of up to 2^d corners are labelled
        label = np.minimum(label, label[step])
        doublings += 1
        if doublings >= 3 and np.array_equal(label, label[nxt]):
            break
        step = step[step]
    leaders = np.flatnonzero(label == index)
    return np.bincount(start[leaders], minlength=n_vertices)


def _components(adjacency, symmetric: bool, n_used: int) -> int:
    """Connected parts, from the vertex adjacency; unused vertices are isolated nodes."""
    from scipy.sparse.csgraph import connected_components

    if symmetric:  # strong components of a symmetric pattern are the components, and faster
        count, _ = connected_components(adjacency, directed=True, connection="strong")
    else:
        count, _ = connected_components(adjacency, directed=False)
    return int(count - (adjacency.shape[0] - n_used))


def _manifold3d(verts, faces, with_memory=False, how="construct"):
    """manifold3d's verdict: (status, triangles, volume[, private bytes]).

    how="construct" builds a Manifold (status, triangle count and volume, the
    strict check); how="merge" asks MeshGL.merge() whether any open edge is left
    to close, the cheapest call that proves a mesh closed (no triangle count or
    volume then).
    """
    import manifold3d

    tri = np.ascontiguousarray(faces)
    tri = tri.view(np.uint32) if tri.dtype == np.int32 else tri.astype(np.uint32)
    mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(verts, dtype=np.float32),
                           tri_verts=tri)
    if how == "merge":
        result = ("NoError" if not mesh.merge() else "OpenEdges", None, None)
    else:
        solid = manifold3d.Manifold(mesh)
        status = solid.status()
        name = getattr(status, "name", str(status)).split(".")[-1]
        result = (name, solid.num_tri(), solid.volume())
    return (*result, private_bytes()) if with_memory else result  # measured while it is alive


class _Manifold3dJob:
    """manifold3d in a forked child process, so it runs beside the other work.

    manifold3d holds the GIL for its whole (long) call, so a thread would not
    overlap; a forked child shares the arrays copy-on-write and uses the second
    core.  Where fork is unavailable it runs in this process.
    """

    def __init__(self, verts, faces, how="construct"):
        import multiprocessing as mp

        self._result = None
        self.private = 0  # the child's own memory (not shared with this process), once known
        try:
            ctx = mp.get_context("fork")
        except ValueError:
            self._result = _manifold3d(verts, faces, how=how)
            return
        self._recv, send = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_manifold3d_child, args=(verts, faces, send, how),
                                 daemon=True)
        self._proc.start()
        send.close()

    def result(self):
        if self._result is None:
            try:
                *self._result, self.private = self._recv.recv()
            except EOFError:  # the child died (out of memory, say)
                self._result = ("child process failed", None, None)
            self._proc.join()
        return tuple(self._result)


def _manifold3d_child(verts, faces, send, how):
    try:
        send.send(_manifold3d(verts, faces, with_memory=True, how=how))
    except Exception as e:  # report, never hang the parent
        send.send((f"error: {e}", None, None, 0))


def private_bytes() -> int:
    """This process's private resident memory (Linux), i.e. not shared after a fork."""
    try:
        with open("/proc/self/smaps_rollup") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        return sum(int(fields[k].split()[0]) * 1024 for k in ("Private_Clean", "Private_Dirty"))
    except (OSError, KeyError, ValueError):
        return 0


def check_mesh(verts: np.ndarray, faces: np.ndarray, use_manifold3d: bool = True) -> MeshCheck:
    """Counts and checks for an indexed triangle mesh (verts (V, 3), faces (F, 3))."""
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces)
    faces = faces.astype(index_dtype(len(verts)), copy=False)
    nv = len(verts)
    job = _Manifold3dJob(verts, faces) if use_manifold3d and len(faces) else None

    start, end = _half_edges(faces)
    edges = _edge_topology(start, end, nv)
    volume, area, degenerate = volume_and_area(verts, faces)
    n_used = int(np.count_nonzero(np.bincount(faces.ravel(), minlength=nv)))
    pinch = 0
    if edges.twin is not None:
        pinch = int(np.sum(_fans_per_vertex(edges.twin, start, nv) > 1))
    del start, end
    components = _components(edges.adjacency, edges.twin is not None, n_used) if len(faces) else 0
    chi = int(n_used - edges.count + len(faces))
    closed_manifold = edges.twin is not None and pinch == 0
    genus = (2 * components - chi) // 2 if closed_manifold else None

    problems = _problems(edges, pinch, degenerate, closed_manifold, volume)
    status, m_tris, m_vol = "skipped", None, None
    if job is not None:
        status, m_tris, m_vol = job.result()
        problems += _manifold3d_problems(status, m_tris, m_vol, len(faces), volume)

    return MeshCheck(
        triangles=int(len(faces)), vertices=n_used, edges=edges.count,
        boundary_edges=edges.boundary, nonmanifold_edges=edges.nonmanifold,
        misoriented_edges=edges.misoriented, pinch_vertices=pinch,
        degenerate_triangles=degenerate, components=components, euler_characteristic=chi,
        genus=genus, volume=volume, area=area, manifold3d_status=status,
        manifold3d_triangles=m_tris, manifold3d_volume=m_vol, problems=problems,
        checks=["edge counts (sort-based)"] + (["manifold3d Manifold()"] if job else []))


def volume_and_area(verts, faces, chunk: int = 1 << 20):
    """Signed volume, total area and the number of zero-area triangles (in chunks of faces)."""
    volume, area, degenerate = 0.0, 0.0, 0
    for _, a, cross in face_cross_chunks(verts, faces, chunk):
        areas = 0.5 * np.sqrt(np.einsum("ij,ij->i", cross, cross))
        volume += float(np.einsum("ij,ij->", a, cross) / 6.0)
        area += float(areas.sum())
        degenerate += int(np.sum(areas <= 0))
    return volume, area, degenerate


def _problems(edges, pinch, degenerate, closed_manifold, volume) -> list[str]:
    problems = []
    if edges.boundary:
        problems.append(f"{edges.boundary} boundary edges (the mesh has holes)")
    if edges.nonmanifold:
        problems.append(f"{edges.nonmanifold} edges shared by more than two triangles")
    if edges.misoriented:
        problems.append(f"{edges.misoriented} edges whose triangles disagree on orientation")
    if pinch:
        problems.append(f"{pinch} pinch vertices (parts touching at a single point)")
    return problems + _geometry_problems(degenerate, closed_manifold, volume)


def _geometry_problems(degenerate, closed_manifold, volume) -> list[str]:
    """What the vertices' positions can get wrong in a mesh whose connectivity is sound."""
    problems = [f"{degenerate} zero-area triangles"] if degenerate else []
    if closed_manifold and volume <= 0:
        problems.append(f"the volume is {volume:.6g}: faces point inward")
    return problems


def _manifold3d_problems(status, m_tris, m_vol, triangles, volume) -> list[str]:
    if status != "NoError":
        return [f"manifold3d rejects the mesh: {status}"]
    if m_tris is None:  # merge(): closedness only
        return []
    if m_tris != triangles:
        return [f"manifold3d kept {m_tris} of {triangles} triangles"]
    if abs(m_vol - volume) > 1e-4 * max(abs(volume), 1e-12):
        return [f"manifold3d's volume {m_vol:.6g} differs from {volume:.6g}"]
    return []


def check_certified(topology, geometry: tuple[float, float, int], manifold3d=None,
                    reference: MeshCheck | None = None) -> MeshCheck:
    """A MeshCheck from the marching-cubes certificate (sdfmesh/certify.py).

    geometry: (volume, area, zero-area triangles) of the final vertices.
    manifold3d: a started _Manifold3dJob (merge or construct), or None.
    reference: the general sort-based check of the same mesh (--check strict),
    which must agree with the certificate.
    """
    volume, area, degenerate = geometry
    errors = topology.errors
    closed = not topology.problems
    problems = topology.problems + _geometry_problems(degenerate, closed, volume)
    checks = ["marching-cubes certificate"]
    status, m_tris, m_vol = "skipped", None, None
    if manifold3d is not None:
        status, m_tris, m_vol = manifold3d.result()
        problems += _manifold3d_problems(status, m_tris, m_vol, topology.triangles, volume)
        checks.append("manifold3d MeshGL.merge()" if m_tris is None else "manifold3d Manifold()")
    if reference is not None:
        checks += reference.checks
        same = (reference.genus == (topology.genus if closed else None)
                and reference.components == topology.components and reference.manifold == (
                    closed and not degenerate and volume > 0))
        if not same:
            problems.append("the certificate and the general check disagree: certificate genus "
                            f"{topology.genus}, {topology.components} parts; general check genus "
                            f"{reference.genus}, {reference.components} parts")
        problems += [p for p in reference.problems if p not in problems]
    return MeshCheck(
        triangles=topology.triangles, vertices=topology.vertices,
        edges=3 * topology.triangles // 2 if closed else -1,
        boundary_edges=errors["boundary_edges"], nonmanifold_edges=errors["nonmanifold_edges"],
        misoriented_edges=errors["duplicated_edges"],
        pinch_vertices=errors["face_slots"] + errors["cell_cycles"],
        degenerate_triangles=degenerate, components=topology.components,
        euler_characteristic=topology.euler_characteristic, genus=topology.genus if closed else None,
        volume=volume, area=area, manifold3d_status=status, manifold3d_triangles=m_tris,
        manifold3d_volume=m_vol, problems=problems, checks=checks)
