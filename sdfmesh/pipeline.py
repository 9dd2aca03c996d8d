"""The mesh job end to end: scene -> grid -> marching cubes -> checked mesh -> report.

Each stage returns plain values, so the Python API can stop at any of them:
`sample_scene` gives the grid, `mesh_scene` the checked mesh and its report.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
import numpy as np

from . import bricks, codegen, meshers, stream
from .errors import NothingToMesh, UsageError, ValidationError
from .export import write_mesh
from .geometry import face_cross, project_vertices
from .grid import (GRID_OFFSET, PAD_CELLS, TIE_FRACTION, Grid, float32_sign_errors, plan_grid,
                   resolution_for_feature)
from .memory import (check_stream_memory, default_memory_budget, estimate_peak_bytes,
                     estimate_triangles, peak_memory_bytes, proc_bytes)
from .nodes import Node, Offset
from .parts import component_volumes, remove_small_parts, volumes_by_label
from .progress import QUIET, Progress
from .runtime import default_runtime
from .sampling import Evaluator
from .scene import Scene, as_scene
from .validate import MeshCheck, check_mesh


class MeshResult:
    """A checked mesh: vertices (V, 3) float32 and faces (F, 3) int32, counter-clockwise
    seen from outside, with its check, grid and report.

    manifold3d's verdict may still be on its way (it runs in a child process beside
    the rest of the job): `check` and `report` wait for it, and `write` writes the
    file meanwhile and only lets it replace the target once the verdict is in.
    """

    def __init__(self, vertices, faces, check: MeshCheck, grid: Grid, report: dict, pending=None,
                 sink=None):
        self.vertices, self.faces, self.grid = vertices, faces, grid
        self._check, self._report, self._pending = check, report, pending
        self._sink = sink  # a streamed mesh: already in a temporary file beside its target

    @property
    def check(self) -> MeshCheck:
        self._settle()
        return self._check

    @property
    def report(self) -> dict:
        self._settle()
        return self._report

    def _settle(self):
        if self._pending is None:
            return
        clock = time.perf_counter()
        finish, self._pending = self._pending, None
        self._check, peak = finish()
        timings = self._report["timings"]
        timings["judge_wait"] = time.perf_counter() - clock
        timings["total"] += timings["judge_wait"]
        self._report.update(self._check.as_dict())
        self._report["peak_memory_bytes"] = peak

    def write(self, path, force: bool = False):
        """Write the mesh by suffix; a mesh that failed its checks needs force=True."""
        def verdict():
            self._settle()
            if not self._check.manifold and not force:
                raise ValidationError("the mesh is not a closed manifold ("
                                      + "; ".join(self._check.problems)
                                      + "); not written (--force writes it anyway)")

        if self._sink is not None:
            return self._commit_stream(path, verdict)
        if self._pending is None or not self._check.manifold:
            verdict()  # known already: refuse before writing anything
        t = time.perf_counter()
        waited = self._report["timings"].get("judge_wait", 0.0)
        try:
            out = write_mesh(path, self.vertices, self.faces, before_rename=verdict)
        finally:  # the export's own time, less any wait for the verdict inside it
            elapsed = time.perf_counter() - t - (self._report["timings"].get("judge_wait", 0.0)
                                                 - waited)
            self._report["timings"]["export"] = elapsed
            self._report["timings"]["total"] += elapsed
        self._report["output"] = str(out)
        return out

    def _commit_stream(self, path, verdict):
        from pathlib import Path

        if Path(path).resolve() != self._sink.path.resolve():
            raise UsageError(f"this mesh was streamed to {self._sink.path}; it cannot be written "
                             f"to {path}")
        t = time.perf_counter()
        sink, self._sink = self._sink, None
        out = sink.finish(before_rename=verdict)
        self._report["timings"]["export"] = self._report["timings"].get("export", 0.0) + (
            time.perf_counter() - t)
        self._report["output"] = str(out)
        return out


def scene_bounds(scene: Scene):
    if scene.mesh.bounds is not None:
        return np.array(scene.mesh.bounds[0]), np.array(scene.mesh.bounds[1])
    return scene.root.bounds()


def plan(scene: Scene | Node, resolution: int | None = None):
    scene = as_scene(scene)
    lo, hi = scene_bounds(scene)
    return plan_grid(lo, hi, resolution or scene.mesh.resolution)


class _Stopwatch:
    """Seconds per stage, for the report's `timings`."""

    def __init__(self):
        self.start = time.perf_counter()
        self.timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t

    def finish(self) -> dict[str, float]:
        self.timings["total"] = time.perf_counter() - self.start
        return self.timings


CHECKS = ("full", "own", "strict")
# --sharp's faces are split where they stand more than this off the surface (voxels):
# under half the 0.05 voxel that sharp meshes are held to, since a face's inside can
# bend away from its split edges' midpoints by about as much again.
REFINE_VOXELS = 0.02


def mesh_scene(scene: Scene | Node, resolution: int | None = None, precision: str | None = None,
               max_memory: int | None = None, grid_offset: float = GRID_OFFSET,
               progress: Progress = QUIET, use_manifold3d: bool = True,
               thicken: float | str | None = None, remove_specks: bool = False,
               method: str = "auto", project: bool = False, mesher: str = "flying-edges",
               threads: int | None = None, check: str | None = None,
               brick: int = bricks.BRICK, client=None, stream_to=None,
               sharp: bool = False, tolerance: float | str | None = None,
               refine: bool = False) -> MeshResult:
    """Mesh a scene (or a bare node tree) and check the result.

    The grid is meshed in bricks of `brick` cells, streamed (only one brick of
    samples exists at a time) and welded by grid edge.  method: "sparse" (or
    "auto", the default) skips sub-bricks that cannot hold surface; "dense"
    samples every one (the same mesh).  mesher: "flying-edges" (VTK, on
    `threads` threads, default one per core) or "skimage", the reference.
    check: "full" (default) is the marching-cubes certificate and manifold3d's
    MeshGL.merge() (closedness); "own" the certificate alone; "strict" adds the
    general sort-based check and manifold3d's Manifold() constructor, which must
    agree.  project: move each vertex onto f = 0 along the gradient (at most a
    voxel).  thicken: grow the solid by this distance before meshing ("auto":
    1.5 voxels), so that parts touching at single points (the Sierpinski
    tetrahedron's) join into one printable solid.  remove_specks: drop parts
    smaller than 2 voxels of volume, which sampling leaves at sharp tips; they
    are counted either way.  client: a distributed.Client; the bricks then run as
    tasks on its workers (sdfmesh/distributed.py), with the same mesh as a result.
    stream_to: a .stl, .ply or .glb path; the mesh then goes to that file brick by
    brick and is never held whole (the result has no vertices; result.write(stream_to)
    makes the file the target once the certificate has passed; manifold3d, which
    needs the whole mesh, does not run).  sharp: give the solid's edges and corners
    back from the SDF's gradients (sdfmesh/sharp.py); Flying Edges only.  refine (with
    sharp): where the sharp mesh's faces stand more than REFINE_VOXELS off the surface
    (a groove or a rounding tighter than two voxels), split them and move the new
    vertices onto it (sdfmesh/refine.py).
    tolerance: simplify the mesh within this distance (scene units, or "0.25vox" in
    voxels; sdfmesh/simplify.py): each brick with its seams kept, then the whole mesh;
    the topology is kept, and the report gives the distance measured afterwards.
    """
    scene = as_scene(scene)
    watch = _Stopwatch()
    memory = MemoryWatch()
    if method not in ("auto", "sparse", "dense"):
        raise UsageError(f"--method: must be auto, sparse or dense, got {method!r}")
    check = check or ("full" if use_manifold3d else "own")
    if check not in CHECKS:
        raise UsageError(f"--check: must be one of {', '.join(CHECKS)}, got {check!r}")
    meshers.check_mesher(mesher)
    if sharp and mesher != "flying-edges":
        raise UsageError("--sharp: needs --mesher flying-edges (one vertex per grid edge), "
                         f"got {mesher!r}")
    if refine:
        _check_refinable(sharp, tolerance, project, stream_to)
    if stream_to is not None:
        _check_streamable(stream_to, project, remove_specks, check, mesher)
    if threads is not None and threads < 1:
        raise UsageError(f"--threads: must be >= 1, got {threads}")
    precision = precision or scene.mesh.precision
    resolution = resolution or scene.mesh.resolution
    lo, hi = scene_bounds(scene)
    root, thickness = _thickened(scene.root, thicken, float(np.max(hi - lo)), resolution)
    lo, hi = lo - thickness, hi + thickness
    grid = plan_grid(lo, hi, resolution, offset=grid_offset)
    tolerance = parse_tolerance(tolerance, grid.h)
    if tolerance and (project or remove_specks):
        raise UsageError("--tolerance: simplify after --project or --remove-specks is not "
                         "supported; use one or the other")
    itemsize = 8 if precision == "double" else 4
    budget = max_memory or default_memory_budget()
    brick = min(brick, max(grid.shape) - 1)
    check_stream_memory(grid, brick, itemsize, budget)  # before anything is built

    with watch.stage("codegen"):
        generated = codegen.generate(root)
    with watch.stage("build"):
        runtime = default_runtime()
        evaluator = Evaluator(root, precision=precision, runtime=runtime, generated=generated)
        worker = bricks.BrickMesher(evaluator, mesher=mesher, keep_parts=stream_to is None)
    with watch.stage("plan"):
        triangles = estimate_triangles(evaluator, lo, hi, resolution)
        estimate = check_stream_memory(grid, brick, itemsize, budget,
                                               triangles if stream_to is None else 0,
                                               judge=check != "own" and stream_to is None)
    meshers.set_threads(threads)
    lipschitz = np.inf if method == "dense" else root.lipschitz()
    plan_ = bricks.BrickPlan(grid, cells=brick, lipschitz=lipschitz,
                             tie=TIE_FRACTION * grid.h, sharp=sharp,
                             tolerance=tolerance or 0.0)
    progress.stage("meshing")
    sink = None
    try:
        if stream_to is not None:
            from .export_stream import MeshStream

            sink = MeshStream(stream_to)
        if client is None:
            streamed = stream.mesh_bricks(plan_, worker, triangles_hint=triangles,
                                          progress=progress.update, sink=sink)
        else:
            streamed = _mesh_on_cluster(client, root, plan_, precision, mesher, itemsize,
                                        triangles, progress, sink)
    except BaseException as e:
        if sink is not None:
            sink.abort()
        if isinstance(e, NothingToMesh):
            raise NothingToMesh(_why_nothing(str(e), root, grid, resolution)) from None
        raise
    for stage_name, seconds in streamed.timings.items():
        watch.timings[stage_name] = seconds

    warnings = _feature_warnings(root, grid, resolution)
    sign_errors = (0, 0)
    if precision == "float":
        with watch.stage("precision_check"):
            sign_errors = float32_sign_errors(
                Evaluator(root, precision="double", runtime=runtime, generated=generated),
                streamed.near_values, streamed.near_index, grid)
        if sign_errors[0]:
            warnings.append(f"float32 gave the wrong sign at {sign_errors[0]} of {sign_errors[1]} "
                            "samples checked near the surface; use --precision double")

    speck_volume = 2 * grid.h ** 3
    with watch.stage("clean"):
        verts, faces, topology, specks_removed, flipped = _clean(
            streamed, evaluator, grid, speck_volume, remove_specks, project, warnings)
    refined = None
    if refine:
        progress.stage("refining")
        with watch.stage("refine"):
            given = verts, faces
            verts, faces, refined = _refine(verts, faces, root, runtime, generated, grid.h,
                                            evaluator if precision == "double" else None)
            if refined["rounds"]:  # what the checks must count again (None: specks removed)
                before = topology if topology is not None else check_mesh(
                    *given, use_manifold3d=False)
                refined.update(genus_before=before.genus, components_before=before.components)
        if refined["rounds"]:
            topology = None  # the certificate speaks of other triangles: the general check runs
        warnings.extend(_refine_warnings(refined))
    simplified = None
    if tolerance and sink is None:
        progress.stage("simplifying")
        with watch.stage("simplify_whole"):
            verts, faces, simplified = _simplify_whole(verts, faces, streamed, tolerance)
        topology = None  # the certificate speaks of other triangles: the general check runs
    progress.stage("checking")
    with watch.stage("validate"):
        changed = (project or specks_removed or simplified  # the bricks' measures no longer hold
                   or (refined and refined["rounds"]))
        back = (None if simplified is None
                else _meshed_surface_to_mesh(streamed.surface_sample, verts, faces))
        geometry = (worker.certifier.geometry(verts, faces, plan_.centre) if changed
                    else streamed.geometry)
        mesh_check, finish, volumes = _validate(verts, faces, topology, geometry, plan_.centre,
                                                check, memory)
        if refined and refined["rounds"]:
            _check_kept_topology(mesh_check, refined, "refinement")
        if simplified is not None:
            _check_kept_topology(mesh_check, simplified)
            simplified.update(_distances_after(root, evaluator, verts, faces, back,
                                               simplified["error_bound"], grid.h))
        max_value = (float(np.abs(evaluator.points(verts)).max()) if changed and len(verts)
                     else streamed.max_value)
        vertex_error = max_value / root.lipschitz() / grid.h
    specks = int(np.sum(volumes < speck_volume))
    if specks:
        warnings.append(f"{specks} tiny parts (under 2 voxels of volume) from sampling sharp tips; "
                        "--remove-specks drops them")
    progress.done()
    report = {
        **mesh_check.as_dict(),
        "bounds": _bounds(verts, sink),
        "streamed_to": None if sink is None else str(sink.path),
        "scene_bounds": [lo.tolist(), hi.tolist()],
        "resolution": resolution,
        "method": "dense" if method == "dense" else "sparse",
        "method_requested": method,
        "mesher": mesher,
        "threads": meshers.threads_in_use(),
        "check_level": check,
        "projected": project,
        "sharp": streamed.sharp if sharp else None,
        "tolerance": tolerance,
        "simplified": simplified,
        "refined": refined,
        "flipped_by_projection": flipped,
        "bricks": {"total": streamed.bricks, "sampled": streamed.bricks_sampled,
                   "meshed": streamed.bricks_meshed, "cells": brick, "sub_cells": plan_.sub},
        "grid_shape": list(grid.shape),
        "voxel_size": grid.h,
        "lipschitz": root.lipschitz(),
        "distance_kind": root.distance_kind(),
        "precision": precision,
        "float32_sign_errors": sign_errors[0],
        "float32_samples_checked": sign_errors[1],
        "smallest_feature": root.smallest_feature(),
        "thicken": thickness,
        "specks": specks,
        "specks_removed": specks_removed,
        "smallest_part_volume": float(volumes.min()) if len(volumes) else None,
        "evaluations": (evaluator.evaluations + worker.side_evaluations
                        + streamed.evaluated_elsewhere),
        "cluster_workers": None if client is None else len(client.scheduler_info()["workers"]),
        "device": runtime.info.label,
        "timings": watch.finish(),
        "memory_estimate_bytes": estimate,
        "triangles_estimate": triangles,
        "peak_memory_bytes": memory.peak(children=streamed.helper_peak_bytes),
        "max_vertex_error": float(vertex_error),
        "warnings": warnings,
        "scene": scene.source,
        "tree": scene.root.to_dict(),
    }
    if sink is not None:
        mesh_check.checks.append("manifold3d skipped: the streamed mesh is never held whole")
        report["checks"] = mesh_check.checks
    return MeshResult(verts, faces, mesh_check, grid, report, pending=finish, sink=sink)


def parse_tolerance(value, voxel: float) -> float | None:
    """A distance in scene units (a number, or text such as "0.002"), or in voxels
    ("0.25vox")."""
    import math

    if value is None:
        return None
    text = str(value).strip()
    scale = 1.0
    if text.endswith("vox"):
        text, scale = text[:-3].strip(), voxel
    try:
        number = float(text)
    except ValueError:
        raise UsageError(f"--tolerance: expected a distance such as 0.002 or 0.25vox, got "
                         f"{value!r}") from None
    if not math.isfinite(number) or number <= 0:
        raise UsageError(f"--tolerance: must be a finite distance > 0, got {value!r}")
    return number * scale


def _simplify_whole(verts, faces, streamed, tolerance):
    """The last pass over the welded mesh (the bricks kept their seams; now the seams
    simplify too), within the same tolerance: every face carries its bound."""
    from .simplify import simplify

    focus = None
    if streamed.seam_vertices is not None:  # only the seams' regions can gain
        focus = np.zeros(len(verts), bool)
        focus[streamed.seam_vertices] = True
    out = simplify(verts, faces, tolerance, face_error=streamed.face_error, focus=focus)
    top = streamed.topology
    info = {"triangles_before": int(streamed.triangles_meshed), "triangles_bricks": int(len(faces)),
            "triangles_after": int(len(out.faces)), "error_bound": out.info["error_bound"],
            "genus_before": None if top is None else top.genus,
            "components_before": None if top is None else top.components}
    return (np.ascontiguousarray(out.vertices, dtype=np.float32),
            np.ascontiguousarray(out.faces, dtype=np.int32), info)


def _check_kept_topology(check, changed, by="simplification"):
    """The changed mesh, counted afresh, must have the certified mesh's genus and parts."""
    for name, before, after in (("genus", changed.get("genus_before"), check.genus),
                                ("parts", changed.get("components_before"), check.components)):
        if before is not None and before != after:
            check.problems.append(f"{by} changed the {name} from {before} to {after}")


def _refine(verts, faces, root, runtime, generated, voxel, exact=None):
    """The sharp mesh split where it stands off the surface (sdfmesh/refine.py), with
    distances from the float64 kernels (`exact`, built here unless given): the threshold
    is hundredths of a voxel."""
    from .refine import refine

    exact = exact or Evaluator(root, precision="double", runtime=runtime, generated=generated)
    out = refine(verts, faces, exact.points, root.lipschitz(), voxel, REFINE_VOXELS * voxel)
    if not out.info["rounds"]:
        return verts, faces, out.info
    return (np.ascontiguousarray(out.vertices, dtype=np.float32),
            np.ascontiguousarray(out.faces, dtype=np.int32), out.info)


def _meshed_surface_to_mesh(before, verts, faces):
    """The meshed surface's distance (its vertices before simplifying) to the simplified
    mesh, as a future: VTK's locator releases the GIL, so it runs on a thread of its own
    while the mesh is checked."""
    from concurrent.futures import ThreadPoolExecutor

    from .geometry import exact_distance_to_mesh

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sdfmesh-distance")
    future = pool.submit(exact_distance_to_mesh, before.astype(np.float64), verts, faces)
    pool.shutdown(wait=False)  # the thread ends with its one task
    return future


def _distances_after(root, evaluator, verts, faces, back, error_bound, voxel) -> dict:
    """Measured after simplifying: the mesh's distance to the SDF's surface (at its
    vertices and dense face samples; exact where exact.py knows the shape, else |f| / L),
    and the meshed surface's to the simplified mesh (`back`, _meshed_surface_to_mesh)."""
    from .exact import exact_distance
    from .geometry import sample_faces

    points = np.vstack([verts, sample_faces(verts, faces, 50_000, seed=0)]).astype(np.float64)
    exact = exact_distance(root)
    to_sdf = (np.abs(exact(points)) if exact
              else np.abs(evaluator.points(points)) / root.lipschitz())
    back = back.result()
    return {"mesh_to_sdf_voxels": float(np.nanmax(to_sdf)) / voxel,
            "meshed_surface_to_mesh_voxels": float(back.max()) / voxel,
            "hausdorff_to_sdf_voxels": max(float(np.nanmax(to_sdf)), float(back.max())) / voxel,
            "error_bound_voxels": error_bound / voxel}


def _bounds(verts, sink):
    if sink is not None:
        return [sink.low.tolist(), sink.high.tolist()]
    return [verts.min(axis=0).tolist(), verts.max(axis=0).tolist()] if len(verts) else None


def _refine_warnings(info) -> list[str]:
    out = []
    if info["stopped_by_growth"]:
        rounds = info["rounds"]
        done = (f"refinement stopped after {rounds} round{'s' if rounds > 1 else ''}: the next"
                if rounds else "refinement did not start: its first round")
        out.append(f"{done} would have grown the mesh by more than 60%, or to more than twice "
                   "its size (detail finer than the grid, nearly everywhere)")
    left = [_count(info["edges_still_off"], "edge"), _count(info["vertices_still_off"], "vertex")]
    left = " and ".join(text for text in left if text)
    if left and info["rounds"]:
        out.append(f"refinement left {left} more than {info['threshold_voxels']:g} voxel off the "
                   "surface, where a move would have turned or folded a face or passed it "
                   "through another, or where the detail is finer than the grid; a higher "
                   "--resolution resolves them")
    return out


def _count(n: int, noun: str) -> str:
    plural = "vertices" if noun == "vertex" else noun + "s"
    return "" if not n else f"{n} {noun if n == 1 else plural}"


def _check_refinable(sharp, tolerance, project, stream_to):
    if not sharp:
        raise UsageError("--refine: needs --sharp (it splits faces where they leave the surface; "
                         "marching cubes' chamfers leave it along every edge)")
    if tolerance:
        raise UsageError("--refine and --tolerance: choose one (simplifying within T undoes "
                         "refining to hundredths of a voxel)")
    if project:
        raise UsageError("--refine and --project: choose one (refining moves vertices onto the "
                         "surface, where that turns no face over)")
    if stream_to is not None:
        raise UsageError("--refine needs the whole mesh in memory, which a streamed mesh (--dask) "
                         "never is")


def _check_streamable(path, project, remove_specks, check, mesher):
    from pathlib import Path

    if Path(path).suffix.lower() not in (".stl", ".ply", ".glb"):
        raise UsageError(f"{path}: a mesh streamed to its file (--dask) is written as .stl, "
                         ".ply or .glb")
    if project or remove_specks:
        raise UsageError("--project and --remove-specks need the whole mesh in memory, which a "
                         "streamed mesh (--dask) never is")
    if check == "strict":
        raise UsageError("--check strict needs the whole mesh in memory, which a streamed mesh "
                         "(--dask) never is; the marching-cubes certificate checks it")
    if mesher != "flying-edges":
        raise UsageError("a streamed mesh (--dask) is checked by the marching-cubes certificate, "
                         "which needs --mesher flying-edges (scikit-image puts some vertices "
                         "inside cells)")


def _mesh_on_cluster(client, root, plan_, precision, mesher, itemsize, triangles, progress, sink):
    """The bricks as tasks on a Dask cluster; memory checked per worker before any runs."""
    from . import distributed

    limits = distributed.check_cluster(client)
    per_brick = triangles / max(1, len(plan_)) * 4  # a brick may hold 4x its share
    distributed.check_worker_memory(limits, estimate_peak_bytes(
        plan_.grid, itemsize, int(per_brick), manifold3d=False, brick=plan_.cells))
    job = distributed.job_for(root, plan_, precision, mesher, keep_parts=sink is None)
    return distributed.mesh_bricks(client, job, len(plan_), triangles, progress=progress.update,
                                   sink=sink)


def _validate(verts, faces, topology, geometry, centre, check, memory):
    """The mesh's check so far, a function that completes it, and the parts' volumes.

    manifold3d runs in a forked child beside the rest of the job (the
    certificate's geometry pass, the report, the export); finish() joins it.
    Without a certificate (clean-up changed the parts) the general check runs.
    """
    from .validate import _Manifold3dJob, check_certified

    if topology is None:
        general = check_mesh(verts, faces, use_manifold3d=check != "own")
        return general, None, component_volumes(verts, faces)
    judge = None
    if check != "own" and faces is not None and len(faces):  # a streamed mesh is never held
        judge = _Manifold3dJob(verts, faces, how="construct" if check == "strict" else "merge")
    reference = check_mesh(verts, faces, use_manifold3d=False) if check == "strict" else None
    result = check_certified(topology, geometry, None, reference)
    volumes = np.array([result.volume])
    if topology.components > 1 and topology.triangle_part is not None:
        volumes = np.sort(volumes_by_label(verts, faces, topology.triangle_part,
                                           topology.components, centre))[::-1]
    if judge is None:
        return result, None, volumes

    def finish():
        final = check_certified(topology, geometry, judge, reference)
        return final, memory.peak(children=judge.private)
    return result, finish, volumes


def _clean(streamed, evaluator, grid, speck_volume, remove_specks, project, warnings):
    """Optional clean-up: drop specks, project onto the surface.  Returns the mesh, its
    certificate (None when parts were removed: the general check takes over), the
    number of parts removed and the number of triangles projection turned over."""
    verts, faces, topology = streamed.verts, streamed.faces, streamed.topology
    removed = 0
    if remove_specks:
        verts, faces, removed = remove_small_parts(verts, faces, speck_volume)
        if removed:
            topology = None
    flipped = None
    if project:
        before = face_cross(verts, faces)
        verts = project_vertices(evaluator.points, verts, grid.h).astype(np.float32)
        flipped = int(np.sum(np.einsum("ij,ij->i", before, face_cross(verts, faces)) <= 0))
        if flipped:
            warnings.append(f"projection turned {flipped} triangles over (at sharp edges, where the "
                            "gradient is undefined); the mesh checks below count what that broke")
    return verts, faces, topology, removed, flipped


def _thickened(root: Node, thicken, extent: float, resolution: int) -> tuple[Node, float]:
    if thicken is None or thicken == 0:
        return root, 0.0
    if thicken == "auto":
        # 1.5 voxels of the final grid, whose bounds grow by the distance itself:
        # h = (extent + 2 t) / (resolution - 2 pad) with t = 1.5 h.
        h = extent / (resolution - 2 * PAD_CELLS - 3)
        return Offset(root, distance=1.5 * h, path="thicken"), 1.5 * h
    distance = float(thicken)
    if not np.isfinite(distance) or distance < 0:
        raise UsageError(f"--thicken: must be >= 0 or 'auto', got {thicken}")
    return Offset(root, distance=distance, path="thicken"), distance


def _why_nothing(message: str, root: Node, grid: Grid, resolution: int) -> str:
    """Nothing to mesh, and why, when the scene's features are finer than the grid."""
    feature = root.smallest_feature()
    if feature is None or feature >= grid.h:
        return message
    need = resolution_for_feature(feature, grid, resolution)
    return (f"{message}: the smallest features ({feature:.3g} across) are far under a voxel "
            f"({grid.h:.3g}), so no sample falls inside them; --resolution {need}, a lower "
            "fractal level, or --thicken auto (1.5 voxels) would show them")


def _feature_warnings(root: Node, grid: Grid, resolution: int) -> list[str]:
    feature = root.smallest_feature()
    if feature is None or feature >= 2 * grid.h:
        return []
    need = resolution_for_feature(feature, grid, resolution)
    return [f"the smallest features ({feature:.3g}) are under 2 voxels ({grid.h:.3g} each): the mesh "
            f"stays closed but does not show them; --resolution {need} would"]


class MemoryWatch:
    """Peak resident memory of one call, not of the whole process so far.

    Linux lets a process reset its high-water mark (writing 5 to
    /proc/self/clear_refs) and read it back (VmHWM); elsewhere the process-wide
    ru_maxrss is the best there is.  Children (manifold3d's) add their private
    memory: an upper bound on the combined peak, since the two need not coincide.
    """

    def __init__(self):
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self.per_call = True
        except OSError:
            self.per_call = False

    def peak(self, children: int = 0) -> int:
        return (high_water_mark() if self.per_call else peak_memory_bytes()) + children


def high_water_mark() -> int:
    """This process's peak resident memory since the last reset (VmHWM), or since it began."""
    found = proc_bytes("/proc/self/status", "VmHWM")
    return peak_memory_bytes() if found is None else found

