"""The mesh against the SDF: one camera model, and measurements with known answers."""

import numpy as np
import pytest

import sdfmesh
from sdfmesh import nodes as n
from sdfmesh.camera import Camera
from sdfmesh.compare import compare_scene, geometry_metrics, image_metrics, rasterize
from sdfmesh.render import Renderer, RenderSettings, make_camera

pytestmark = pytest.mark.device
CAMERA = Camera(position=(1.6, 1.1, 2.6), target=(0.05, -0.03, 0.0), fov=40, width=120, height=90)


def analytic_sphere_hits(camera, radius, centre=(0, 0, 0)):
    origins, directions = camera.rays()
    oc = np.asarray(origins, dtype=float) - centre
    b = np.einsum("...i,...i", oc, directions)
    c = np.einsum("...i,...i", oc, oc) - radius ** 2
    return b * b - c >= 0


def edge_band(mask):
    """Pixels within one pixel (8-neighbourhood) of the mask's boundary."""
    padded = np.pad(mask, 1, mode="edge")
    h, w = mask.shape
    shifted = [padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    return np.any([s != mask for s in shifted], axis=0)


def test_both_renderers_frame_a_sphere_to_the_pixel():
    sphere = n.Sphere(radius=0.8)
    result = sdfmesh.mesh_scene(sphere, resolution=160)
    traced = Renderer(sphere).render(CAMERA, RenderSettings(hit_tolerance=1e-5))
    raster = rasterize(result.vertices, result.faces, CAMERA)
    truth = analytic_sphere_hits(CAMERA, 0.8)
    band = edge_band(truth)
    for name, mask in (("tracer", traced.hit), ("pyvista", raster.hit)):
        wrong = mask != truth
        assert np.all(band[wrong]), f"{name} disagrees with the analytic silhouette off its edge"
    assert np.all(band[traced.hit != raster.hit])
    assert image_metrics(traced, raster, result.grid.h)["silhouette_iou"] > 0.98


def test_the_background_stays_background_from_the_default_camera():
    """pyvista tells the background by its depth, the far plane's.  Drawn with VTK's
    clipping range (for a sphere the near plane at a thousandth of the far one, where
    the depth buffer is coarser than pyvista's tolerance at the far plane), every
    background pixel counted as mesh: `sdfmesh compare` of a sphere gave IoU 0.40."""
    sphere = n.Sphere(radius=1.0)
    result = sdfmesh.mesh_scene(sphere, resolution=64)
    camera = make_camera(sphere, {"width": 160, "height": 120})
    raster = rasterize(result.vertices, result.faces, camera)
    truth = analytic_sphere_hits(camera, 1.0)
    assert 0.2 < truth.mean() < 0.8
    assert np.all(edge_band(truth)[raster.hit != truth])


def test_the_mesh_is_shaded_in_the_tracers_light():
    """Both pictures are lit in linear light and encoded to sRGB: given sRGB colours, VTK
    darkened every slope: the sphere's pixels 40 levels of 255 off on average, now 2.8."""
    sphere = n.Sphere(radius=0.8)
    result = sdfmesh.mesh_scene(sphere, resolution=96)
    settings = RenderSettings(shadows="none", ao=False, reflection_depth=0)
    traced = Renderer(sphere).render(CAMERA, settings)
    raster = rasterize(result.vertices, result.faces, CAMERA, settings)
    both = traced.hit & raster.hit
    difference = np.abs(traced.rgb.astype(float) - raster.rgb.astype(float))[both]
    assert difference.mean() < 6
    assert np.abs(traced.rgb[~traced.hit].astype(float) - raster.rgb[~traced.hit]).mean() < 2


def test_hausdorff_shrinks_with_the_voxel_size():
    sphere = n.Sphere(radius=0.8)
    errors = []
    for res in (24, 48, 96):
        c = compare_scene(sphere, resolution=res, camera=CAMERA)
        errors.append((c.report["geometry"]["hausdorff"], c.report["geometry"]["hausdorff_voxels"]))
    scene_units = [e[0] for e in errors]
    # Marching cubes on a smooth surface: vertex error O(h^2), so halving h should at
    # least halve the error in scene units (measured: about a quarter).
    assert scene_units[1] < 0.5 * scene_units[0] and scene_units[2] < 0.5 * scene_units[1]
    assert errors[2][1] < errors[0][1]  # and in voxels it shrinks too


def test_a_mesh_moved_by_one_voxel_is_one_voxel_off():
    sphere = n.Sphere(radius=0.8)
    meshed = sdfmesh.mesh_scene(sphere, resolution=64)
    h = meshed.grid.h
    moved = meshed.vertices + np.array([h, 0, 0])
    g = geometry_metrics(sphere, moved, meshed.faces, h, surface_points=None)
    assert g["mesh_to_sdf_max_voxels"] == pytest.approx(1.0, abs=0.05)
    c = compare_scene(sphere, resolution=64, mesh=(moved, meshed.faces), camera=CAMERA)
    assert c.report["geometry"]["hausdorff_voxels"] == pytest.approx(1.0, abs=0.05)
    assert c.report["geometry"]["sdf_to_mesh_max_voxels"] == pytest.approx(1.0, abs=0.1)


def test_a_hole_in_the_mesh_is_caught_by_the_images():
    sphere = n.Sphere(radius=0.8)
    meshed = sdfmesh.mesh_scene(sphere, resolution=64)
    v, f = meshed.vertices, meshed.faces
    facing = 0.8 * np.asarray(CAMERA.position) / np.linalg.norm(CAMERA.position)
    centres = v[f].mean(axis=1)
    holed = f[np.linalg.norm(centres - facing, axis=1) > 0.25]  # a hole facing the camera
    whole = compare_scene(sphere, resolution=64, mesh=(v, f), camera=CAMERA).report["image"]
    broken = compare_scene(sphere, resolution=64, mesh=(v, holed), camera=CAMERA).report["image"]
    # Through the hole the rasterizer sees the far inside of the sphere: far behind the SDF.
    assert whole["depth_error_max_voxels"] < 3
    assert broken["depth_error_max_voxels"] > 20
    assert broken["disagree_fraction"] > whole["disagree_fraction"] + 0.01


def test_a_missing_part_is_caught_by_the_silhouette():
    pair = n.Union(n.Sphere(radius=0.5).translate((-0.6, 0, 0)), n.Sphere(radius=0.5).translate((0.6, 0, 0)))
    meshed = sdfmesh.mesh_scene(pair, resolution=64)
    v, f = meshed.vertices, meshed.faces
    one_part = f[v[f[:, 0], 0] < 0]
    report = compare_scene(pair, resolution=64, mesh=(v, one_part), camera=CAMERA).report["image"]
    assert report["silhouette_iou"] < 0.7
    assert report["silhouette_disagree_pixels"] > 500


def test_volume_and_area_are_held_to_closed_forms():
    c = compare_scene(n.Torus(major_radius=0.7, minor_radius=0.25), resolution=96, camera=CAMERA)
    g = c.report["geometry"]
    assert g["analytic_volume"] == pytest.approx(2 * np.pi ** 2 * 0.7 * 0.25 ** 2)
    assert abs(g["volume_error"]) < 0.01 and abs(g["area_error"]) < 0.01


def test_compare_command_writes_the_picture_and_report(tmp_path, capsys):
    import json
    from pathlib import Path

    from PIL import Image

    from sdfmesh import cli

    examples = Path(__file__).resolve().parent.parent / "examples"
    out, report = tmp_path / "c.png", tmp_path / "c.json"
    code = cli.main(["compare", str(examples / "menger.toml"), "--set", "sdf.level=1",
                     "--resolution", "40", "--width", "96", "--height", "72", "-o", str(out),
                     "--report", str(report)])
    assert code == 0
    assert f"wrote {out}" in capsys.readouterr().out
    r = json.loads(report.read_text())
    assert r["mesh"]["genus"] == 5 and 0.9 < r["image"]["silhouette_iou"] <= 1
    assert Image.open(out).size[0] == 3 * 96 + 2 * 8  # three panels
    assert cli.main(["compare", str(examples / "menger.toml"), "--mesh", str(tmp_path / "no.glb"),
                     "-o", str(out)]) == 2
    assert "--mesh: no such file" in capsys.readouterr().err


@pytest.mark.device
def test_compare_meshes_with_the_options_it_is_given(tmp_path, capsys):
    """compare --sharp: the sponge's chamfers are gone from the measured mesh (its
    Hausdorff falls from over a third of a voxel to hundredths), and the report says how
    it was meshed; a mesh file with meshing options is refused."""
    import json
    from pathlib import Path

    from sdfmesh import cli

    examples = Path(__file__).resolve().parent.parent / "examples"
    common = ["compare", str(examples / "menger.toml"), "--set", "sdf.level=1", "--resolution",
              "40", "--width", "96", "--height", "72"]
    hausdorff = {}
    for flags in ([], ["--sharp"]):
        report = tmp_path / f"c{len(flags)}.json"
        assert cli.main(common + flags + ["-o", str(tmp_path / "c.png"), "--report",
                                          str(report)]) == 0
        r = json.loads(report.read_text())
        assert r["mesh"]["options"]["sharp"] is bool(flags) and r["mesh"]["genus"] == 5
        hausdorff[bool(flags)] = r["geometry"]["hausdorff_voxels"]
    assert hausdorff[False] > 0.3 and hausdorff[True] < 0.05
    assert cli.main(common + ["--mesh", str(tmp_path / "c.png"), "--sharp", "-o",
                              str(tmp_path / "d.png")]) == 2
    assert "--mesh: the file is compared as it is" in capsys.readouterr().err


def test_distances_to_a_mesh_with_zero_area_triangles_stay_finite():
    from sdfmesh.geometry import exact_distance_to_mesh

    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0, 0], [2, 0, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [0, 3, 1], [1, 4, 4]])  # two degenerate: collinear, repeated
    points = np.array([[0.5, -1.0, 0.0], [3.0, 0.0, 0.0], [0.2, 0.2, 0.5]])
    d = exact_distance_to_mesh(points, verts, faces)
    assert np.all(np.isfinite(d))
    assert d == pytest.approx([1.0, 1.0, 0.5])


def test_a_simplified_torus_is_shaded_with_the_sdfs_normals():
    """A simplified mesh's caps meet in slivers.  VTK's vertex normals weight every
    face around a vertex alike and, there, darken the shading in streaks: the
    pixels' normals, against the tracer's (the SDF's gradient), were off by 1.36
    degrees on average at 128 cells; by Max's weights 0.39."""
    from sdfmesh.simplify import simplify

    torus = n.Torus(major_radius=0.8, minor_radius=0.3)
    meshed = sdfmesh.mesh_scene(torus, resolution=128)
    out = simplify(np.asarray(meshed.vertices, np.float64), np.asarray(meshed.faces),
                   0.25 * meshed.grid.h)
    assert len(out.faces) < 0.8 * len(meshed.faces)
    c = compare_scene(torus, resolution=128, mesh=(out.vertices, out.faces))
    assert c.report["image"]["normal_error_mean_degrees"] < 0.6


def test_a_simplified_sponge_is_shaded_flat():
    """A sharp, simplified sponge: a few triangles a face, every corner on an edge of
    the solid.  Shaded without splitting its edges, its faces took normals averaged
    over faces at right angles (26 degrees off on average at 128 cells); split along
    edges sharper than the feature angle, they are flat."""
    from sdfmesh.scene import load_scene

    sponge = load_scene("examples/menger.toml", ["sdf.level=2"])
    meshed = sdfmesh.mesh_scene(sponge, resolution=64, sharp=True, tolerance="0.25vox")
    assert len(meshed.faces) < 2000
    c = compare_scene(sponge, resolution=64, mesh=(meshed.vertices, meshed.faces))
    assert c.report["image"]["normal_error_mean_degrees"] < 2.0
