"""Streamed brick meshing against whole-grid meshing; the two meshers against each other."""

from pathlib import Path

import numpy as np
import pytest

import sdfmesh
from sdfmesh import bricks, meshers, stream
from sdfmesh import nodes as n
from sdfmesh.compare import geometry_metrics
from sdfmesh.grid import TIE_FRACTION, plan_grid
from sdfmesh.sampling import Evaluator

pytestmark = pytest.mark.device
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCENES = ["menger", "sierpinski", "rock", "part", "mandelbulb"]


def key_triangles(node, axis, faces, shape):
    """Triangles as triples of global grid-edge keys, rotated to start at the smallest
    (orientation kept): a mesh's identity independent of vertex numbering."""
    t = bricks.global_keys(node, axis, shape)[faces]
    r = np.argmin(t, axis=1)
    t = np.stack([t[np.arange(len(t)), (r + k) % 3] for k in range(3)], axis=1)
    return set(map(tuple, t))


def whole_grid(root, resolution, mesher):
    """The reference: the whole grid sampled at once and meshed in one call."""
    ev = Evaluator(root)
    grid = plan_grid(*root.bounds(), resolution)
    values = ev.grid(grid, tie=TIE_FRACTION * grid.h)
    local, faces = meshers.mesh_block(values, mesher)
    node, axis, on_edge = meshers.edge_of_vertex(local)
    if mesher != "flying-edges":
        node, axis, on_edge, local, faces = meshers.weld_by_edge(node, axis, on_edge, local, faces)
    assert mesher != "flying-edges" or on_edge.all()
    return ev, grid, values, node[on_edge], axis[on_edge], faces


def streamed(ev, grid, lipschitz, cells, mesher="flying-edges"):
    plan = bricks.BrickPlan(grid, cells=cells, lipschitz=lipschitz,
                            tie=TIE_FRACTION * grid.h)
    result = stream.mesh_bricks(plan, bricks.BrickMesher(ev, mesher=mesher))
    local = (result.verts.astype(np.float64) - grid.origin) / grid.h
    node, axis, _ = meshers.edge_of_vertex(local)  # float32 scene units: not exactly on
    return result, key_triangles(node, axis, result.faces, grid.shape)


@pytest.mark.parametrize("name", SCENES)
def test_streamed_bricks_equal_the_whole_grid_triangle_for_triangle(name):
    root = sdfmesh.load_scene(EXAMPLES / f"{name}.toml").root
    ev, grid, _, node, axis, faces = whole_grid(root, 72, "flying-edges")
    whole = key_triangles(node, axis, faces, grid.shape)
    result, pieces = streamed(ev, grid, root.lipschitz(), cells=16)
    assert pieces == whole
    assert result.bricks_meshed > 8  # the seams were really crossed
    assert len(result.verts) == len(np.unique(node.astype(np.int64) * 3 + axis[:, None], axis=0))


@pytest.mark.parametrize("name", SCENES)
def test_flying_edges_and_scikit_image_give_the_same_vertices_and_genus(name, mesh):
    """The same vertices (the crossed grid edges, computed here from the samples); both
    closed; the same genus and parts wherever the samples leave no face ambiguous.  On an
    ambiguous face (signs alternating around it) the two resolve the surface each its own
    way: scikit-image (Lewiner) tests the trilinear interpolant, Flying Edges follows its
    case table, so where Sierpinski pieces touch they may join in one and not the other."""
    root = sdfmesh.load_scene(EXAMPLES / f"{name}.toml").root
    _, grid, values, node_fe, axis_fe, _ = whole_grid(root, 64, "flying-edges")
    _, _, _, node_sk, axis_sk, _ = whole_grid(root, 64, "skimage")
    keys = lambda node, axis: set(bricks.global_keys(node, axis, grid.shape).tolist())  # noqa: E731
    assert keys(node_fe, axis_fe) == keys(node_sk, axis_sk) == crossed_edges(values)
    fe = mesh(root, 64, mesher="flying-edges", check="strict")
    sk = mesh(root, 64, mesher="skimage", check="own")
    assert fe.check.manifold and sk.check.manifold
    ambiguous = ambiguous_faces(values)
    # Each ambiguous face changes the surface within its two cells at most.
    assert abs(fe.check.volume - sk.check.volume) <= 1e-3 * sk.check.volume + 2 * ambiguous * (
        grid.h ** 3)
    if not ambiguous:
        assert (fe.check.genus, fe.check.components) == (sk.check.genus, sk.check.components)


def ambiguous_faces(values) -> int:
    """Cell faces whose corner signs alternate (+ - + -): marching cubes must choose."""
    inside = values < 0
    count = 0
    for axis in range(3):
        a, b = [(d for d in range(3) if d != axis)][0]
        v = np.moveaxis(inside, (a, b), (0, 1))
        c00, c11 = v[:-1, :-1], v[1:, 1:]
        c01, c10 = v[:-1, 1:], v[1:, :-1]
        count += int(np.sum((c00 == c11) & (c01 == c10) & (c00 != c01)))
    return count


def crossed_edges(values):
    """Keys of the grid edges whose two samples differ in sign: where vertices must be."""
    keys = set()
    shape = values.shape
    inside = values < 0
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        node = np.argwhere(inside[tuple(a)] != inside[tuple(b)])
        keys |= set(bricks.global_keys(node, np.full(len(node), axis), shape).tolist())
    return keys


def test_fuzzed_grids_mesh_closed_with_both_meshers():
    """Random fields, positive on the border, no exact zeros: every Flying Edges mesh is
    certified closed, its vertices are the crossed edges, and scikit-image agrees."""
    from sdfmesh import certify
    from sdfmesh.runtime import default_runtime
    from sdfmesh.validate import check_mesh

    rng = np.random.default_rng(11)
    certifier = certify.Certifier(default_runtime())
    skimage_open = agreed = 0
    for trial in range(160):
        size = rng.integers(4, 20, size=3)
        # Half the grids white noise (every ambiguity), half smooth (a few blobs).
        values = rng.uniform(-1, 1, size).astype(np.float32)
        if trial % 2:
            values = smooth_field(rng, size)
        values[values == 0] = 0.5
        for axis in range(3):
            np.moveaxis(values, axis, 0)[[0, -1]] = np.abs(np.moveaxis(values, axis, 0)[[0, -1]]) + 0.1
        if values.min() > 0:
            continue
        topo = {}
        for mesher in meshers.MESHERS:
            local, faces = meshers.mesh_block(values, mesher)
            node, axis, on_edge = meshers.edge_of_vertex(local)
            if mesher == "skimage":
                node, axis, on_edge, local, faces = meshers.weld_by_edge(node, axis, on_edge,
                                                                         local, faces)
            keys = set(bricks.global_keys(node[on_edge], axis[on_edge], values.shape).tolist())
            assert keys == crossed_edges(values), (trial, mesher)
            if mesher == "flying-edges":
                brick = certifier.brick(certify.pack_keys(node, axis), faces,
                                        np.array(values.shape) - 1)
                topo[mesher] = certify.combine([brick], [(np.zeros(0, np.int64),) * 2], len(node))
                general = check_mesh(local, faces, use_manifold3d=False)
                assert general.manifold and general.genus == topo[mesher].genus, trial
                assert general.components == topo[mesher].components, trial
            else:
                topo[mesher] = check_mesh(local, faces, use_manifold3d=False)
        assert topo["flying-edges"].closed_manifold, (trial, topo["flying-edges"].problems)
        skimage_open += not topo["skimage"].manifold
        if topo["skimage"].manifold and not ambiguous_faces(values):
            assert topo["skimage"].genus == topo["flying-edges"].genus
            assert topo["skimage"].components == topo["flying-edges"].components
            agreed += 1
    assert skimage_open <= 6  # its known ambiguity holes are rare
    assert agreed >= 10


def smooth_field(rng, size):
    """A sum of a few Gaussian blobs minus a level: smooth, so rarely ambiguous."""
    idx = np.stack(np.meshgrid(*(np.arange(s) for s in size), indexing="ij"), axis=-1)
    field = np.zeros(size)
    for _ in range(3):
        centre = rng.uniform(1, np.array(size) - 2)
        field += np.exp(-np.sum((idx - centre) ** 2, axis=-1) / rng.uniform(2, 8))
    return (0.5 - field + 1e-3 * rng.uniform(-1, 1, size)).astype(np.float32)


def test_pruning_skips_sub_bricks_far_from_the_surface():
    node = n.Sphere(radius=0.3)
    ev = Evaluator(node)
    grid = plan_grid(np.full(3, -1.0), np.full(3, 1.0), 96)  # a small sphere, big bounds
    pruned, pieces = streamed(ev, grid, 1.0, cells=32)
    pruned_evaluations = ev.evaluations
    values = ev.grid(grid, tie=TIE_FRACTION * grid.h)
    assert pruned_evaluations < 0.3 * grid.samples
    local, faces = meshers.mesh_block(values)
    assert pieces == key_triangles(*meshers.edge_of_vertex(local)[:2], faces, grid.shape)
    assert pruned.bricks_sampled < pruned.bricks


def test_pruning_with_an_understated_lipschitz_bound_loses_surface():
    """The equality above is not automatic: prune the rock (L = 10) as if L were 0.2 and
    surface is lost.  So the bound really is what keeps it whole."""
    rock = n.Displace(n.Sphere(radius=0.8), octaves=4, amplitude=0.2, frequency=3.0, warp=0.5, seed=2)
    ev, grid, _, node, axis, faces = whole_grid(rock, 64, "flying-edges")
    whole = key_triangles(node, axis, faces, grid.shape)
    _, understated = streamed(ev, grid, 0.2, cells=32)
    _, honest = streamed(ev, grid, rock.lipschitz(), cells=32)
    assert understated != whole and honest == whole


def test_sparse_and_dense_meshes_agree_through_the_pipeline(mesh):
    result = mesh(n.Menger(level=2), 64, method="sparse", brick=16)
    assert result.report["method"] == "sparse" and result.check.manifold and result.check.genus == 81
    dense = mesh(n.Menger(level=2), 64, method="dense", brick=16)
    assert dense.check.triangles == result.check.triangles
    assert dense.check.volume == pytest.approx(result.check.volume, rel=1e-6)
    small = sdfmesh.scene_from_table({"sdf": {"type": "sphere", "radius": 0.2},
                                      "mesh": {"bounds": [[-1, -1, -1], [1, 1, 1]]}})
    pruned, full = mesh(small, 96, brick=32), mesh(small, 96, brick=32, method="dense")
    assert pruned.check.triangles == full.check.triangles
    assert pruned.report["bricks"]["sampled"] < 0.5 * full.report["bricks"]["sampled"]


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


def test_memory_refusal_happens_before_allocation(mesh):
    import tracemalloc

    tracemalloc.start()
    with pytest.raises(sdfmesh.UsageError, match="memory budget"):
        mesh(n.Menger(level=3), 8000, max_memory=2 ** 30)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50 * 2 ** 20


def test_threads_and_meshers_are_checked(mesh):
    with pytest.raises(sdfmesh.UsageError, match="--mesher"):
        mesh(n.Sphere(radius=0.5), 32, mesher="magic")
    with pytest.raises(sdfmesh.UsageError, match="--threads"):
        mesh(n.Sphere(radius=0.5), 32, threads=0)
    one = mesh(n.Sphere(radius=0.5), 40, threads=1)
    two = mesh(n.Sphere(radius=0.5), 40, threads=2)
    assert one.check.triangles == two.check.triangles
    np.testing.assert_array_equal(one.faces, two.faces)


@pytest.mark.slow
def test_menger_at_1024_meshes_within_the_budget(mesh):
    result = mesh(n.Menger(level=3), 1024, check="own")
    assert result.check.manifold and result.check.genus == 1409
    assert result.report["peak_memory_bytes"] <= result.report["memory_estimate_bytes"]
