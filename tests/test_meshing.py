"""Meshes against analytic volume, area and topology, with tolerances from the voxel size."""

import math

import numpy as np
import pytest
from truth import menger_occupancy, solid_genus

import sdfmesh
from sdfmesh import nodes as n
from sdfmesh.errors import NonFiniteError, NothingToMesh, UsageError
from sdfmesh.grid import plan_grid

pytestmark = pytest.mark.device


def test_sphere_volume_area_and_vertex_error(mesh):
    r = 1.0
    for res in (48, 96):
        result = mesh(n.Sphere(radius=r), res)
        h, c = result.grid.h, result.check
        assert c.manifold and c.genus == 0 and c.components == 1
        # Flat triangles between vertices interpolated on grid edges sit inside the
        # sphere by at most the chord sagitta (sqrt(3) h)^2 / (8 r) plus the linear
        # interpolation error h^2 / (8 r): so |dV| <= area * h^2 / (2 r).
        assert abs(c.volume - 4 / 3 * math.pi * r ** 3) <= 4 * math.pi * r ** 2 * h ** 2 / (2 * r)
        assert abs(c.area - 4 * math.pi * r ** 2) <= 4 * math.pi * r ** 2 * 3 * h ** 2 / r ** 2
        # Vertices lie on grid edges at the interpolated root: |f(v)| <= h^2 / (8 r) + float32.
        assert result.report["max_vertex_error"] <= h / (8 * r) + 1e-3


def test_faces_point_outward(mesh):
    result = mesh(n.Sphere(radius=1.0), 32)
    v, f = result.vertices, result.faces
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centres = v[f].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", normals, centres) > 0)
    assert result.check.volume > 0


def test_torus_is_genus_one_with_its_volume(mesh):
    big, small = 1.0, 0.3
    result = mesh(n.Torus(major_radius=big, minor_radius=small), 96)
    h, c = result.grid.h, result.check
    assert c.manifold and c.genus == 1 and c.components == 1
    exact = 2 * math.pi ** 2 * big * small ** 2
    area = 4 * math.pi ** 2 * big * small
    assert abs(c.volume - exact) <= area * h ** 2 / (2 * small)


def test_box_volume_and_area(mesh):
    size = (1.0, 0.8, 0.6)
    result = mesh(n.Box(size=size), 96)
    h, c = result.grid.h, result.check
    edges = 4 * sum(size)
    assert c.manifold and c.genus == 0
    # Flat faces are exact; marching cubes chamfers each edge within one cell:
    # at most h^2 / 2 of volume and (2 - sqrt 2) h of area per unit of edge length.
    assert abs(c.volume - np.prod(size)) <= edges * h ** 2 / 2
    area = 2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
    assert 0 <= area - c.area <= edges * (2 - math.sqrt(2)) * h


@pytest.mark.parametrize("level,resolution", [(1, 40), (2, 100)])
def test_menger_genus_and_volume_match_the_voxel_model(level, resolution, mesh):
    result = mesh(n.Menger(level=level, size=2.0), resolution)
    c, h = result.check, result.grid.h
    assert c.manifold and c.components == 1
    assert c.genus == solid_genus(menger_occupancy(level))  # 5 and 81
    exact = 8 * (20 / 27) ** level
    # Every edge of the voxel model is chamfered within a cell: h^2 / 2 per unit length.
    occ = menger_occupancy(level)
    cell = 2 / 3 ** level
    edge_length = 12 * occ.sum() * cell  # an overestimate: every cube's 12 edges
    assert abs(c.volume - exact) <= edge_length * h ** 2 / 2


def test_no_duplicate_vertices_and_no_zero_area_triangles(mesh):
    # Resolution 27 + padding puts Menger planes near samples; the offset and tie
    # rule must still give welded, non-degenerate triangles.
    result = mesh(n.Menger(level=2), 85)
    v = result.vertices
    assert len(np.unique(v, axis=0)) == len(v)
    assert result.check.degenerate_triangles == 0
    assert result.check.manifold


def test_aligned_grid_relies_on_the_tie_rule(mesh):
    """With no offset, a box's faces fall exactly on samples; the tie rule alone keeps
    the mesh closed and free of zero-area triangles."""
    box = n.Box(size=(1.0, 1.0, 1.0))
    lo, hi = box.bounds()
    grid = plan_grid(lo, hi, 36, offset=0.0)
    on_face = (0.5 - grid.origin[0]) / grid.h
    assert abs(on_face - round(on_face)) < 1e-9  # samples do land on the face
    result = mesh(box, 36, grid_offset=0.0)
    assert result.check.manifold and result.check.genus == 0
    assert result.check.degenerate_triangles == 0


def test_surface_touching_the_bounds_still_closes(mesh):
    # Given bounds exactly at the surface, the padding keeps the outer layer outside.
    scene = sdfmesh.Scene(root=n.Sphere(radius=1.0))
    result = mesh(scene, 24)
    assert result.check.manifold and result.check.watertight


def test_nothing_to_mesh_is_said_in_words(mesh):
    scene = sdfmesh.scene_from_table({"sdf": {"type": "sphere", "radius": 1.0},
                                      "mesh": {"bounds": [[3, 3, 3], [4, 4, 4]]}})
    with pytest.raises(NothingToMesh, match="nothing to mesh"):
        mesh(scene, 16)
    inside = sdfmesh.scene_from_table({"sdf": {"type": "sphere", "radius": 5.0},
                                       "mesh": {"bounds": [[-1, -1, -1], [1, 1, 1]]}})
    with pytest.raises(NothingToMesh, match="inside"):
        mesh(inside, 16)


def test_surface_beyond_given_bounds_is_refused(mesh):
    scene = sdfmesh.scene_from_table({"sdf": {"type": "sphere", "radius": 1.0},
                                      "mesh": {"bounds": [[0.0, -2, -2], [2, 2, 2]]}})
    with pytest.raises(NothingToMesh, match="edge of the grid"):
        mesh(scene, 16)


def test_unbounded_scene_is_refused(mesh):
    with pytest.raises(UsageError, match="unbounded"):
        mesh(n.Plane(), 16)
    # Bounded by intersection with a box, a half-space meshes.
    result = mesh(n.Intersection(n.Plane(normal=(0, 1, 0), offset=0.2), n.Box()), 32)
    assert result.check.manifold
    assert result.check.volume == pytest.approx(0.7, abs=0.01)


class _NaNNode(n.Sphere):
    """A test node whose kernel is NaN where x > 0.3: sqrt of a negative number."""

    type_name = "nan_test"

    def emit(self, em, pt):
        return em.let(f"sqrt(0.3f - {pt[0]}) - {em.param(self.radius)}", self)


def test_nan_from_a_kernel_is_found_and_located(mesh):
    with pytest.raises(NonFiniteError) as err:
        mesh(_NaNNode(radius=0.5), 16)
    message = str(err.value)
    assert "nan" in message.lower() and "position (" in message
    x = float(message.split("position (")[1].split(",")[0])
    assert x > 0.3  # the first bad sample really is where the SDF is undefined


def test_memory_refusal_happens_before_allocation(mesh):
    import tracemalloc

    tracemalloc.start()
    with pytest.raises(UsageError, match="memory budget"):
        mesh(n.Sphere(), 4000, max_memory=2 ** 30)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50 * 2 ** 20  # a 4000^3 grid would be 238 GiB


def test_double_precision_meshes_the_same_shape(mesh):
    a = mesh(n.Menger(level=2), 60)
    b = mesh(n.Menger(level=2), 60, precision="double")
    assert b.report["precision"] == "double"
    assert a.check.genus == b.check.genus == 81
    assert a.check.volume == pytest.approx(b.check.volume, rel=1e-5)


def test_report_has_the_promised_fields(mesh):
    report = mesh(n.Torus(), 32).report
    for key in ("triangles", "vertices", "watertight", "manifold", "components", "genus",
                "euler_characteristic", "volume", "area", "bounds", "resolution", "voxel_size",
                "lipschitz", "evaluations", "device", "timings", "peak_memory_bytes",
                "max_vertex_error"):
        assert key in report, key
    timings = report["timings"]
    for stage in ("codegen", "build", "sample", "mesh", "validate"):
        assert timings[stage] > 0, stage  # each stage ran and was timed
    # One after another, these stages of the job fit in its wall time (sample and mesh are
    # summed over bricks on threads, so they may not).
    assert timings["codegen"] + timings["build"] + timings["validate"] <= timings["total"]
    assert report["euler_characteristic"] == 0 and report["genus"] == 1
    assert report["evaluations"] >= np.prod(report["grid_shape"])
