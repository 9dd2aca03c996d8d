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
    start = faces.ravel()
    end = faces[:, [1, 2, 0]].ravel()
    return start, end


@dataclass
class _Edges:
    count: int
    boundary: int
    nonmanifold: int
    misoriented: int
    twin: np.ndarray | None  # twin half-edge of each half-edge, when every edge has exactly two


def _edge_topology(start: np.ndarray, end: np.ndarray, n_vertices: int) -> _Edges:
    """Edges from one sort of the undirected edge keys.

    On a closed edge-manifold mesh the sorted keys come in equal pairs, and each
    pair is an edge's two half-edges; only when that fails are the slower
    diagnostic counts made.
    """
    key = np.minimum(start, end) * n_vertices + np.maximum(start, end)
    order = np.argsort(key)
    sk = key[order]
    n = len(sk)
    paired = n % 2 == 0 and np.array_equal(sk[0::2], sk[1::2]) and (
        n < 4 or not np.any(sk[2::2] == sk[1:-1:2]))
    if paired:
        a, b = order[0::2], order[1::2]
        misoriented = int(np.sum(start[a] == start[b]))
        twin = None
        if misoriented == 0:
            twin = np.empty(n, dtype=np.int64)
            twin[a], twin[b] = b, a
        return _Edges(n // 2, 0, 0, misoriented, twin)
    run_starts = np.flatnonzero(np.r_[True, sk[1:] != sk[:-1]])
    counts = np.diff(np.r_[run_starts, n])
    _, dcounts = np.unique(start * n_vertices + end, return_counts=True)
    return _Edges(len(counts), int(np.sum(counts == 1)), int(np.sum(counts > 2)),
                  int(np.sum(dcounts > 1)), None)


def _fans_per_vertex(twin: np.ndarray, start: np.ndarray, n_vertices: int) -> np.ndarray:
    """Number of separate fans of faces around each vertex (1 on a manifold).

    The corners around a vertex form cycles under "cross the incoming edge to the
    neighbouring face"; each cycle is one fan.  Corner c of a face starts
    half-edge c, its incoming half-edge is the one before it in the face, and the
    twin of that starts at the same vertex.  Cycles are labelled by their
    smallest corner with pointer doubling: a few vectorised passes.
    """
    n = len(start)
    index = np.arange(n, dtype=np.int32)  # int32 halves the memory traffic of the gathers
    corner = np.tile(np.array([2, -1, -1], dtype=np.int32), n // 3)  # to the previous corner
    nxt = twin.astype(np.int32)[index + corner]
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


def _components(faces: np.ndarray, n_vertices: int) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = faces[:, [0, 1, 2]].ravel()
    b = faces[:, [1, 2, 0]].ravel()
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n_vertices, n_vertices))
    count, labels = connected_components(graph, directed=False)
    used = np.zeros(n_vertices, dtype=bool)
    used[faces.ravel()] = True
    return int(len(np.unique(labels[used])))


def _manifold3d(verts, faces):
    import manifold3d

    mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(verts, dtype=np.float32),
                           tri_verts=np.ascontiguousarray(faces, dtype=np.uint32))
    solid = manifold3d.Manifold(mesh)
    status = solid.status()
    name = getattr(status, "name", str(status)).split(".")[-1]
    return name, solid.num_tri(), solid.volume()


def check_mesh(verts: np.ndarray, faces: np.ndarray, use_manifold3d: bool = True) -> MeshCheck:
    """Counts and checks for an indexed triangle mesh (verts (V, 3), faces (F, 3))."""
    faces = np.asarray(faces, dtype=np.int64)
    verts = np.asarray(verts, dtype=np.float64)
    nv = len(verts)
    start, end = _half_edges(faces)
    edges = _edge_topology(start, end, nv)
    boundary, nonmanifold, misoriented = edges.boundary, edges.nonmanifold, edges.misoriented

    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    u, w = b - a, c - a
    cross = np.stack([u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1], u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2],
                      u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]], axis=1)  # np.cross is 3x slower
    areas = 0.5 * np.sqrt(np.einsum("ij,ij->i", cross, cross))
    degenerate = int(np.sum(areas <= 0) + np.sum((faces[:, 0] == faces[:, 1]) |
                                                 (faces[:, 1] == faces[:, 2]) |
                                                 (faces[:, 0] == faces[:, 2])))
    volume = float(np.sum(np.einsum("ij,ij->i", a, cross)) / 6.0)

    n_used = int(np.count_nonzero(np.bincount(faces.ravel(), minlength=nv)))
    pinch = 0
    if edges.twin is not None and len(faces):
        pinch = int(np.sum(_fans_per_vertex(edges.twin, start, nv) > 1))
    components = _components(faces, nv) if len(faces) else 0
    chi = int(n_used - edges.count + len(faces))
    closed_manifold = boundary == 0 and nonmanifold == 0 and misoriented == 0 and pinch == 0
    genus = (2 * components - chi) // 2 if closed_manifold else None

    problems = []
    if boundary:
        problems.append(f"{boundary} boundary edges (the mesh has holes)")
    if nonmanifold:
        problems.append(f"{nonmanifold} edges shared by more than two triangles")
    if misoriented:
        problems.append(f"{misoriented} edges whose triangles disagree on orientation")
    if pinch:
        problems.append(f"{pinch} pinch vertices (parts touching at a single point)")
    if degenerate:
        problems.append(f"{degenerate} zero-area triangles")
    if closed_manifold and volume <= 0:
        problems.append(f"the volume is {volume:.6g}: faces point inward")

    status, m_tris, m_vol = "skipped", None, None
    if use_manifold3d and len(faces):
        status, m_tris, m_vol = _manifold3d(verts, faces)
        if status != "NoError":
            problems.append(f"manifold3d rejects the mesh: {status}")
        elif m_tris != len(faces):
            problems.append(f"manifold3d kept {m_tris} of {len(faces)} triangles")
        elif abs(m_vol - volume) > 1e-4 * max(abs(volume), 1e-12):
            problems.append(f"manifold3d's volume {m_vol:.6g} differs from {volume:.6g}")

    return MeshCheck(
        triangles=int(len(faces)), vertices=n_used, edges=edges.count,
        boundary_edges=boundary, nonmanifold_edges=nonmanifold, misoriented_edges=misoriented,
        pinch_vertices=pinch, degenerate_triangles=degenerate, components=components,
        euler_characteristic=chi, genus=genus, volume=volume, area=float(areas.sum()),
        manifold3d_status=status, manifold3d_triangles=m_tris, manifold3d_volume=m_vol,
        problems=problems)
