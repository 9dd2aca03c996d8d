"""Narrow-band meshing against dense meshing; surface projection; memory planning."""

from pathlib import Path

import numpy as np
import pytest

import sdfmesh
from sdfmesh import meshing, sparse
from sdfmesh import nodes as n
from sdfmesh.compare import geometry_metrics
from sdfmesh.sampling import Evaluator

pytestmark = pytest.mark.device
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def edge_keys(verts_grid_units, shape):
    """The grid edge of every vertex (the axis with the fractional coordinate)."""
    frac = np.abs(verts_grid_units - np.round(verts_grid_units))
    axis = np.argmax(frac, axis=1)
    base = np.where(np.arange(3) == axis[:, None], np.floor(verts_grid_units),
                    np.round(verts_grid_units)).astype(np.int64)
    _, ny, nz = shape
    return ((base[:, 0] * ny + base[:, 1]) * nz + base[:, 2]) * 3 + axis


def triangles(verts_grid_units, faces, shape):
    """Triangles as edge-key triples, rotated to start at the smallest (orientation kept)."""
    t = edge_keys(verts_grid_units, shape)[faces]
    r = np.argmin(t, axis=1)
    t = np.stack([t[np.arange(len(t)), (r + k) % 3] for k in range(3)], axis=1)
    return set(map(tuple, t))


def dense_and_sparse(node, resolution, lipschitz=None):
    ev = Evaluator(node)
    grid = meshing.plan_grid(*node.bounds(), resolution)
    tie = meshing.TIE_FRACTION * grid.h
    values = ev.grid(grid, tie=tie)
    dv, df = meshing.marching_cubes(values, grid)
    band = sparse.mesh_band(ev, grid, lipschitz or node.lipschitz(), tie, brick=16)
    dense = triangles((dv - grid.origin) / grid.h, df, grid.shape)
    return dense, triangles(band.verts, band.faces, grid.shape), band


@pytest.mark.parametrize("name", ["menger", "sierpinski", "rock", "part", "mandelbulb"])
def test_sparse_equals_dense_triangle_for_triangle(name):
    root = sdfmesh.load_scene(EXAMPLES / f"{name}.toml").root
    dense, band_tris, band = dense_and_sparse(root, 72)
    assert band_tris == dense
    assert band.kept <= band.bricks


def test_pruning_skips_bricks_far_from_the_surface():
    node = n.Sphere(radius=0.3)
    ev = Evaluator(node)
    grid = meshing.plan_grid(np.full(3, -1.0), np.full(3, 1.0), 96)  # a small sphere, big bounds
    band = sparse.mesh_band(ev, grid, 1.0, meshing.TIE_FRACTION * grid.h, brick=16)
    assert band.kept < 0.3 * band.bricks
    dense_v, dense_f = meshing.marching_cubes(ev.grid(grid, tie=meshing.TIE_FRACTION * grid.h), grid)
    assert triangles(band.verts, band.faces, grid.shape) == triangles(
        (dense_v - grid.origin) / grid.h, dense_f, grid.shape)


def test_pruning_with_an_understated_lipschitz_bound_loses_surface():
    """The equality above is not automatic: prune the rock (L = 26) as if L were 1 and
    surface is lost.  So the bound really is what keeps it whole."""
    rock = n.Displace(n.Sphere(radius=0.8), octaves=4, amplitude=0.2, frequency=3.0, warp=0.5, seed=2)
    dense, band_tris, _ = dense_and_sparse(rock, 64, lipschitz=0.2)
    assert band_tris != dense
    dense, band_tris, _ = dense_and_sparse(rock, 64)
    assert band_tris == dense


def test_auto_picks_dense_for_a_sponge_and_sparse_for_a_small_part(mesh):
    assert mesh(n.Menger(level=2), 64).report["method"] == "dense"  # surface in every brick
    small = sdfmesh.scene_from_table({"sdf": {"type": "sphere", "radius": 0.2},
                                      "mesh": {"bounds": [[-1, -1, -1], [1, 1, 1]]}})
    assert mesh(small, 160).report["method"] == "sparse"


def test_sparse_and_dense_meshes_agree_through_the_pipeline(mesh):
    result = mesh(n.Menger(level=2), 64, method="sparse")
    assert result.report["method"] == "sparse" and result.check.manifold and result.check.genus == 81
    dense = mesh(n.Menger(level=2), 64, method="dense")
    assert dense.check.triangles == result.check.triangles
    assert dense.check.volume == pytest.approx(result.check.volume, rel=1e-6)


@pytest.mark.parametrize("node", [n.Sphere(radius=0.8), n.Torus(major_radius=0.7, minor_radius=0.25)],
                         ids=["sphere", "torus"])
def test_projection_lowers_the_error_of_smooth_surfaces(node, mesh):
    """Vertices land on the surface; what is left is the flat triangles between them.
    Measured: RMS distance -15%, volume error -20%; the maximum, inside faces, hardly moves."""
    plain = mesh(node, 48)
    projected = mesh(node, 48, project=True)
    h = plain.grid.h
    g_plain = geometry_metrics(node, plain.vertices, plain.faces, h, None)
    g_proj = geometry_metrics(node, projected.vertices, projected.faces, h, None)
    assert projected.report["max_vertex_error"] < 1e-3 < plain.report["max_vertex_error"]
    assert g_proj["mesh_to_sdf_rms"] < 0.92 * g_plain["mesh_to_sdf_rms"]
    assert abs(g_proj["volume_error"]) < 0.9 * abs(g_plain["volume_error"])
    assert g_proj["mesh_to_sdf_max"] <= g_plain["mesh_to_sdf_max"]
    assert projected.check.manifold and projected.report["flipped_by_projection"] == 0


def test_sparse_memory_refusal_happens_before_allocation(mesh):
    import tracemalloc

    tracemalloc.start()
    with pytest.raises(sdfmesh.UsageError, match="memory budget"):
        mesh(n.Menger(level=3), 8000, max_memory=2 ** 30)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50 * 2 ** 20


@pytest.mark.slow
def test_menger_at_1024_meshes_within_the_budget(mesh):
    result = mesh(n.Menger(level=3), 1024, use_manifold3d=False)
    assert result.check.manifold and result.check.genus == 1409
    assert result.report["peak_memory_bytes"] <= result.report["memory_estimate_bytes"]
