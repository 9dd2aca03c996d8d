"""The mesh job end to end: scene -> grid -> marching cubes -> checked mesh -> report.

Each stage returns plain values, so the Python API can stop at any of them:
`sample_scene` gives the grid, `mesh_scene` the checked mesh and its report.
"""

from __future__ import annotations

import resource
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from . import codegen, meshing, sparse
from .errors import UsageError, ValidationError
from .export import write_mesh
from .nodes import Node, Offset
from .progress import QUIET, Progress
from .runtime import default_runtime
from .sampling import Evaluator, Grid
from .scene import Scene
from .validate import MeshCheck, check_mesh


@dataclass
class MeshResult:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside
    check: MeshCheck
    grid: Grid
    report: dict

    def write(self, path, force: bool = False):
        """Write the mesh by suffix; a mesh that failed its checks needs force=True."""
        if not self.check.manifold and not force:
            raise ValidationError("the mesh is not a closed manifold (" + "; ".join(self.check.problems)
                                  + "); not written (--force writes it anyway)")
        t = time.perf_counter()
        out = write_mesh(path, self.vertices, self.faces)
        self.report["timings"]["export"] = time.perf_counter() - t
        self.report["timings"]["total"] += self.report["timings"]["export"]
        self.report["output"] = str(out)
        return out


def _as_scene(scene) -> Scene:
    return scene if isinstance(scene, Scene) else Scene(root=scene)


def scene_bounds(scene: Scene):
    if scene.mesh.bounds is not None:
        return np.array(scene.mesh.bounds[0]), np.array(scene.mesh.bounds[1])
    return scene.root.bounds()


def plan(scene: Scene | Node, resolution: int | None = None):
    scene = _as_scene(scene)
    lo, hi = scene_bounds(scene)
    return meshing.plan_grid(lo, hi, resolution or scene.mesh.resolution)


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


@dataclass
class _Meshed:
    """What sampling and marching cubes hand on: the mesh and the samples near it."""

    verts: np.ndarray
    faces: np.ndarray
    near_values: np.ndarray
    near_index: np.ndarray
    band: sparse.Band | None


def mesh_scene(scene: Scene | Node, resolution: int | None = None, precision: str | None = None,
               max_memory: int | None = None, grid_offset: float = meshing.GRID_OFFSET,
               progress: Progress = QUIET, use_manifold3d: bool = True,
               thicken: float | str | None = None, remove_specks: bool = False,
               method: str = "auto", project: bool = False) -> MeshResult:
    """Mesh a scene (or a bare node tree) and check the result.

    method: "sparse" samples and meshes only the bricks near the surface (the same
    triangles as "dense", with memory that grows with the surface); "dense" fills
    the whole grid; "auto" (the default) takes dense when most bricks hold surface
    (a Menger sponge: nothing to skip, and one large marching-cubes call is faster
    than thousands of small ones) and the grid fits the budget, else sparse.
    project: move each vertex onto f = 0 along the gradient (at most a voxel).
    thicken: grow the solid by this distance before meshing ("auto": 1.5 voxels),
    so that parts touching at single points (the Sierpinski tetrahedron's) join
    into one printable solid.  remove_specks: drop parts smaller than 2 voxels of
    volume, which sampling leaves at sharp tips; they are counted either way.
    """
    scene = _as_scene(scene)
    watch = _Stopwatch()
    if method not in ("auto", "sparse", "dense"):
        raise UsageError(f"--method: must be auto, sparse or dense, got {method!r}")
    precision = precision or scene.mesh.precision
    resolution = resolution or scene.mesh.resolution
    lo, hi = scene_bounds(scene)
    root, thickness = _thickened(scene.root, thicken, float(np.max(hi - lo)), resolution)
    lo, hi = lo - thickness, hi + thickness
    grid = meshing.plan_grid(lo, hi, resolution, offset=grid_offset)
    itemsize = 8 if precision == "double" else 4
    budget = max_memory or meshing.default_memory_budget()
    if method == "dense":
        meshing.check_memory(grid, itemsize, budget)  # the grid alone, before anything is built

    with watch.stage("codegen"):
        generated = codegen.generate(root)
    with watch.stage("build"):
        runtime = default_runtime()
        evaluator = Evaluator(root, precision=precision, runtime=runtime, generated=generated)
    with watch.stage("plan"):
        triangles = meshing.estimate_triangles(evaluator, lo, hi, resolution)
        chosen, estimate = _plan_method(method, evaluator, grid, itemsize, budget, triangles,
                                        resolution, use_manifold3d)
    meshed = _sample_and_mesh(chosen, evaluator, grid, watch, progress)

    warnings = _feature_warnings(root, grid, resolution)
    sign_errors = (0, 0)
    if precision == "float":
        with watch.stage("precision_check"):
            sign_errors = meshing.float32_sign_errors(
                Evaluator(root, precision="double", runtime=runtime, generated=generated),
                meshed.near_values,
                meshed.near_index, grid)
        if sign_errors[0]:
            warnings.append(f"float32 gave the wrong sign at {sign_errors[0]} of {sign_errors[1]} "
                            "samples checked near the surface; use --precision double")

    speck_volume = 2 * grid.h ** 3
    with watch.stage("clean"):
        verts, faces, specks_removed, flipped = _clean(meshed, evaluator, grid, speck_volume,
                                                       remove_specks, project, warnings)
    progress.stage("checking")
    with watch.stage("validate"):
        check = check_mesh(verts, faces, use_manifold3d=use_manifold3d)
        volumes = (meshing.component_volumes(verts, faces) if check.components > 1
                   else np.array([check.volume]))
        vertex_error = (np.abs(evaluator.points(verts)) / root.lipschitz() / grid.h if len(verts)
                        else np.zeros(1))
    specks = int(np.sum(volumes < speck_volume))
    if specks:
        warnings.append(f"{specks} tiny parts (under 2 voxels of volume) from sampling sharp tips; "
                        "--remove-specks drops them")
    progress.done()
    band = meshed.band
    report = {
        **check.as_dict(),
        "bounds": [verts.min(axis=0).tolist(), verts.max(axis=0).tolist()] if len(verts) else None,
        "scene_bounds": [lo.tolist(), hi.tolist()],
        "resolution": resolution,
        "method": chosen,
        "method_requested": method,
        "projected": project,
        "flipped_by_projection": flipped,
        "bricks": None if band is None else {"total": band.bricks, "sampled": band.kept,
                                             "meshed": band.meshed, "cells": sparse.BRICK},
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
        "evaluations": evaluator.evaluations,
        "device": runtime.info.label,
        "timings": watch.finish(),
        "memory_estimate_bytes": estimate,
        "triangles_estimate": triangles,
        "peak_memory_bytes": peak_memory_bytes(),
        "max_vertex_error": float(vertex_error.max()),
        "warnings": warnings,
        "scene": scene.source,
        "tree": scene.root.to_dict(),
    }
    return MeshResult(verts, faces, check, grid, report)


def _plan_method(method, evaluator, grid, itemsize, budget, triangles, resolution, manifold3d):
    """The method to use and its memory estimate; refuses what cannot fit, before allocating."""
    if method == "auto":
        _check_sparse_memory(triangles, budget, resolution, manifold3d)  # the leaner must fit
        method = _choose_method(evaluator, grid, evaluator.root.lipschitz(), itemsize, budget,
                                triangles, manifold3d)
    if method == "dense":
        return method, meshing.check_memory(grid, itemsize, budget, triangles, manifold3d)
    return method, _check_sparse_memory(triangles, budget, resolution, manifold3d)


def _sample_and_mesh(method, evaluator, grid, watch, progress) -> _Meshed:
    tie = meshing.TIE_FRACTION * grid.h
    if method == "sparse":
        progress.stage("meshing")
        band = sparse.mesh_band(evaluator, grid, evaluator.root.lipschitz(), tie,
                                progress=progress.update)
        watch.timings["sample"], watch.timings["mesh"] = band.sample_seconds, band.mesh_seconds
        return _Meshed(grid.origin + grid.h * band.verts, band.faces, band.near_values,
                       band.near_index, band)
    progress.stage("sampling")
    with watch.stage("sample"):
        values = evaluator.grid(grid, tie=tie, progress=progress.update)
    meshing.check_outer_layer(values, grid)
    near_values, near_index = meshing.near_surface_samples(values, grid.h)
    progress.stage("meshing")
    with watch.stage("mesh"):
        verts, faces = meshing.marching_cubes(values, grid)
    return _Meshed(verts, faces, near_values, near_index, None)


def _clean(meshed, evaluator, grid, speck_volume, remove_specks, project, warnings):
    """Optional clean-up: drop specks, project onto the surface.  Returns the mesh, the
    number of parts removed and the number of triangles projection turned over."""
    verts, faces = meshed.verts, meshed.faces
    removed = 0
    if remove_specks:
        verts, faces, removed = meshing.remove_small_parts(verts, faces, speck_volume)
    flipped = None
    if project:
        before = _face_normals(verts, faces)
        verts = meshing.project_vertices(evaluator.points, verts, grid.h)
        flipped = int(np.sum(np.einsum("ij,ij->i", before, _face_normals(verts, faces)) <= 0))
        if flipped:
            warnings.append(f"projection turned {flipped} triangles over (at sharp edges, where the "
                            "gradient is undefined); the mesh checks below count what that broke")
    return verts, faces, removed, flipped


AUTO_DENSE_FRACTION = 0.6  # above this share of bricks near the surface, dense is faster


def _choose_method(evaluator, grid, lipschitz, itemsize, budget, triangles, manifold3d) -> str:
    starts = sparse.brick_starts(grid)
    keep, _ = sparse.near_surface(evaluator, grid, starts, sparse.BRICK, lipschitz,
                                  meshing.TIE_FRACTION * grid.h)
    dense_fits = meshing.estimate_peak_bytes(grid, itemsize, triangles, manifold3d) <= budget
    return "dense" if keep.mean() > AUTO_DENSE_FRACTION and dense_fits else "sparse"


def _face_normals(verts, faces):
    a = verts[faces[:, 0]]
    return np.cross(verts[faces[:, 1]] - a, verts[faces[:, 2]] - a)


def _check_sparse_memory(triangles: int, budget: int, resolution: int, manifold3d: bool) -> int:
    need = meshing.estimate_sparse_peak_bytes(triangles, manifold3d)
    if need > budget:
        fit = int(resolution * (budget / need) ** 0.5)  # triangles grow with resolution^2
        raise UsageError(
            f"resolution {resolution} needs about {meshing.format_bytes(need)} for an estimated "
            f"{triangles:,} triangles, more than the memory budget of "
            f"{meshing.format_bytes(budget)}; use --resolution {fit} or less, or raise --max-memory"
            + ("" if not manifold3d else " (or --check own, without manifold3d's 235 bytes "
               "per triangle)"))
    return need


def _thickened(root: Node, thicken, extent: float, resolution: int) -> tuple[Node, float]:
    if thicken is None or thicken == 0:
        return root, 0.0
    if thicken == "auto":
        # 1.5 voxels of the final grid, whose bounds grow by the distance itself:
        # h = (extent + 2 t) / (resolution - 2 pad) with t = 1.5 h.
        h = extent / (resolution - 2 * meshing.PAD_CELLS - 3)
        return Offset(root, distance=1.5 * h, path="thicken"), 1.5 * h
    distance = float(thicken)
    if not np.isfinite(distance) or distance < 0:
        raise UsageError(f"--thicken: must be >= 0 or 'auto', got {thicken}")
    return Offset(root, distance=distance, path="thicken"), distance


def _feature_warnings(root: Node, grid: Grid, resolution: int) -> list[str]:
    feature = root.smallest_feature()
    if feature is None or feature >= 2 * grid.h:
        return []
    need = meshing.resolution_for_feature(feature, grid, resolution)
    return [f"the smallest features ({feature:.3g}) are under 2 voxels ({grid.h:.3g} each): the mesh "
            f"stays closed but does not show them; --resolution {need} would"]


def peak_memory_bytes() -> int:
    """Peak resident memory of this process plus the private memory of manifold3d's child.

    An upper bound on the combined peak (the two need not coincide).  Linux
    reports ru_maxrss in kibibytes.
    """
    from .validate import CHILD_PRIVATE_BYTES

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 + CHILD_PRIVATE_BYTES[0]
