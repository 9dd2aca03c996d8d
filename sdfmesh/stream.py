"""Streamed meshing: bricks one after another, welded by grid edge as they arrive.

One brick of samples exists at a time (two with sharp features: the brick being
sharpened keeps its own while the next is sampled); the mesh grows in place (or goes
straight to its file).  A vertex on a face between bricks is met twice, and the
second time its global grid-edge key is found among the seam vertices already
seen (sorted runs of keys, not a distance search).  The brick certificates are
joined at the end (certify.combine).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import certify
from .bricks import (BrickMesh, BrickPlan, certify_only, measure_brick, sample_and_mesh,
                     sharpen_brick, simplify_brick)
from .errors import NothingToMesh, UsageError
from .simplify_worker import SimplifierProcess, simplifier_choice


class _Growing:
    """An array that grows by doubling along its first axis (amortised appends)."""

    def __init__(self, width: int, dtype, capacity: int = 1 << 16):
        self.data = np.empty((max(capacity, 1), width), dtype=dtype)
        self.size = 0

    def append(self, rows: np.ndarray):
        need = self.size + len(rows)
        if need > len(self.data):
            grown = np.empty((max(need, 2 * len(self.data)), self.data.shape[1]), self.data.dtype)
            grown[:self.size] = self.data[:self.size]
            self.data = grown
        self.data[self.size:need] = rows
        self.size = need

    def result(self) -> np.ndarray:
        """The rows: a view, so that no second copy of the mesh is ever made."""
        return self.data[:self.size]


class _SeamRegistry:
    """Global ids of the seam vertices met so far, looked up by grid-edge key.

    Sorted runs of keys, merged like a binary counter (a run merges with the one
    before it while that one is no larger), so adding is amortised O(log n) per key
    and a lookup searches a few runs: inserting into one sorted array instead
    cost O(n) per brick, which grew to seconds at 1024 cells.
    """

    def __init__(self):
        self.runs: list[tuple[np.ndarray, np.ndarray]] = []  # (sorted keys, ids), largest first

    def ids(self) -> np.ndarray:
        """Every seam vertex's global id."""
        return np.concatenate([ids for _, ids in self.runs]) if self.runs else np.zeros(0, np.int64)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Global id of each key, or -1 when it has not been seen."""
        found = np.full(len(keys), -1, dtype=np.int64)
        for run_keys, run_ids in self.runs:
            pos = np.minimum(np.searchsorted(run_keys, keys), len(run_keys) - 1)
            hit = run_keys[pos] == keys
            found[hit] = run_ids[pos[hit]]
        return found

    def add(self, keys: np.ndarray, ids: np.ndarray):
        if not len(keys):
            return
        order = np.argsort(keys)
        run = (keys[order], ids[order].astype(np.int64))
        while self.runs and len(self.runs[-1][0]) <= len(run[0]):
            last_keys, last_ids = self.runs.pop()
            merged = np.concatenate([last_keys, run[0]])
            order = np.argsort(merged, kind="stable")
            run = (merged[order], np.concatenate([last_ids, run[1]])[order])
        self.runs.append(run)


@dataclass
class StreamedMesh:
    verts: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    topology: certify.Topology | None
    bricks: int
    bricks_sampled: int
    bricks_meshed: int
    near_values: np.ndarray
    near_index: np.ndarray
    geometry: tuple[float, float, int]  # volume, area, zero-area triangles: summed over bricks
    max_value: float  # the largest |f| at a vertex
    timings: dict[str, float] = field(default_factory=dict)
    evaluated_elsewhere: int = 0  # SDF evaluations made by other processes (cluster workers)
    sharp: dict[str, int] = field(default_factory=dict)  # sharp features' counts, when asked for
    face_error: np.ndarray | None = None  # (F,) distance bounds of simplified bricks' faces
    surface_sample: np.ndarray | None = None  # vertices of the bricks before simplifying
    seam_vertices: np.ndarray | None = None  # ids of the vertices on seams between bricks
    triangles_meshed: int = 0  # triangles before the bricks were simplified
    helper_peak_bytes: int = 0  # peak memory of the simplifier's process, if one ran


class Assembler:
    """Welds brick meshes into one as they arrive, in any order, and joins their
    certificates at the end."""

    def __init__(self, bricks: int, triangles_hint: int = 0, sink=None):
        """sink: an export_stream.MeshStream that takes every brick's vertices and
        triangles as they arrive, so the mesh is never held here."""
        self.bricks = bricks
        self.sink = sink
        if sink is None:
            self.verts = _Growing(3, np.float32, triangles_hint // 2 + 1024)
            self.faces = _Growing(3, np.int32, triangles_hint + 1024)
        self.vertices = self.triangles = 0  # welded so far
        self.seams = _SeamRegistry()
        self.topologies, self.seam_keys, self.near_v, self.near_i = [], [], [], []
        self.timings: dict[str, float] = {}
        self.sampled = self.meshed = self.zero_area = 0
        self.volume = self.area = self.max_value = 0.0
        self.evaluated_elsewhere = 0
        self.sharp: dict[str, int] = {}  # feature cells, face points, ... summed over bricks
        self.face_errors: list[np.ndarray] = []  # simplified bricks' distance bounds, in order
        self.surface_samples: list[np.ndarray] = []  # and some of their vertices from before
        self.triangles_meshed = 0  # before simplification
        self.helper_peak_bytes = 0  # the simplifier process's peak memory

    def add(self, piece: BrickMesh | None, elsewhere: bool = False):
        if piece is None:  # not sampled: it could hold no surface
            return
        if elsewhere:
            self.evaluated_elsewhere += piece.evaluated
        self.sampled += 1
        if len(piece.faces):
            self.meshed += 1
            clock = time.perf_counter()
            self._weld(piece)
            self.timings["weld"] = self.timings.get("weld", 0.0) + time.perf_counter() - clock
            if piece.topology is not None:
                self.topologies.append(piece.topology)
                self.seam_keys.append(piece.seam_keys)
            self.volume += piece.geometry[0]
            self.area += piece.geometry[1]
            self.zero_area += piece.geometry[2]
            self.max_value = max(self.max_value, piece.max_value)
        self.near_v.append(piece.near_values)
        self.near_i.append(piece.near_index)
        for name, count in piece.sharp_stats.items():
            self.sharp[name] = self.sharp.get(name, 0) + count
        for stage, seconds in piece.timings.items():
            self.timings[stage] = self.timings.get(stage, 0.0) + seconds

    def _weld(self, piece: BrickMesh):
        """New vertices get the next ids, seam copies the ids already given; the brick
        goes to the growing mesh or to the file."""
        fresh, faces = _number(piece, self.vertices, self.seams)
        new_verts = piece.verts[fresh]
        if self.sink is None:
            self.verts.append(new_verts)
            self.faces.append(faces)
        else:
            self.sink.add(new_verts, faces, piece.verts, piece.faces)
        self.vertices += len(new_verts)
        self.triangles += len(faces)
        if piece.face_error is not None:
            self.face_errors.append(piece.face_error)
            self.surface_samples.append(piece.surface_sample)
            self.triangles_meshed += piece.triangles_meshed

    def finish(self) -> StreamedMesh:
        if not self.triangles:
            raise NothingToMesh("the SDF does not change sign in these bounds: nothing to mesh")
        clock = time.perf_counter()
        topology = (certify.combine(self.topologies, self.seam_keys, self.vertices)
                    if len(self.topologies) == self.meshed else None)
        self.timings["certify"] = self.timings.get("certify", 0.0) + time.perf_counter() - clock
        held = self.sink is None  # else nothing of the mesh is kept here: it is in the file
        return StreamedMesh(
            verts=self.verts.result() if held else None,
            faces=self.faces.result() if held else None, topology=topology,
            bricks=self.bricks, bricks_sampled=self.sampled, bricks_meshed=self.meshed,
            near_values=np.concatenate(self.near_v) if self.near_v else np.zeros(0),
            near_index=np.concatenate(self.near_i) if self.near_i else np.zeros((0, 3), int),
            geometry=(self.volume, self.area, self.zero_area), max_value=self.max_value,
            timings=self.timings, evaluated_elsewhere=self.evaluated_elsewhere, sharp=self.sharp,
            face_error=np.concatenate(self.face_errors) if self.face_errors else None,
            surface_sample=(np.concatenate(self.surface_samples) if self.surface_samples
                            else None), triangles_meshed=self.triangles_meshed,
            helper_peak_bytes=self.helper_peak_bytes, seam_vertices=self.seams.ids())


def mesh_bricks(plan: BrickPlan, worker, indices=None, triangles_hint: int = 0,
                progress=None, sink=None) -> StreamedMesh:
    """Mesh every brick of the plan with a bricks.BrickMesher and weld them.

    Bricks go through stages on threads of their own, so that no core waits for
    another's stage (the kernels, VTK and most NumPy calls release the GIL):
    while one brick is sharpened (with sharp features), certified and welded here,
    the next is sampled and meshed on a second thread and, with a tolerance, the
    one before is simplified by a third (NumPy alone, no OpenCL queue), which hands
    it to a process of its own (simplify_worker.py says why).  Each stage has
    kernels and a queue of its own.  At most three bricks are in flight;
    they are welded in order, so the mesh is the same.
    """
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    indices = list(range(len(plan)) if indices is None else indices)
    total = len(indices)
    assembler = Assembler(total, triangles_hint, sink)
    simplifying = deque()  # (future) of certified bricks, in order
    welded = 0

    def weld_oldest():
        nonlocal welded
        piece = simplifying.popleft().result()
        assembler.add(None if piece is None else measure_brick(worker, plan, piece))
        welded += 1
        if progress:
            progress(welded, total)

    process = (SimplifierProcess() if plan.tolerance and total
               and simplifier_choice() == "process" else None)
    simplify = process.simplify if process else None
    try:
        with ThreadPoolExecutor(1, thread_name_prefix="sdfmesh-brick") as sampler, \
                ThreadPoolExecutor(1, thread_name_prefix="sdfmesh-simplify") as simplifier:
            ahead = sampler.submit(sample_and_mesh, worker, plan, indices[0]) if total else None
            if plan.tolerance:  # its imports while the first brick is sampled, not after
                simplifier.submit(_import_simplifier)
            for n in range(total):
                piece = ahead.result()
                if n + 1 < total:
                    ahead = sampler.submit(sample_and_mesh, worker, plan, indices[n + 1])
                if piece is not None:
                    sharpen_brick(worker, plan, piece)
                    certify_only(worker, plan, piece)
                simplifying.append(simplifier.submit(_simplified, plan, piece, simplify))
                if len(simplifying) > 1:
                    weld_oldest()
            while simplifying:
                weld_oldest()
    finally:  # after the threads have stopped using it
        if process:
            process.close()
            assembler.helper_peak_bytes = process.peak_bytes
    return assembler.finish()


def _import_simplifier():
    import manifold3d  # noqa: F401  (simplify.py's triangulator)
    import scipy.sparse.csgraph  # noqa: F401

    from . import simplify  # noqa: F401


def _simplified(plan: BrickPlan, piece: BrickMesh | None, simplify) -> BrickMesh | None:
    return None if piece is None else simplify_brick(plan, piece, simplify)


def _number(piece: BrickMesh, numbered: int, seams: _SeamRegistry):
    """Which of the brick's vertices are new, and its faces in the whole mesh's numbering
    (new vertices from `numbered` on, seam copies by the ids their keys were given)."""
    seam_rows = np.flatnonzero(piece.on_seam)
    known = seams.lookup(piece.keys[seam_rows])
    fresh = np.ones(len(piece.verts), dtype=bool)
    fresh[seam_rows[known >= 0]] = False
    if numbered + len(piece.verts) >= 2 ** 31:
        raise UsageError("the mesh would have more than 2^31 vertices, beyond 32-bit indices; "
                         "use a lower --resolution")
    ids = np.empty(len(piece.verts), dtype=np.int32)  # int32: the faces need no conversion
    ids[fresh] = np.arange(numbered, numbered + int(fresh.sum()), dtype=np.int32)
    ids[seam_rows[known >= 0]] = known[known >= 0]
    new_seam = seam_rows[known < 0]
    seams.add(piece.keys[new_seam], ids[new_seam])
    return fresh, ids[piece.faces]
