"""The mesh against the SDF it came from: in image space and in 3D.

The sphere tracer and pyvista's rasterizer share one camera model (camera.py),
so the two images agree pixel for pixel where the shapes agree, and every
disagreement is a real difference between mesh and SDF:

* image space: silhouette IoU, depth error where both hit, normal angle error,
  the share of pixels that disagree;
* geometry: mesh -> SDF (|f| / L at vertices and at points spread over the
  faces) and SDF -> mesh (the tracer's hits, projected onto f = 0, to the
  nearest point of the mesh), a two-sided Hausdorff estimate and an RMS, in
  voxels and in scene units; volume and area against closed forms where the
  scene has them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .camera import Camera
from .exact import exact_distance
from .geometry import (exact_distance_to_mesh, polydata, project_to_surface, sample_faces,
                       triangle_cross)
from .render import RenderResult, RenderSettings, linear_to_srgb8
from .sampling import Evaluator

FACE_SAMPLES = 200_000
SURFACE_SAMPLES = 100_000


@dataclass
class Raster:
    """A mesh rasterized with a Camera: the same arrays as a RenderResult."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, distance along the ray, NaN where nothing was hit
    normals: np.ndarray  # (H, W, 3) float32, NaN where nothing was hit

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.depth)


def _offscreen_vtk():
    """Off screen, VTK tries an X display first and warns on stderr when there is none;
    where no display is set, go straight to EGL (an environment choice the user can override)."""
    import os

    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _polydata(verts, faces):
    _offscreen_vtk()
    return polydata(verts, faces)


def _plotter(camera: Camera):
    _offscreen_vtk()
    import pyvista as pv

    plotter = pv.Plotter(off_screen=True, window_size=(camera.width, camera.height))
    plotter.disable_anti_aliasing()  # a pixel is hit or not, as in the tracer
    plotter.camera.position = camera.position
    plotter.camera.focal_point = camera.target
    plotter.camera.up = camera.up
    plotter.camera.view_angle = camera.fov  # VTK's view angle is vertical, like ours
    return plotter


def rasterize(verts: np.ndarray, faces: np.ndarray, camera: Camera,
              settings: RenderSettings | None = None) -> Raster:
    """Draw the mesh off screen with pyvista: a shaded image, depth and normals."""
    import pyvista as pv

    settings = settings or RenderSettings()
    mesh = _shading_mesh(verts, faces)
    normals = np.asarray(mesh.point_data["Normals"], dtype=np.float64)

    plotter = _plotter(camera)
    # Shaded in linear light, as the tracer shades, and encoded to sRGB after: VTK
    # lights whatever colours it is given, and given sRGB ones it darkened every slope
    # (the mesh's picture 33-40 levels of 255 darker than the tracer's on the torus, the
    # part and the rock; 2.7-5 now, the median under 3, the tracer's shadows aside).
    plotter.set_background(_linear(settings.background))
    plotter.remove_all_lights()
    for light in settings.lights:  # the tracer's lights, as VTK lights
        if light.direction is not None:
            vtk_light = pv.Light(position=tuple(np.asarray(light.direction) * 100.0),
                                 focal_point=(0, 0, 0), light_type="scene light")
            vtk_light.positional = False
        else:
            vtk_light = pv.Light(position=light.position, light_type="scene light")
            vtk_light.positional = True
        vtk_light.diffuse_color = tuple(light.color)
        vtk_light.intensity = light.intensity
        plotter.add_light(vtk_light)
    plotter.add_mesh(mesh, color=_linear(settings.base_color()), smooth_shading=True,
                     ambient=settings.ambient, diffuse=settings.diffuse,
                     specular=settings.specular, specular_power=settings.shininess)
    plotter.camera.clipping_range = _clipping_range(verts, camera)
    rgb = linear_to_srgb8(plotter.screenshot(return_img=True).astype(np.float64) / 255.0)
    # -z in camera space, NaN for background (the far plane), converted with the range drawn
    depth_z = plotter.get_image_depth(fill_value=np.nan, reset_camera_clipping_range=False)
    plotter.close()

    normal_image = _normal_pass(mesh, normals, camera)
    _, directions = camera.rays()
    forward = camera.basis()[2]
    depth = (-depth_z / (directions @ forward)).astype(np.float32)  # along the ray, like the tracer
    normal_image[~np.isfinite(depth)] = np.nan
    return Raster(rgb=np.asarray(rgb, dtype=np.uint8), depth=depth, normals=normal_image)


def _clipping_range(verts, camera: Camera) -> tuple[float, float]:
    """Near and far planes around the mesh, with room on both sides.

    The background is told from the mesh by its depth: the far plane, to a relative
    1e-5 (pyvista).  VTK's own range for a sphere put the near plane at a thousandth
    of the far one (and its default is 0.01 to 1000), where the depth buffer's
    resolution at the far plane is coarser than that: the background came out
    short of it and counted as mesh (the sphere's silhouettes: IoU 0.40).
    """
    forward = camera.basis()[2]
    along = (np.asarray(verts, dtype=np.float64) - np.asarray(camera.position)) @ forward
    far = 2.0 * float(along.max(initial=1.0))
    near = max(0.5 * float(along.min(initial=far)), 1e-3 * far)
    return near, far


FEATURE_ANGLE = 30.0  # degrees: faces meeting more sharply than this are shaded apart


def _shading_mesh(verts, faces):
    """The mesh as drawn: split along edges sharper than FEATURE_ANGLE (VTK's
    vtkPolyDataNormals duplicates their vertices), with normals by Max's weights
    on the split mesh, so flat faces stay flat and smooth surfaces smooth.

    Unsplit, a simplified sponge's faces (a few triangles each, every corner on
    an edge of the solid) took their corners' normals averaged over faces at
    right angles: 26 degrees off on average at 128 cells; split, 0.6."""
    split = _polydata(verts, faces).compute_normals(
        cell_normals=False, point_normals=True, split_vertices=True,
        feature_angle=FEATURE_ANGLE, auto_orient_normals=False, consistent_normals=False)
    points = np.asarray(split.points, dtype=np.float64)
    triangles = np.asarray(split.regular_faces, dtype=np.int64)
    split.point_data["Normals"] = vertex_normals(points, triangles).astype(np.float32)
    split.point_data.active_normals_name = "Normals"
    return split


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals per vertex by Max's weights (N. Max, 1999): each face's
    a x b / (|a|^2 |b|^2) for its two edges a, b at the vertex, exact for vertices
    on a sphere.

    VTK's vtkPolyDataNormals gives every face around a vertex the same weight, so
    a simplified mesh's slivers (caps meet their neighbours in thin triangles)
    darken the shading in streaks.  Measured against the tracer's normals (the
    SDF's gradient) at 128 cells, mean over the pixels: a torus simplified within
    a quarter voxel 1.36 degrees with VTK's, 0.69 weighted by area, 0.39 with
    these; unsimplified 0.43, 0.56 and 0.40 (the sphere: 0.24, 0.26, 0.23)."""
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    corner, weighted = [], []
    for k in range(3):
        here, after, before = v[f[:, k]], v[f[:, (k + 1) % 3]], v[f[:, (k + 2) % 3]]
        a, b = after - here, before - here
        weight = np.einsum("ij,ij->i", a, a) * np.einsum("ij,ij->i", b, b)
        corner.append(f[:, k])
        weighted.append(triangle_cross(here, after, before)
                        / np.where(weight > 0, weight, np.inf)[:, None])
    corner, weighted = np.concatenate(corner), np.concatenate(weighted)
    total = np.stack([np.bincount(corner, weighted[:, i], len(v)) for i in range(3)], axis=1)
    length = np.linalg.norm(total, axis=1, keepdims=True)
    return total / np.where(length > 0, length, 1.0)


def _linear(colour) -> tuple[float, float, float]:
    """A linear colour for VTK to shade with, clipped to [0, 1]."""
    return tuple(float(c) for c in np.clip(np.asarray(colour, dtype=float), 0.0, 1.0))


def _normal_pass(mesh, normals, camera: Camera) -> np.ndarray:
    """World-space normals per pixel: drawn as unlit colours and decoded (8 bits: ~0.5 degrees)."""
    colours = np.clip(np.round((normals + 1) * 127.5), 0, 255).astype(np.uint8)
    coloured = mesh.copy()
    coloured.point_data["rgb"] = colours
    plotter = _plotter(camera)
    plotter.set_background((0, 0, 0))
    plotter.add_mesh(coloured, scalars="rgb", rgb=True, lighting=False, smooth_shading=True)
    img = plotter.screenshot(return_img=True).astype(np.float32)
    plotter.close()
    n = img / 127.5 - 1
    return (n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-6)).astype(np.float32)


# -- measurements ------------------------------------------------------------------------

def image_metrics(render: RenderResult, raster: Raster, voxel: float) -> dict:
    a, b = render.hit, raster.hit
    union = int(np.count_nonzero(a | b))
    both = a & b
    depth_err = np.abs(render.depth[both].astype(np.float64) - raster.depth[both]) / voxel
    cosine = np.clip(np.einsum("ij,ij->i", render.normals[both].astype(np.float64),
                               raster.normals[both].astype(np.float64)), -1, 1)
    angle = np.degrees(np.arccos(cosine))
    return {
        "silhouette_iou": float(np.count_nonzero(both) / union) if union else 1.0,
        "silhouette_disagree_pixels": int(np.count_nonzero(a ^ b)),
        "disagree_fraction": float(np.count_nonzero((a ^ b) | _deep(both, render, raster, voxel))
                                   / a.size),
        "depth_error_mean_voxels": _stat(depth_err, np.mean),
        "depth_error_p95_voxels": _stat(depth_err, lambda x: np.percentile(x, 95)),
        "depth_error_max_voxels": _stat(depth_err, np.max),
        "normal_error_mean_degrees": _stat(angle, np.mean),
        "normal_error_max_degrees": _stat(angle, np.max),
        "pixels_compared": int(np.count_nonzero(both)),
    }


def _deep(both, render, raster, voxel, limit=2.0):
    """Pixels both hit whose depths differ by more than `limit` voxels."""
    out = np.zeros_like(both)
    out[both] = np.abs(render.depth[both] - raster.depth[both]) > limit * voxel
    return out


def _stat(x, fn):
    return float(fn(x)) if len(x) else None


def geometry_metrics(root, verts, faces, voxel: float, surface_points: np.ndarray | None,
                     evaluator: Evaluator | None = None) -> dict:
    """Mesh -> SDF and SDF -> mesh distances, and volume and area against closed forms."""
    evaluator = evaluator or Evaluator(root, precision="double")
    lipschitz = root.lipschitz()
    on_faces = sample_faces(verts, faces, min(FACE_SAMPLES, 4 * len(faces)))
    points = np.vstack([verts, on_faces])
    exact = exact_distance(root)  # where |f| / L would understate the distance
    to_sdf = (np.abs(exact(points)) if exact else np.abs(evaluator.points(points)) / lipschitz)
    out = {"mesh_to_sdf_max": float(to_sdf.max()), "mesh_to_sdf_rms": _rms(to_sdf),
           "distance": "exact (explicit cells)" if exact else "|f| / L"}
    to_mesh = np.zeros(0)
    if surface_points is not None and len(surface_points):
        on_surface = project_to_surface(evaluator.points, surface_points)
        converged = np.abs(evaluator.points(on_surface)) < 1e-3 * voxel
        to_mesh = exact_distance_to_mesh(on_surface[converged], verts, faces)
        out["surface_points"] = int(np.count_nonzero(converged))
    out["sdf_to_mesh_max"] = float(to_mesh.max()) if len(to_mesh) else None
    out["sdf_to_mesh_rms"] = _rms(to_mesh) if len(to_mesh) else None
    both = np.concatenate([to_sdf, to_mesh])
    out["hausdorff"] = float(both.max())
    out["rms"] = _rms(both)
    for key in [k for k in out if k.startswith(("mesh_to", "sdf_to", "hausdorff", "rms"))]:
        if out[key] is not None:
            out[key + "_voxels"] = out[key] / voxel
    out.update(_volume_area(root, verts, faces))
    return out


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _volume_area(root, verts, faces) -> dict:
    from .validate import volume_and_area

    volume, area, _ = volume_and_area(np.asarray(verts, dtype=np.float64), faces)
    out = {"volume": volume, "area": area, "analytic_volume": root.analytic_volume(),
           "analytic_area": root.analytic_area()}
    for name in ("volume", "area"):
        exact = out[f"analytic_{name}"]
        out[f"{name}_error"] = (out[name] - exact) / exact if exact else None
    return out


def hit_points(render: RenderResult, limit: int = SURFACE_SAMPLES, seed: int = 0) -> np.ndarray:
    """3D positions of the tracer's hits (a random subset of at most `limit`)."""
    origins, directions = render.camera.rays()
    hit = render.hit
    points = np.asarray(origins, dtype=float) + render.depth[..., None].astype(float) * directions
    points = points[hit]
    if len(points) > limit:
        points = points[np.random.default_rng(seed).choice(len(points), limit, replace=False)]
    return points


# -- the picture ----------------------------------------------------------------------------

def difference_image(render: RenderResult, raster: Raster, voxel: float,
                     full_scale: float = 2.0) -> np.ndarray:
    """Depth difference as a colour map (blue: mesh in front, red: mesh behind, white: equal,
    saturating at `full_scale` voxels); silhouette disagreements in magenta (only the SDF
    hits) and green (only the mesh hits); grey where neither hits."""
    h, w = render.depth.shape
    out = np.full((h, w, 3), 0.18)
    both = render.hit & raster.hit
    diff = np.zeros((h, w))
    diff[both] = (raster.depth[both] - render.depth[both]) / voxel
    t = np.clip(diff / full_scale, -1, 1)
    white = np.ones(3)
    red, blue = np.array([0.85, 0.1, 0.1]), np.array([0.1, 0.3, 0.9])
    colour = np.where(t[..., None] >= 0, white + t[..., None] * (red - white),
                      white - t[..., None] * (blue - white))
    out[both] = colour[both]
    out[render.hit & ~raster.hit] = (1.0, 0.0, 1.0)
    out[raster.hit & ~render.hit] = (0.1, 0.9, 0.2)
    return linear_to_srgb8(out)


def side_by_side(images: list[np.ndarray], labels: list[str], caption: list[str] = (),
                 warning: str | None = None) -> np.ndarray:
    """The panels in a row, labelled, with the caption below; a warning goes first, in red."""
    import textwrap

    from PIL import Image, ImageDraw

    h = max(i.shape[0] for i in images)
    width = sum(i.shape[1] for i in images) + 8 * (len(images) - 1)
    wrap = max(20, width // 6 - 2)
    alarm = textwrap.wrap(warning, wrap) if warning else []
    lines = alarm + [w for c in caption for w in textwrap.wrap(c, wrap)]
    gap, top, bottom = 8, 22, 6 + 14 * len(lines)
    canvas = Image.new("RGB", (width, h + top + bottom), (24, 24, 28))
    x = 0
    draw = ImageDraw.Draw(canvas)
    for img, label in zip(images, labels):
        canvas.paste(Image.fromarray(img), (x, top))
        draw.text((x + 6, 5), label, fill=(235, 235, 235))
        x += img.shape[1] + gap
    for n, line in enumerate(lines):
        colour = (255, 80, 80) if n < len(alarm) else (200, 200, 200)
        draw.text((6, top + h + 4 + 14 * n), line, fill=colour)
    return np.asarray(canvas)


@dataclass
class Comparison:
    report: dict
    image: np.ndarray  # the three panels side by side
    render: RenderResult
    raster: Raster


def compare_scene(scene, resolution: int | None = None, mesh=None, camera: Camera | None = None,
                  settings: RenderSettings | None = None,
                  mesh_options: dict | None = None) -> Comparison:
    """Mesh the scene (with mesh_scene's `mesh_options`, e.g. sharp, refine, tolerance;
    or take `mesh` = (verts, faces)), render both ways, measure.

    Distances are reported in scene units and in voxels of the grid that
    `resolution` gives for this scene (for an existing mesh: the voxels it
    would have been meshed with).
    """
    from .pipeline import mesh_scene, plan
    from .render import Renderer, make_camera, settings_from_table, view_from_table
    from .scene import as_scene

    scene = as_scene(scene)
    resolution = resolution or scene.mesh.resolution
    voxel = plan(scene, resolution).h
    report: dict = {"resolution": resolution, "voxel_size": voxel}
    if mesh is None:
        result = mesh_scene(scene, resolution=resolution, **(mesh_options or {}))
        verts, faces = result.vertices, result.faces
        report["mesh"] = {k: result.report[k] for k in ("triangles", "manifold", "genus",
                                                        "components", "max_vertex_error",
                                                        "problems")}
        report["mesh"]["options"] = dict(mesh_options or {})
        report["mesh"]["warnings"] = list(result.report["warnings"])  # the mesher's own
        report["mesh"]["closed"] = result.report["watertight"]
    else:
        verts, faces = (np.asarray(m) for m in mesh)
        report["mesh"] = foreign_mesh_report(verts, faces)
    settings = settings or settings_from_table(scene.render)
    camera = camera or make_camera(scene.root, view_from_table(scene.render))
    # Trace to a hundredth of a voxel, so that depth differences are the mesh's, not the
    # tracer's (its default stops within half a pixel's footprint).
    distance = float(np.linalg.norm(np.subtract(camera.position, camera.target))) or 1.0
    settings = replace(settings, hit_tolerance=float(np.clip(0.01 * voxel / distance, 1e-6, 0.1)))
    render = Renderer(scene.root).render(camera, settings)
    raster = rasterize(verts, faces, camera, settings)
    report["image"] = image_metrics(render, raster, voxel)
    report["geometry"] = geometry_metrics(scene.root, verts, faces, voxel, hit_points(render))
    report["camera"] = {"position": list(camera.position), "target": list(camera.target),
                        "up": list(camera.up), "fov": camera.fov, "width": camera.width,
                        "height": camera.height}
    report["warnings"] = ([w for w in [mesh_warning(report)] if w]
                          + report["mesh"].get("warnings", []))
    image = side_by_side([render.rgb, raster.rgb, difference_image(render, raster, voxel)],
                         ["sphere-traced SDF", "mesh: NOT CLOSED" if not report["mesh"].get(
                             "closed", True) else "mesh, rasterized (pyvista)", "depth difference"],
                         caption=["depth difference: white equal, blue mesh nearer, red mesh "
                                  "farther (full colour at 2 voxels); magenta: only the SDF is hit, "
                                  "green: only the mesh.", summary(report)],
                         warning=mesh_warning(report))
    return Comparison(report=report, image=image, render=render, raster=raster)


def foreign_mesh_report(verts, faces) -> dict:
    """A mesh given from outside is measured as it is, but checked first: its volume
    error and the Hausdorff figures mean a solid's only where it is a closed manifold."""
    from .validate import check_mesh

    check = check_mesh(verts, faces, use_manifold3d=False)
    return {"triangles": int(len(faces)), "closed": check.watertight, "manifold": check.manifold,
            "boundary_edges": check.boundary_edges, "problems": check.problems,
            "genus": check.genus, "components": check.components}


def mesh_warning(report: dict) -> str | None:
    """What the figures do not mean, for a mesh that is not a closed manifold."""
    mesh = report["mesh"]
    if mesh.get("manifold", True):
        return None
    what = "NOT closed" if not mesh.get("closed", True) else "not a manifold"
    return (f"The mesh is {what}: {'; '.join(mesh.get('problems') or ['see the report'])}. Its "
            "volume is not a solid's, so the volume error means little, and the Hausdorff and "
            "RMS figures measure a surface with holes against the SDF's closed one.")


def summary(report: dict) -> str:
    i, g = report["image"], report["geometry"]
    flag = mesh_warning(report) and ("mesh NOT closed" if not report["mesh"].get("closed", True)
                                      else "mesh not a manifold")
    parts = ([flag] if flag else []) + [f"IoU {i['silhouette_iou']:.4f}",
             f"depth error mean {_fmt(i['depth_error_mean_voxels'])} / max "
             f"{_fmt(i['depth_error_max_voxels'])} voxels",
             f"normals {_fmt(i['normal_error_mean_degrees'])} deg mean",
             f"Hausdorff {g['hausdorff_voxels']:.3f} voxels ({g['hausdorff']:.3g})",
             f"RMS {g['rms_voxels']:.3f} voxels"]
    if g.get("volume_error") is not None:
        parts.append(f"volume {100 * g['volume_error']:+.3f}%")
    return ", ".join(parts)


def _fmt(x):
    return "n/a" if x is None else f"{x:.3f}"
