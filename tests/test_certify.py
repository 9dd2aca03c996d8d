"""The marching-cubes certificate: defects planted in real meshes, seams, parts, genus."""

import numpy as np
import pytest

import sdfmesh
from sdfmesh import bricks, certify, meshers, stream
from sdfmesh import nodes as n
from sdfmesh.grid import TIE_FRACTION, plan_grid
from sdfmesh.sampling import Evaluator
from sdfmesh.validate import _Manifold3dJob, check_certified, check_mesh

pytestmark = pytest.mark.device


@pytest.fixture(scope="module")
def certifier():
    from sdfmesh.runtime import default_runtime

    return certify.Certifier(default_runtime())


@pytest.fixture(scope="module")
def torus_block():
    """One brick's Flying Edges mesh of a torus (genus 1), in index units."""
    node = n.Torus(major_radius=0.6, minor_radius=0.25)
    ev = Evaluator(node)
    grid = plan_grid(*node.bounds(), 28)
    values = ev.grid(grid, tie=TIE_FRACTION * grid.h)
    local, faces = meshers.mesh_block(values)
    node_, axis, on_edge = meshers.edge_of_vertex(local)
    assert on_edge.all()
    return local, faces, node_, axis, np.array(values.shape) - 1


def certified(certifier, local, faces, node, axis, cells, judge=False):
    brick = certifier.brick(certify.pack_keys(node, axis), faces, cells)
    topology = certify.combine([brick], [(np.zeros(0, np.int64),) * 2], len(local))
    geometry = certifier.geometry(local, faces, local.mean(axis=0))
    job = _Manifold3dJob(local, faces, how="merge") if judge else None
    return check_certified(topology, geometry, job)


def test_a_good_mesh_passes_and_agrees_with_the_general_check(certifier, torus_block):
    local, faces, node, axis, cells = torus_block
    c = certified(certifier, local, faces, node, axis, cells, judge=True)
    general = check_mesh(local, faces)
    assert c.manifold and general.manifold
    assert (c.genus, c.components, c.euler_characteristic) == (1, 1, 0)
    assert (general.genus, general.components) == (1, 1)
    assert c.volume == pytest.approx(general.volume, rel=1e-9)
    assert c.area == pytest.approx(general.area, rel=1e-9)
    assert c.checks == ["marching-cubes certificate", "manifold3d MeshGL.merge()"]


def plant(name, local, faces, node, axis):
    """One defect in a copy of a closed marching-cubes mesh."""
    local, faces, node, axis = local.copy(), faces.copy(), node.copy(), axis.copy()
    t = len(faces) // 2
    if name == "hole":
        faces = np.delete(faces, t, axis=0)
    elif name == "flipped":
        faces[t] = faces[t, ::-1]
    elif name == "duplicated face":
        faces = np.vstack([faces, faces[t:t + 1]])
    elif name == "non-manifold edge":  # a third triangle on each edge of one triangle
        faces = np.vstack([faces, faces[t:t + 1, ::-1]])
    elif name == "zero-area":
        a, b, _ = faces[t]
        local[a] = local[b]  # keeps every key: only the geometry collapses
    elif name == "pinch":
        local, faces, node, axis = _second_fan(local, faces, node, axis, faces[t, 0])
    return local, faces, node, axis


def _second_fan(local, faces, node, axis, a):
    """A closed tetrahedron in one of a's cells, sharing only vertex a: a second fan at a."""
    A = int(axis[a])
    q, r = (A + 1) % 3, (A + 2) % 3
    cell = node[a].copy()  # the cell with a's edge at its low q and r sides
    picks = []  # three edges of that cell that share no face with a's
    for other, offset in ((A, {q: 1, r: 1}), (q, {r: 1}), (r, {q: 1})):
        e = cell.copy()
        for d, v in offset.items():
            e[d] += v
        if other != A:  # the y- and z-like edges at the far end of a's edge
            e[A] += 1 if other == q else 0
        picks.append((e, other))
    base = len(local)
    for e, other in picks:
        node = np.vstack([node, e])
        axis = np.append(axis, other)
        p = e.astype(np.float32).copy()
        p[other] += 0.5
        local = np.vstack([local, p])
    x, y, z = base, base + 1, base + 2
    tetra = np.array([[a, x, y], [a, y, z], [a, z, x], [x, z, y]], dtype=np.int32)
    return local, np.vstack([faces, tetra]).astype(np.int32), node, axis.astype(np.int8)


@pytest.mark.parametrize("defect,problem", [
    ("hole", "boundary edges"),
    ("flipped", "disagree on orientation"),
    ("duplicated face", "more than two triangles"),
    ("non-manifold edge", "more than two triangles"),
    ("zero-area", "zero-area triangles"),
    ("pinch", "pinch vertices"),
])
def test_every_planted_defect_is_caught(certifier, torus_block, defect, problem):
    local, faces, node, axis = plant(defect, *torus_block[:4])
    c = certified(certifier, local, faces, node, axis, torus_block[4])
    assert not c.manifold
    assert any(problem in p for p in c.problems), c.problems
    assert not check_mesh(local, faces, use_manifold3d=False).manifold  # the general check too


def test_manifold3d_finds_the_hole(certifier, torus_block):
    local, faces, node, axis = plant("hole", *torus_block[:4])
    c = certified(certifier, local, faces, node, axis, torus_block[4], judge=True)
    assert c.manifold3d_status == "OpenEdges"
    assert any("manifold3d" in p for p in c.problems)


def test_a_triangle_outside_its_cell_is_not_a_marching_cubes_mesh(certifier, torus_block):
    local, faces, node, axis, cells = torus_block
    faces = faces.copy()
    far = int(np.argmax(np.linalg.norm(local - local[faces[0, 0]], axis=1)))
    faces[0, 0] = far
    c = certified(certifier, local, faces, node, axis, cells)
    assert any("not a marching-cubes mesh" in p for p in c.problems)


def streamed_torus(cells, drop=None):
    node = n.Torus(major_radius=0.6, minor_radius=0.25)
    ev = Evaluator(node)
    grid = plan_grid(*node.bounds(), 40)
    plan = bricks.BrickPlan(grid, cells=cells, lipschitz=1.0, tie=TIE_FRACTION * grid.h)
    worker = bricks.BrickMesher(ev)
    if drop is not None:  # lose one triangle of one brick, on its seam
        real = meshers.mesh_block

        def lossy(values, mesher="flying-edges"):
            verts, faces = real(values, mesher)
            seam = np.any(verts[faces].reshape(len(faces), -1) == 0, axis=1)
            return verts, np.delete(faces, np.flatnonzero(seam)[:1], axis=0)
        meshers.mesh_block, saved = lossy, real
        try:
            return stream.mesh_bricks(plan, worker)
        finally:
            meshers.mesh_block = saved
    return stream.mesh_bricks(plan, worker)


def test_seams_between_bricks_are_matched_and_parts_joined():
    whole, split = streamed_torus(64), streamed_torus(8)
    assert split.bricks_meshed > 20
    assert split.topology.seam_half_edges > 0 and whole.topology.seam_half_edges == 0
    for result in (whole, split):
        assert result.topology.closed_manifold
        assert (result.topology.genus, result.topology.components) == (1, 1)
    assert len(split.faces) == len(whole.faces) and len(split.verts) == len(whole.verts)


def test_a_hole_on_a_seam_is_found_across_bricks():
    lossy = streamed_torus(8, drop=True)
    assert lossy.topology.errors["boundary_edges"] > 0
    assert not lossy.topology.closed_manifold


@pytest.mark.parametrize("scene,genus,parts", [
    (n.Union(n.Sphere(radius=0.3).translate((-0.5, 0, 0)), n.Sphere(radius=0.3).translate((0.5, 0, 0))),
     0, 2),
    (n.Menger(level=2), 81, 1),
])
def test_parts_and_genus_through_the_pipeline_agree_with_the_general_check(scene, genus, parts, mesh):
    result = mesh(scene, 64, check="strict", brick=16)
    c = result.check
    assert c.manifold and (c.genus, c.components) == (genus, parts)
    assert "edge counts (sort-based)" in c.checks and "manifold3d Manifold()" in c.checks
    assert result.report["bricks"]["meshed"] > 8


def test_the_report_names_the_checks_that_ran(mesh):
    node = n.Sphere(radius=0.5)
    assert mesh(node, 32, check="own").check.checks == ["marching-cubes certificate"]
    assert mesh(node, 32).report["checks"] == ["marching-cubes certificate",
                                               "manifold3d MeshGL.merge()"]
    with pytest.raises(sdfmesh.UsageError, match="--check"):
        mesh(node, 32, check="maybe")
