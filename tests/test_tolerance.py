"""--tolerance through the pipeline: bricks simplified with locked seams, then the whole
mesh; topology recounted independently, distances measured independently."""

import json

import numpy as np
import pytest

from sdfmesh import nodes as n
from sdfmesh.cli import main
from sdfmesh.errors import UsageError
from sdfmesh.geometry import sample_faces
from sdfmesh.pipeline import mesh_scene, parse_tolerance
from sdfmesh.scene import load_scene
from sdfmesh.validate import check_mesh

from truth import menger_occupancy, menger_signed_distance, solid_genus

pytestmark = pytest.mark.device


def _distance_to_mesh(points, verts, faces):
    """Exact distance from points to a mesh: VTK's cell locator (no code of sdfmesh's)."""
    import pyvista as pv

    cells = np.hstack([np.full((len(faces), 1), 3), faces]).astype(np.int64).ravel()
    mesh = pv.PolyData(np.asarray(verts, np.float64), cells)
    cloud = pv.PolyData(np.asarray(points, np.float64)).compute_implicit_distance(mesh)
    return np.abs(np.asarray(cloud["implicit_distance"]))


def test_flat_sponge_collapses_and_keeps_its_genus():
    node = n.Menger(level=2)
    full = mesh_scene(node, resolution=54, sharp=True)
    small = mesh_scene(node, resolution=54, sharp=True, tolerance="0.25vox", brick=16)
    assert small.report["bricks"]["meshed"] > 8  # the seams were simplified in a second pass
    assert len(small.faces) <= 0.05 * len(full.faces)
    independent = check_mesh(small.vertices, small.faces, use_manifold3d=True)
    assert independent.manifold and independent.genus == solid_genus(menger_occupancy(2))
    assert independent.components == 1
    assert small.check.volume == pytest.approx(node.analytic_volume(), rel=1e-5)
    points = np.vstack([small.vertices, sample_faces(small.vertices, small.faces, 20000, seed=4)])
    h = small.report["voxel_size"]
    assert np.abs(menger_signed_distance(points.astype(np.float64), 2)).max() <= 0.25 * h


@pytest.mark.parametrize("example, resolution", [
    ("menger.toml", 40), ("sierpinski.toml", 48), ("part.toml", 56), ("rock.toml", 40),
    ("mandelbulb.toml", 40),
    ("mandelbulb.toml", 48),  # bricks' new edges along a shared seam: four triangles on one edge
    ("mandelbulb.toml", 64),  # specks around one sample flattened: manifold3d deleted them
])
def test_every_example_keeps_its_topology_and_the_bound(example, resolution):
    scene = load_scene(f"examples/{example}")
    plain = mesh_scene(scene, resolution=resolution)
    result = mesh_scene(scene, resolution=resolution, tolerance="0.25vox", brick=16)
    independent = check_mesh(result.vertices, result.faces, use_manifold3d=True)
    assert independent.manifold and not independent.problems
    assert independent.manifold3d_triangles == len(result.faces)
    assert (independent.genus, independent.components) == (plain.check.genus, plain.check.components)
    assert len(result.faces) <= len(plain.faces)
    # Within the tolerance of the meshed surface, both ways, measured here by brute force
    # on a sample of points (exact point-to-triangle distances).
    h = result.report["voxel_size"]
    rng = np.random.default_rng(1)
    forth = sample_faces(result.vertices, result.faces, 3000, seed=2)
    back = plain.vertices[rng.choice(len(plain.vertices), 3000, replace=False)].astype(np.float64)
    assert _distance_to_mesh(forth, plain.vertices, plain.faces).max() <= 0.25 * h * 1.001
    assert _distance_to_mesh(back, result.vertices, result.faces).max() <= 0.25 * h * 1.001


def test_the_report_carries_the_distance_after_simplifying(tmp_path):
    out, report = tmp_path / "s.glb", tmp_path / "r.json"
    code = main(["mesh", "examples/menger.toml", "-o", str(out), "--resolution", "40", "--sharp",
                 "--tolerance", "0.25vox", "--report", str(report), "-q"])
    assert code == 0 and out.exists()
    r = json.loads(report.read_text())
    s = r["simplified"]
    assert s["triangles_after"] == r["triangles"] < s["triangles_before"]
    assert s["genus_before"] == r["genus"] == 1409
    assert 0 <= s["hausdorff_to_sdf_voxels"] <= 0.25
    assert r["tolerance"] == pytest.approx(0.25 * r["voxel_size"])


def test_the_mandelbulb_simplified_is_written_and_its_distance_called_an_estimate(tmp_path,
                                                                                 capsys):
    """The command writes the simplified Mandelbulb (manifold3d keeps every triangle) and
    does not call |f| / L a distance: the scene's distance is only an estimate."""
    out, report = tmp_path / "m.glb", tmp_path / "r.json"
    code = main(["mesh", "examples/mandelbulb.toml", "-o", str(out), "--resolution", "64",
                 "--tolerance", "0.25vox", "--report", str(report)])
    assert code == 0 and out.exists()
    r = json.loads(report.read_text())
    assert r["manifold3d_triangles"] == r["triangles"] == r["simplified"]["triangles_after"]
    assert r["simplified"]["meshed_surface_to_mesh_voxels"] <= 0.25
    assert "the scene's distance is an estimate" in capsys.readouterr().out


@pytest.mark.parametrize("text, expected", [("0.01", 0.01), ("0.5vox", 0.5 * 0.02), (" 2 vox", 0.04)])
def test_tolerance_in_scene_units_or_voxels(text, expected):
    assert parse_tolerance(text, 0.02) == pytest.approx(expected)


@pytest.mark.parametrize("text", ["-1", "0", "nan", "fast", "vox", "1e999"])
def test_impossible_tolerances_are_refused(text, tmp_path):
    with pytest.raises(UsageError, match="--tolerance"):
        parse_tolerance(text, 0.02)
    out = tmp_path / "x.stl"
    code = main(["mesh", "examples/menger.toml", "-o", str(out), "--resolution", "16",
                 "--tolerance", text, "-q"])
    assert code == 2 and not out.exists()
