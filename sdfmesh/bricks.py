"""The unit of meshing work: one brick of the grid, sampled, meshed and certified.

A brick is a box of cells; neighbouring bricks share one layer of samples, so a
vertex on the face between two bricks is computed by both, on the same grid
edge, from the same two samples, and the two copies weld by their grid edge's
key (integer equality, no distance tolerance).  `mesh_brick(compiled, plan,
index)` needs nothing but the scene's compiled kernels, the plan and the brick
index, and returns everything the whole mesh needs from that brick: vertices
keyed by global grid edge, triangles, the brick's certificate and its seam
half-edges.  One process streams bricks through it (sdfmesh/stream.py); a
cluster can map it over workers unchanged.

Inside a brick, sub-bricks of SUB cells that cannot hold surface (Lipschitz:
|f(centre)| > L * half-diagonal) are not evaluated (kernels/sample.cl,
sample_brick), and a brick with no sub-brick near the surface is skipped whole.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import certify, meshers, sharp
from .errors import NothingToMesh
from .grid import TIE_SHIFT, Grid
from .interface import LANES, SAMPLE_BRICK
from .sampling import Evaluator, raise_first_non_finite

BRICK = 128  # cells per brick edge: 8.6 MB of float32 samples, one Flying Edges call
SUB = 16  # cells per pruning sub-brick edge (a multiple of LANES)
SURFACE_SAMPLE = 2048  # vertices kept per simplified brick, to measure the result against
NEAR_SAMPLES = 2048  # samples near the surface kept per brick (at most), for the float32 check


@dataclass(frozen=True)
class BrickPlan:
    """The grid cut into bricks of `cells` cells, pruned in sub-bricks of `sub`."""

    grid: Grid
    cells: int = BRICK
    sub: int = SUB
    lipschitz: float = 1.0
    tie: float = 0.0
    sharp: bool = False  # give edges and corners back (sdfmesh/sharp.py)
    tolerance: float = 0.0  # > 0: each brick simplified within this distance (sdfmesh/simplify.py)

    def __post_init__(self):
        if self.sub % LANES or self.sub < LANES:
            raise ValueError(f"sub-bricks must be a multiple of {LANES} cells, got {self.sub}")
        if not 1 <= self.cells <= certify.MAX_BRICK_CELLS:
            raise ValueError(f"bricks must have 1 to {certify.MAX_BRICK_CELLS} cells, got {self.cells}")

    @property
    def counts(self) -> tuple[int, int, int]:
        return tuple(-(-(s - 1) // self.cells) for s in self.grid.shape)

    def __len__(self) -> int:
        return int(np.prod(self.counts))

    def start(self, index: int) -> np.ndarray:
        """Grid index of the brick's first sample."""
        return np.array(np.unravel_index(index, self.counts)) * self.cells

    @property
    def centre(self) -> np.ndarray:
        """The grid's centre: every brick's volume is summed about this one point."""
        return self.grid.origin + self.grid.h * (np.asarray(self.grid.shape) - 1) / 2.0

    def samples(self, index: int) -> np.ndarray:
        """Samples along each axis: cells + 1, fewer at the grid's far end."""
        return np.minimum(self.cells + 1, np.asarray(self.grid.shape) - self.start(index))

    @property
    def lipschitz_finite(self) -> float:
        """L, or 1 where pruning is off (dense sampling plans L = inf)."""
        return self.lipschitz if np.isfinite(self.lipschitz) else 1.0

    @property
    def halo(self) -> int:
        """Layers of samples read around each brick: sharp features need to know the
        cells next door."""
        return sharp.HALO if self.sharp else 0

    def sampled_extent(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """First grid index and sample counts of what is sampled for a brick, halo included."""
        return self.start(index) - self.halo, self.samples(index) + 2 * self.halo


@dataclass
class BrickMesh:
    """What one brick gives the whole mesh."""

    index: int
    verts: np.ndarray  # (V, 3) float32, scene units
    keys: np.ndarray  # (V,) int64 global grid-edge key of each vertex
    on_seam: np.ndarray  # (V,) bool: on the brick's outer faces (shared with a neighbour)
    faces: np.ndarray  # (F, 3) int32, indices into verts (marching cubes' until certified)
    topology: certify.BrickTopology | None
    seam_keys: tuple[np.ndarray, np.ndarray]  # global keys of the seam half-edges' ends
    near_values: np.ndarray  # a few samples near the surface and their grid indices,
    near_index: np.ndarray  # for the float32 sign check
    local_keys: np.ndarray | None = None  # brick-local keys for the certificate, until it runs
    evaluated: int = 0  # SDF evaluations this brick took
    geometry: tuple[float, float, int] = (0.0, 0.0, 0)  # volume, area, zero-area triangles
    max_value: float = 0.0  # the largest |f| at a vertex: how far vertices are from f = 0
    timings: dict[str, float] = field(default_factory=dict)
    sharpened: tuple | None = None  # (verts, keys, on_seam, faces, origin): the sharp mesh,
    # which takes the place of marching cubes' once that is certified (origin: the
    # marching-cubes triangle each comes from, for its part)
    sharp_stats: dict = field(default_factory=dict)
    sharp_input: tuple | None = None  # (samples with halo, node, axis, keys) until it is sharpened
    face_error: np.ndarray | None = None  # (F,) after simplification: each face's distance bound
    surface_sample: np.ndarray | None = None  # a few vertices from before it, to measure against
    triangles_meshed: int = 0  # triangles before simplification


def global_keys(node: np.ndarray, axis: np.ndarray, shape) -> np.ndarray:
    """((i * ny + j) * nz + k) * 3 + axis, for global grid nodes."""
    _, ny, nz = shape
    node = node.astype(np.int64)
    return ((node[:, 0] * ny + node[:, 1]) * nz + node[:, 2]) * 3 + axis


class BrickSampler:
    """Samples one brick with pruning, on the evaluator's device."""

    def __init__(self, evaluator: Evaluator):
        self.evaluator = evaluator
        # A kernel object of its own: samplers that share an evaluator set arguments apart.
        self._kernel = evaluator.runtime.cl.Kernel(evaluator.program, "sample_brick")

    def near(self, plan: BrickPlan, index: int) -> tuple[np.ndarray, np.ndarray, tuple]:
        """Which sub-bricks may hold surface, and the SDF at their centres."""
        grid, sub = plan.grid, plan.sub
        start, samples = plan.sampled_extent(index)
        counts = tuple(int(c) for c in -(-(samples - 1) // sub))
        first = np.indices(counts).reshape(3, -1).T * sub
        last = np.minimum(first + sub, samples - 1)
        centres = grid.origin + grid.h * (start + (first + last) / 2.0)
        half_diagonal = 0.5 * grid.h * np.linalg.norm(last - first, axis=1)
        d = self.evaluator.points(centres)
        # Room for float32 rounding of the centre value and for the tie rule.
        margin = 2 * plan.tie + 1e-5 * (np.abs(d) + np.linalg.norm(centres, axis=1) + grid.h)
        near = np.abs(d) <= plan.lipschitz * half_diagonal + margin
        return near, d, counts

    def sample(self, plan: BrickPlan, index: int, near, centre_values, counts) -> np.ndarray:
        ev = self.evaluator
        cl, queue, compiled = ev.runtime.cl, ev.runtime.queue, ev.compiled
        grid = plan.grid
        start, samples = plan.sampled_extent(index)
        ni, nj, nk = (int(s) for s in samples)
        out = np.empty((ni, nj, nk), dtype=ev.dtype)
        near_b = compiled.input(np.asarray(near, dtype=np.uint8))
        centre_b = compiled.input(np.asarray(centre_values, dtype=ev.dtype))
        bad = np.array([np.iinfo(np.int32).max], dtype=np.int32)
        bad_b = cl.Buffer(ev.runtime.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR,
                          hostbuf=bad)
        out_b = compiled.buffer(out.nbytes, cl.mem_flags.WRITE_ONLY)  # not USE_HOST_PTR: see grid()
        (i0, j0, k0), (si, sj, sk) = start, counts
        (ox, oy, oz), (sx, sy, sz) = grid.origin, (c * grid.h for c in TIE_SHIFT)
        SAMPLE_BRICK.bind(self._kernel, ev.dtype, out=out_b, P=compiled.params, i0=i0, j0=j0,
                          k0=k0, ni=ni, nj=nj, nk=nk, sub=plan.sub, si=si, sj=sj, sk=sk,
                          near=near_b, centre_value=centre_b, ox=ox, oy=oy, oz=oz, h=grid.h,
                          tie=plan.tie, shift_x=sx, shift_y=sy, shift_z=sz, bad=bad_b)
        from .runtime import launch

        rows = -(-ni * nj // 16) * 16  # whole work-groups: an odd row count would give groups of 1
        launch(queue, self._kernel, (rows, -(-nk // LANES)))
        cl.enqueue_copy(queue, out, out_b)
        cl.enqueue_copy(queue, bad, bad_b)
        if bad[0] != np.iinfo(np.int32).max:
            raise_first_non_finite(out, start, grid)
        ev.evaluations += int(near.sum()) * plan.sub ** 3
        return out


def _surface_at_the_edge() -> NothingToMesh:
    return NothingToMesh("the surface reaches the edge of the grid, so the mesh would be open; "
                         "the scene's bounds are too small for it (give larger [mesh] bounds)")


def _check_grid_boundary(block, start, grid):
    """Samples on the grid's outer faces must be outside, or the mesh would be open."""
    last = np.asarray(grid.shape) - 1
    for axis in range(3):
        sides = []
        if start[axis] == 0:
            sides.append(np.take(block, 0, axis=axis))
        if start[axis] + block.shape[axis] - 1 == last[axis]:
            sides.append(np.take(block, -1, axis=axis))
        if any(float(s.min()) <= 0 for s in sides):
            raise _surface_at_the_edge()


class BrickMesher:
    """Everything one process needs to mesh bricks: sampler, mesher, certificate kernels."""

    def __init__(self, evaluator: Evaluator, mesher: str = "flying-edges", keep_parts: bool = False):
        self.sampler = BrickSampler(evaluator)
        self.mesher = meshers.check_mesher(mesher)
        self.certifier = certify.Certifier(evaluator.runtime)
        self.keep_parts = keep_parts
        self.rng = np.random.default_rng(0)
        self._hermite = None

    @property
    def hermite(self) -> sharp.HermiteSampler:
        """Sharp features' kernels, on an evaluator and a queue of their own (made when first
        asked for): stream.py sharpens one brick while the sampler's kernels run the next."""
        if self._hermite is None:
            ev = self.sampler.evaluator
            own = Evaluator(ev.root, precision=ev.compiled.precision,
                            runtime=ev.runtime.with_own_queue(), generated=ev.generated)
            self._hermite = sharp.HermiteSampler(own)
        return self._hermite

    @property
    def side_evaluations(self) -> int:
        """SDF evaluations made by the sharp features' evaluator (beside the sampler's)."""
        return 0 if self._hermite is None else self._hermite.evaluator.evaluations


def mesh_brick(worker: BrickMesher, plan: BrickPlan, index: int) -> BrickMesh | None:
    """Sample, mesh (sharpen) and certify one brick; None when it cannot hold surface (not
    sampled)."""
    piece = sample_and_mesh(worker, plan, index)
    return piece if piece is None else certify_brick(worker, plan, piece)


def sample_and_mesh(worker: BrickMesher, plan: BrickPlan, index: int) -> BrickMesh | None:
    """The first half of a brick's work: samples, marching cubes, keys, vertex errors.

    It uses the sampler's kernels and queue only; the second half (sharp features,
    the certificate) uses kernels and queues of its own, so two bricks can be in
    flight at once (stream.py).  With sharp features the samples stay with the
    piece until sharpen_brick has used them."""
    timings = {}
    clock = time.perf_counter()
    evaluator = worker.sampler.evaluator
    evaluated_before = evaluator.evaluations
    grid = plan.grid
    start = plan.start(index)
    near, centre_values, counts = worker.sampler.near(plan, index)
    touches_edge = bool(np.any(start == 0) or np.any(start + plan.samples(index) == grid.shape))
    if not near.any():
        if touches_edge and np.any(centre_values < 0):
            raise _surface_at_the_edge()
        return None
    sampled = worker.sampler.sample(plan, index, near, centre_values, counts)
    halo = plan.halo
    block = sampled[halo:-halo, halo:-halo, halo:-halo] if halo else sampled
    timings["sample"] = time.perf_counter() - clock
    if touches_edge:
        _check_grid_boundary(block, start, grid)
    near_values, near_index = _near_samples(block, grid.h, worker.rng)
    piece = BrickMesh(index=index, verts=np.zeros((0, 3), np.float32), keys=np.zeros(0, np.int64),
                      on_seam=np.zeros(0, bool), faces=np.zeros((0, 3), np.int32), topology=None,
                      seam_keys=(np.zeros(0, np.int64),) * 2, near_values=near_values,
                      near_index=near_index + start, timings=timings)
    piece.evaluated = evaluator.evaluations - evaluated_before
    if not (float(block.min()) < 0 < float(block.max())):  # sampled, but no surface after all
        return piece

    clock = time.perf_counter()
    local, faces = meshers.mesh_block(np.ascontiguousarray(block), worker.mesher)
    del block
    node, axis, on_edge = meshers.edge_of_vertex(local)
    if worker.mesher != "flying-edges":  # Flying Edges welds its own output
        node, axis, on_edge, local, faces = meshers.weld_by_edge(node, axis, on_edge, local, faces)
    cells = plan.samples(index) - 1
    piece.on_seam = _on_brick_faces(node, axis, cells) & on_edge
    piece.keys = global_keys(node + start, axis, grid.shape)
    if plan.sharp:
        piece.sharp_input = (sampled, node, axis, piece.keys.copy())
    del sampled
    piece.keys[~on_edge] = -1  # never looked up: only seam vertices are
    piece.verts = _scene_units(grid, start, local)
    piece.faces = faces
    piece.local_keys = certify.pack_keys(node, axis) if on_edge.all() else None
    timings["mesh"] = time.perf_counter() - clock
    piece.evaluated = evaluator.evaluations - evaluated_before
    if not (plan.sharp or plan.tolerance):  # else measured on the vertices that stay
        _measure_vertices(evaluator, piece, piece.verts)
    return piece


def sharpen_brick(worker: BrickMesher, plan: BrickPlan, piece: BrickMesh) -> BrickMesh:
    """With sharp features, the brick's sharp mesh from its samples (they are let go
    after), and the SDF at its vertices; on the sharp features' own kernels and queue."""
    if piece.sharp_input is None:
        return piece
    sampled, node, axis, keys = piece.sharp_input
    piece.sharp_input = None
    evaluator = worker.hermite.evaluator
    evaluated_before = evaluator.evaluations
    clock = time.perf_counter()
    piece.sharpened, piece.sharp_stats = _sharpen(worker, plan, plan.start(piece.index), sampled,
                                                  node, axis, piece.faces, keys)
    del sampled
    piece.timings["sharp"] = time.perf_counter() - clock
    piece.evaluated += evaluator.evaluations - evaluated_before
    if not plan.tolerance:  # else measured on the vertices that stay
        _measure_vertices(evaluator, piece, piece.sharpened[0])
    return piece


def _measure_vertices(evaluator: Evaluator, piece: BrickMesh, verts: np.ndarray):
    """The largest |f| at the brick's vertices (the report's vertex error)."""
    before, clock = evaluator.evaluations, time.perf_counter()
    piece.max_value = float(np.abs(evaluator.points(verts)).max())
    piece.evaluated += evaluator.evaluations - before
    piece.timings["measure"] = piece.timings.get("measure", 0.0) + time.perf_counter() - clock


def certify_brick(worker: BrickMesher, plan: BrickPlan, piece: BrickMesh) -> BrickMesh:
    """The second half: sharp features (when asked for), the brick's certificate, its
    simplification (with a tolerance) and its volume and area."""
    sharpen_brick(worker, plan, piece)
    certify_only(worker, plan, piece)
    simplify_brick(plan, piece)
    return measure_brick(worker, plan, piece)


def certify_only(worker: BrickMesher, plan: BrickPlan, piece: BrickMesh) -> BrickMesh:
    """The brick's certificate (and its sharp vertices taken in).

    The certificate needs every vertex on a grid edge; without it (scikit-image's
    vertices inside ambiguous cells) the general check judges the whole mesh."""
    if not len(piece.faces):
        return piece
    clock = time.perf_counter()
    if piece.local_keys is not None:
        cells = plan.samples(piece.index) - 1
        piece.topology = worker.certifier.brick(piece.local_keys, piece.faces, cells,
                                                parts_per_triangle=worker.keep_parts)
        piece.seam_keys = (piece.keys[piece.topology.seam_from], piece.keys[piece.topology.seam_to])
        piece.local_keys = None
    if piece.sharpened is not None:
        _take_sharp(piece)  # and its seam half-edges, split where face points are
    piece.timings["certify"] = time.perf_counter() - clock
    return piece


def simplify_brick(plan: BrickPlan, piece: BrickMesh, simplify=None) -> BrickMesh:
    """With a tolerance, the certified brick simplified (NumPy only: no OpenCL queue,
    so it may run beside the next bricks' kernels).  simplify: simplify.simplify or
    what stands for it (simplify_worker.SimplifierProcess.simplify)."""
    if plan.tolerance > 0 and len(piece.faces):
        clock = time.perf_counter()
        _simplify(piece, plan.tolerance, simplify, _seam_faces(plan, piece))
        piece.timings["simplify"] = time.perf_counter() - clock
    return piece


def measure_brick(worker: BrickMesher, plan: BrickPlan, piece: BrickMesh) -> BrickMesh:
    """The brick's volume, area and zero-area triangles (the certifier's kernels); after
    simplifying, also the SDF at the vertices kept (a few of the sharp or marching
    vertices: measured here rather than at all of them before).  On the main thread
    of stream.py, where the sharp features' evaluator runs."""
    if not len(piece.faces):
        return piece
    clock = time.perf_counter()
    piece.geometry = worker.certifier.geometry(piece.verts, piece.faces, plan.centre)
    piece.timings["certify"] = piece.timings.get("certify", 0.0) + time.perf_counter() - clock
    if plan.tolerance:
        _measure_vertices(worker.hermite.evaluator, piece, piece.verts)
    return piece


def _simplify(piece: BrickMesh, tolerance: float, simplify=None, seams=None):
    """The brick simplified with its seam locked, so that it still welds to its
    neighbours vertex for vertex; its certificate follows (the simplifier keeps the
    topology: the same parts, and V - F/2 is recounted)."""
    if simplify is None:
        from .simplify import simplify

    pick = np.random.default_rng(piece.index).choice(len(piece.verts), SURFACE_SAMPLE)
    piece.surface_sample = piece.verts[pick]
    piece.triangles_meshed = len(piece.faces)
    out = simplify(piece.verts, piece.faces, tolerance, locked=piece.on_seam, seams=seams)
    source = out.source_vertex
    top = piece.topology
    if top is not None:
        if top.triangle_part is not None:
            vertex_part = np.zeros(len(piece.verts), np.int32)
            vertex_part[piece.faces.ravel()] = np.repeat(top.triangle_part, 3)
            top.triangle_part = vertex_part[source[out.faces[:, 0]]]
        top.vertices, top.triangles = len(source), len(out.faces)
    piece.verts = np.ascontiguousarray(out.vertices, dtype=np.float32)
    piece.keys, piece.on_seam = piece.keys[source], piece.on_seam[source]
    piece.faces = np.ascontiguousarray(out.faces, dtype=np.int32)
    piece.face_error = out.face_error


def _seam_faces(plan: BrickPlan, piece: BrickMesh) -> np.ndarray:
    """Which faces of its brick (bits 2 d + side) each seam vertex lies on (0 elsewhere).
    Seam vertices lie in the face planes exactly (grid edges and face points there)."""
    grid = plan.grid
    rows = np.flatnonzero(piece.on_seam)  # (a few per cent of the vertices)
    g = (piece.verts[rows].astype(np.float64) - grid.origin) / grid.h - plan.start(piece.index)
    cells = plan.samples(piece.index) - 1
    bits = np.zeros(len(rows), np.uint8)
    for d in range(3):
        bits |= (np.abs(g[:, d]) < 1e-3).astype(np.uint8) << (2 * d)
        bits |= (np.abs(g[:, d] - cells[d]) < 1e-3).astype(np.uint8) << (2 * d + 1)
    mask = np.zeros(len(piece.verts), np.uint8)
    mask[rows] = bits
    return mask


def _scene_units(grid, start, local) -> np.ndarray:
    """float32 positions from brick voxel coordinates; the sum is exact in float64, so two
    bricks give a shared vertex the same position."""
    x = local.astype(np.float64)  # in place from here: grid.origin + grid.h * (local + start)
    x += start
    x *= grid.h
    x += grid.origin
    return x.astype(np.float32)


def _sharpen(worker: BrickMesher, plan: BrickPlan, start, sampled, node, axis, faces, keys):
    """Hermite data for every vertex, then face and cell points (sdfmesh/sharp.py)."""
    if worker.mesher != "flying-edges":
        raise ValueError("sharp features need Flying Edges' vertices, one per grid edge")
    halo = plan.halo
    rows = np.arange(len(node))
    # Each edge's two samples by flat index (np.take: faster than indexing by three arrays).
    strides = np.array([sampled.shape[1] * sampled.shape[2], sampled.shape[2], 1])  # C order
    first = (node[:, 0] + halo) * strides[0]  # (an integer matmul is no faster than a loop)
    first += (node[:, 1] + halo) * strides[1]
    first += node[:, 2] + halo
    fa = np.take(sampled, first)
    fb = np.take(sampled, first + strides[axis])
    t, normals, kink = worker.hermite.edges(node + start, axis, fa, fb, plan.grid)
    grid = plan.grid

    def surface(inner, point, far, plane):  # brick voxel coordinates in and out
        scene = [grid.origin + grid.h * (start + q) for q in (inner, point, far)]
        tolerance = sharp.ON_SURFACE * grid.h * plan.lipschitz_finite
        moved = worker.hermite.onto_surface(*scene, tolerance, plane, sharp.GRADIENT_STEP * grid.h)
        return (moved - grid.origin) / grid.h - start

    def distance(points):  # brick voxel coordinates -> |f| / L in voxels
        values = worker.hermite.evaluator.points(grid.origin + grid.h * (start + points))
        return np.abs(values) / (plan.lipschitz_finite * grid.h)

    cells = np.asarray(sampled.shape) - 2 * halo - 1
    local = node.astype(np.float64)
    local.reshape(-1)[3 * rows + axis] += t  # (a flat index: faster than [rows, axis])
    triangles = worker.hermite.triangles(faces, local, normals, cells)
    mesh = sharp.sharpen(sampled, node, axis, faces, local, normals, order=keys, surface=surface,
                         triangles=triangles, kink=kink, distance=distance)
    problems = sharp.check_fans(mesh, len(node), cells)
    if problems:  # the construction's premises: a bug, never the user's input
        raise RuntimeError("sharp features broke their own rules: " + "; ".join(problems))
    marching = len(node)
    face_nodes = np.stack(np.unravel_index(mesh.face_keys // 3, cells + 1), axis=1)
    face_keys = (3 * plan.grid.samples
                 + global_keys(face_nodes + start, mesh.face_keys % 3, plan.grid.shape))
    cell_points = len(mesh.local) - marching - len(face_keys)
    all_keys = np.concatenate([keys, face_keys, np.full(cell_points, -1, np.int64)])
    seam_node = _on_brick_faces(node, axis, cells)
    on_seam = np.concatenate([seam_node, mesh.face_on_seam, np.zeros(cell_points, bool)])
    verts = _scene_units(plan.grid, start, mesh.local)
    return (verts, all_keys, on_seam, mesh.faces, mesh.origin, mesh.split), mesh.stats


def _take_sharp(piece: BrickMesh):
    """The certified marching-cubes mesh gives way to its sharp version: the same
    topology (sdfmesh/sharp.py says why), other triangles."""
    verts, keys, on_seam, faces, origin, split = piece.sharpened
    if piece.topology is not None:
        _split_seams(piece.topology, split, keys, len(verts))
        piece.seam_keys = (keys[piece.topology.seam_from], keys[piece.topology.seam_to])
    keys = keys.copy()
    keys[~on_seam] = -1
    piece.verts, piece.keys, piece.on_seam, piece.faces = verts, keys, on_seam, faces
    if piece.topology is not None:
        top = piece.topology
        top.vertices = len(verts)
        top.triangles = len(faces)
        if top.triangle_part is not None:
            top.triangle_part = top.triangle_part[origin]
    piece.sharpened = None


def _split_seams(top: certify.BrickTopology, split, keys, vertices):
    """A seam half-edge a -> b with a face point f is now a -> f and f -> b: the seam
    check across bricks then also proves that both sides put the same face points."""
    if not len(split) or not len(top.seam_from):
        return
    packed = top.seam_from.astype(np.int64) * vertices + top.seam_to
    split_packed = split[:, 0].astype(np.int64) * vertices + split[:, 1]
    order = np.argsort(split_packed)
    at = np.minimum(np.searchsorted(split_packed[order], packed), len(order) - 1)
    hit = split_packed[order][at] == packed
    f = split[order[at[hit]], 2]
    top.seam_from = np.concatenate([top.seam_from[~hit], top.seam_from[hit], f])
    top.seam_to = np.concatenate([top.seam_to[~hit], f, top.seam_to[hit]])
    top.seam_part = np.concatenate([top.seam_part[~hit], top.seam_part[hit], top.seam_part[hit]])


def _on_brick_faces(node, axis, cells) -> np.ndarray:
    """Vertices on the brick's outer faces: their edge lies in a face plane of the brick."""
    seam = np.zeros(len(node), dtype=bool)
    for d in range(3):
        in_plane = axis != d
        seam |= in_plane & ((node[:, d] == 0) | (node[:, d] == cells[d]))
    return seam


def _near_samples(block, h, rng, count=NEAR_SAMPLES):
    """A random few samples within 2 voxels of the surface, with their indices in the block."""
    flat = block.ravel()
    picks = rng.integers(0, len(flat), size=min(len(flat), 4 * count))
    values = flat[picks]
    near = np.abs(values) < 2 * h
    picks = picks[near][:count]
    return flat[picks].astype(np.float64), np.stack(np.unravel_index(picks, block.shape), axis=1)
