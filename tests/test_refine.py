"""--refine: the sharp mesh split where it stands off the surface, held to exact truth.

The groove's distance is the torus's own closed form, not the SDF under test;
crossings are counted by truth.crossing_pairs, independently of the guard that
refine.py runs; the split patterns are checked on planted meshes.
"""

import numpy as np
import pytest

from sdfmesh import nodes as n
from sdfmesh import refine as refine_module
from sdfmesh.geometry import exact_distance_to_mesh, face_cross, sample_faces
from sdfmesh.pipeline import mesh_scene, plan
from sdfmesh.sampling import Evaluator
from sdfmesh.validate import check_mesh, volume_and_area

from truth import crossing_pairs

RESOLUTION = 32
MAJOR = 0.6


def _octahedron():
    verts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                      [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return verts, faces


@pytest.mark.parametrize("seed", range(12))
def test_every_split_pattern_keeps_the_mesh_closed_and_in_its_planes(seed):
    """Any set of split edges (linear midpoints): still closed and manifold, genus 0,
    the same volume, and every new face lies in the plane of the face it came from."""
    verts, faces = _octahedron()
    rng = np.random.default_rng(seed)
    keys = refine_module._edge_keys(faces, len(verts))
    edges, edge_of = np.unique(keys, return_inverse=True)
    edge_of = edge_of.reshape(-1, 3)
    split = rng.random(len(edges)) < (seed + 1) / 13
    new_id = np.where(split, len(verts) + np.cumsum(split) - 1, -1)
    a, b = edges // len(verts), edges % len(verts)
    grown = np.vstack([verts, 0.5 * (verts[a] + verts[b])[split]])
    out, parent = refine_module._split_faces(faces, new_id[edge_of], grown)
    assert len(out) == len(faces) + split[edge_of].sum()
    check = check_mesh(grown.astype(np.float32), out.astype(np.int32), use_manifold3d=False)
    assert check.watertight and check.manifold and check.genus == 0 and check.misoriented_edges == 0
    assert volume_and_area(grown, out)[0] == pytest.approx(volume_and_area(verts, faces)[0])
    normal = refine_module._unit(face_cross(grown, out))
    origin = refine_module._unit(face_cross(verts, faces))[parent]
    np.testing.assert_allclose(np.einsum("ij,ij->i", normal, origin), 1.0, atol=1e-12)


def test_a_move_that_would_turn_a_face_over_is_shortened_or_taken_back():
    """A planted fold: the centre of a flat fan pushed past its rim.  Every face must stay
    within the turn limit of its plane; the centre makes part of its move or none."""
    angles = np.linspace(0, 2 * np.pi, 7)[:-1]
    rim = np.stack([np.cos(angles), np.sin(angles), np.zeros(6)], axis=1)
    start = np.vstack([[0.0, 0.0, 0.0], rim])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    target = start.copy()
    target[0] = [1.6, 0.0, 0.3]  # beyond the rim vertex at (1, 0, 0)
    origin = refine_module._unit(face_cross(start, faces))
    nothing_near = np.zeros((0, 3), np.int64)
    verts, turned, crossed = refine_module._settle(start, target, faces, origin, nothing_near,
                                                   np.array([0]))
    normal = refine_module._unit(face_cross(verts, faces))
    assert np.einsum("ij,ij->i", normal, origin).min() >= refine_module.MIN_TURN_COSINE
    moved = np.linalg.norm(verts[0] - start[0])
    assert moved < np.linalg.norm(target[0] - start[0])
    assert (turned, crossed) == ((1, 0) if moved == 0 else (0, 0))


def test_settled_moves_leave_no_face_turned_and_none_crossing():
    """Random pulls on the vertices of a flat grid, some far out of its plane: whatever
    part of its move each vertex keeps, no face ends past the turn limit and no two
    faces pass through each other.  (Without checking the last step back, where a
    vertex's return turns its other faces, 3 of these 400 failed.)"""
    rng = np.random.default_rng(1)
    side = 5
    x, y = np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float), indexing="ij")
    start = np.stack([x.ravel(), y.ravel(), np.zeros(side * side)], axis=1)
    index = np.arange(side * side).reshape(side, side)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.vstack([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    origin = refine_module._unit(face_cross(start, faces))
    nothing_near = np.zeros((0, 3), np.int64)
    for _ in range(400):
        target = start + rng.normal(scale=1.0, size=start.shape)
        moving = np.flatnonzero(rng.random(len(start)) < 0.5)
        verts, _, _ = refine_module._settle(start, target, faces, origin, nothing_near, moving)
        normal = refine_module._unit(face_cross(verts, faces))
        assert np.einsum("ij,ij->i", normal, origin).min() >= refine_module.MIN_TURN_COSINE
        assert len(refine_module.crossing_faces(verts, faces, np.arange(len(faces)))) == 0
        assert crossing_pairs(verts, faces, 1.0) == []


def test_faces_that_pass_through_each_other_are_found():
    """Two planted triangles, one edge of the first through the second's inside; then
    the same pair moved apart, and a pair that only shares a vertex."""
    verts = np.array([[0, 0, -1], [0, 0, 1], [1, 1, 1],             # crosses z = 0 at the origin
                      [-1, -1, 0], [2, -1, 0], [-1, 2, 0],          # in z = 0, round the origin
                      [5, 5, 5], [6, 5, 5], [5, 6, 5]], float)      # far away
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    found = refine_module.crossing_faces(verts, faces, np.array([0]))
    assert sorted(found.tolist()) == [0, 1]
    apart = verts.copy()
    apart[:3, 2] += 3.0
    assert len(refine_module.crossing_faces(apart, faces, np.array([0, 1, 2]))) == 0
    touching = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [-1, 0, 0.5], [0, -1, 0.5]],
                        float)
    assert len(refine_module.crossing_faces(touching, np.array([[0, 1, 2], [3, 4, 5]]),
                                            np.array([0, 1]))) == 0


def _edge_ending_on_a_face(seed):
    """Triangle 0, and triangle 1 whose edge (3, 4) starts at triangle 0's centroid (on
    its plane, as near as float64 gets) and leaves along its normal."""
    rng = np.random.default_rng(seed)
    face = rng.random((3, 3)) + [0.3, 0.7, 0.1]
    normal = refine_module._unit(face_cross(face, np.array([[0, 1, 2]])))[0]
    start = face.mean(axis=0)
    end = start + 0.5 * normal
    verts = np.vstack([face, start, end, end + [0.3, 0.0, 0.1]])
    return verts, np.array([[0, 1, 2], [3, 4, 5]])


def test_faces_that_touch_or_cross_once_written_in_float32_are_found():
    """An edge that ends on another face's inside only touches it in float64; rounded
    to float32, as the mesh is written, it passes through for about half of such
    pairs.  Those are found with no clearance asked (the float32 pass), and every one
    of them with a clearance (the touching test)."""
    crosses_in_float32 = []
    for seed in range(40):
        verts, faces = _edge_ending_on_a_face(seed)
        rounded = verts.astype(np.float32).astype(np.float64)
        corners = [rounded[[k]] for k in range(3)]
        normal = face_cross(rounded, faces[:1])
        if refine_module._edge_through(rounded[[3]], rounded[[4]], *corners, normal, 2.0)[0]:
            crosses_in_float32.append(seed)
            assert len(refine_module.crossing_faces(verts, faces, np.array([0]))) == 2
        assert len(refine_module.crossing_faces(verts, faces, np.array([0]), 1e-6)) == 2
    assert 5 < len(crosses_in_float32) < 35  # the premise: rounding decides, either way


def test_a_move_that_would_leave_a_face_of_no_area_is_refused():
    """The centre of a fan pulled exactly onto the chord of two rim vertices: its face
    there would have no area (a zero-area triangle in the written mesh), though it
    neither turns nor crosses; the move is taken back or shortened."""
    rim = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    start = np.vstack([[0.0, 0.0, 0.0], rim])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % 4] for i in range(4)])
    target = start.copy()
    target[0] = [0.5, 0.5, 0.0]  # on the chord from (1, 0, 0) to (0, 1, 0)
    origin = refine_module._unit(face_cross(start, faces))
    verts, turned, _ = refine_module._settle(start, target, faces, origin,
                                             np.zeros((0, 3), np.int64), np.array([0]))
    areas = np.linalg.norm(face_cross(verts.astype(np.float32), faces), axis=1)
    assert areas.min() > 0
    assert np.linalg.norm(verts[0] - target[0]) > 0.1
    assert turned == (1 if np.all(verts[0] == start[0]) else 0)


def test_two_faces_folded_onto_each_other_are_refused():
    """Two faces on a ridge, their far corners 100 degrees apart round it, pulled toward
    each other: each turns only 48 degrees from its plane (within the turn limit), but
    they would meet at 4 degrees, folded onto each other.  The moves stop short (without
    the fold check they are made in full)."""
    def around(degrees):
        return [np.cos(np.radians(degrees)), np.sin(np.radians(degrees)), 0.5]

    start = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], around(0.0), around(100.0)])
    faces = np.array([[0, 1, 2], [1, 0, 3]])
    target = start.copy()
    target[2], target[3] = around(48.0), around(52.0)
    origin = refine_module._unit(face_cross(start, faces))
    verts, _, _ = refine_module._settle(start, target, faces, origin,
                                        np.zeros((0, 3), np.int64), np.array([2, 3]))
    normal = refine_module._unit(face_cross(verts, faces))
    assert normal[0] @ normal[1] >= refine_module.FOLD_COSINE
    assert np.einsum("ij,ij->i", normal, origin).min() >= refine_module.MIN_TURN_COSINE
    assert np.linalg.norm(verts[[2, 3]] - target[[2, 3]], axis=1).max() > 0.01


WEDGE = np.radians(30.0)  # the wedge's angle at its tip
TIP = 0.3                 # the tip's line: x = TIP, y = -0.5, along z
WEDGE_VOXEL = 0.05


def _wedge():
    """A block cut by a plane that meets its bottom face at 30 degrees along x = TIP."""
    normal = (np.sin(WEDGE), np.cos(WEDGE), 0.0)
    offset = np.sin(WEDGE) * TIP - 0.5 * np.cos(WEDGE)
    return n.Intersection(n.Box(size=(2.0, 1.0, 1.0)), n.Plane(normal=normal, offset=offset))


def _chamfered_wedge(on_bottom, on_top, rows=20):
    """The wedge's prism with its tip cut off, on_bottom back along the bottom face and
    on_top back up the sloped one (every vertex on the surface): a closed mesh."""
    up_slope = np.array([-np.cos(WEDGE), np.sin(WEDGE)])
    tip = np.array([TIP, -0.5])
    section = np.array([[-1.0, -0.5], tip - [on_bottom, 0.0], tip + on_top * up_slope,
                        tip + (TIP + 1.0) / np.cos(WEDGE) * up_slope])
    k = len(section)
    verts = [[x, y, z] for z in np.linspace(-0.5, 0.5, rows + 1) for x, y in section]
    verts += [[*section.mean(axis=0), -0.5], [*section.mean(axis=0), 0.5]]
    faces = []
    for r in range(rows):
        for i in range(k):
            a, b = r * k + i, r * k + (i + 1) % k
            faces += [[a, b, b + k], [a, b + k, a + k]]
    for i in range(k):
        faces += [[len(verts) - 2, (i + 1) % k, i], [len(verts) - 1, rows * k + i, rows * k + (i + 1) % k]]
    return np.array(verts), np.array(faces)


@pytest.mark.parametrize("on_bottom, on_top", [(0.2, 1.0), (1.0, 0.2)])
def test_a_wedge_tip_cut_off_comes_back_on_its_crease(monkeypatch, on_bottom, on_top):
    """A planted chamfer across a 30-degree wedge's tip, as the grid leaves where the
    wedge is thinner than a voxel.  Refining puts vertices back on the tip's line (its
    distance from the exact line, not from the SDF); without crease points the chords'
    midpoints go onto one face each and the tip stays cut off."""
    node = _wedge()
    sdf = Evaluator(node, precision="double").points
    verts, faces = _chamfered_wedge(on_bottom * WEDGE_VOXEL, on_top * WEDGE_VOXEL)
    assert np.abs(sdf(verts)).max() < 1e-12  # every planted corner on the surface
    line = np.stack([np.full(200, TIP), np.full(200, -0.5), np.linspace(-0.45, 0.45, 200)], 1)

    def tip_error(mesh):
        return exact_distance_to_mesh(line, mesh.vertices, mesh.faces).max() / WEDGE_VOXEL

    refine = refine_module.refine
    refined = refine(verts, faces, sdf, node.lipschitz(), WEDGE_VOXEL, 0.02 * WEDGE_VOXEL)
    assert refined.info["crease_targets"] > 0
    assert tip_error(refined) < 0.01
    check = check_mesh(refined.vertices.astype(np.float32), refined.faces, use_manifold3d=False)
    assert check.watertight and check.manifold and check.genus == 0 and not check.problems
    assert crossing_pairs(refined.vertices, refined.faces, WEDGE_VOXEL) == []
    monkeypatch.setattr(refine_module, "CREASE_COSINE", -2.0)  # no two normals so far apart
    assert tip_error(refine(verts, faces, sdf, node.lipschitz(), WEDGE_VOXEL,
                            0.02 * WEDGE_VOXEL)) > 0.15


def _grooved_block():
    """A block with a ring groove of 1.5 voxels' radius across its top: chords between
    one vertex per cell stand well off so tight a tube."""
    block = n.Box(size=(2.0, 1.0, 2.0))
    minor = 1.5 * plan(block, RESOLUTION).h
    groove = n.Translate(n.Torus(major_radius=MAJOR, minor_radius=minor), offset=(0.0, 0.5, 0.0))
    return n.Difference(block, groove), minor


def _groove_floor_error(result, minor):
    """Distance (voxels) to the torus, from its closed form, at the mesh's vertices and
    face samples on the groove's floor (below half its depth: its rims are creases)."""
    h = result.report["voxel_size"]
    v = result.vertices.astype(np.float64)
    q = np.vstack([v, sample_faces(v, result.faces, 50_000, seed=2)]) - [0.0, 0.5, 0.0]
    d = np.hypot(np.hypot(q[:, 0], q[:, 2]) - MAJOR, q[:, 1]) - minor
    floor = (q[:, 1] < -0.5 * minor) & (np.abs(d) < 0.75 * h)
    return np.abs(d[floor]) / h


@pytest.mark.device
def test_a_tight_groove_comes_within_a_twentieth_of_a_voxel():
    node, minor = _grooved_block()
    sharp = mesh_scene(node, resolution=RESOLUTION, sharp=True)
    refined = mesh_scene(node, resolution=RESOLUTION, sharp=True, refine=True)
    before, after = _groove_floor_error(sharp, minor), _groove_floor_error(refined, minor)
    assert before.max() > 0.1  # the premise: one vertex per cell cannot follow the groove
    assert after.max() < 0.05
    assert refined.report["refined"]["edges_split"] > 0
    assert refined.check.watertight and refined.check.manifold
    assert (refined.check.genus, refined.check.components) == (sharp.check.genus,
                                                               sharp.check.components)
    assert crossing_pairs(refined.vertices, refined.faces, refined.report["voxel_size"]) == []


@pytest.mark.device
def test_flat_faces_and_their_edges_are_left_as_they_are():
    """The sponge's faces and the creases that --sharp gives back are exact: nothing
    stands off, so the mesh comes back unchanged, still with its certificate."""
    sharp = mesh_scene(n.Menger(level=2), resolution=40, sharp=True)
    refined = mesh_scene(n.Menger(level=2), resolution=40, sharp=True, refine=True)
    assert refined.report["refined"]["faces_off"] == 0
    np.testing.assert_array_equal(refined.faces, sharp.faces)
    np.testing.assert_array_equal(refined.vertices, sharp.vertices)
    assert "marching-cubes certificate" in refined.check.checks


@pytest.mark.parametrize("options, message", [
    ({}, "needs --sharp"),
    ({"sharp": True, "tolerance": "0.25vox"}, "choose one"),
    ({"sharp": True, "project": True}, "choose one"),
])
def test_refine_without_what_it_needs_is_refused(options, message):
    from sdfmesh.errors import UsageError

    with pytest.raises(UsageError, match=message):
        mesh_scene(n.Sphere(radius=0.5), resolution=16, refine=True, **options)


def test_a_projection_that_goes_nowhere_leaves_the_vertex_where_it_was():
    """Where the SDF gives NaN, or a step that brings a point no nearer, the point stays:
    no vertex of the refined mesh is ever NaN or farther from the surface than it was."""
    def sdf(p):
        out = np.linalg.norm(p, axis=1) - 1.0  # a unit sphere, NaN beyond x = 1.2
        out[p[:, 0] > 1.2] = np.nan
        return out

    surface = refine_module._Surface(sdf, 1.0, 0.05)
    step = refine_module._Round.__new__(refine_module._Round)
    step.surface = surface
    p = np.array([[1.02, 0.0, 0.0], [1.21, 0.0, 0.0], [0.0, 0.0, 0.0]])
    q = step._onto_surface(p.copy())
    assert np.isfinite(q).all()
    assert np.linalg.norm(q[0]) == pytest.approx(1.0, abs=1e-9)  # projected
    np.testing.assert_array_equal(q[1:], p[1:])  # NaN there; no gradient at the centre


@pytest.mark.device
def test_after_specks_are_removed_refinement_still_keeps_the_parts():
    """A speck beside the grooved block, dropped by --remove-specks before refining: the
    parts that refinement must keep are counted on the mesh it was given (one), and the
    checks find them kept."""
    node, _ = _grooved_block()
    speck = n.Translate(n.Sphere(radius=0.8 * plan(node, RESOLUTION).h), offset=(0.0, 0.0, 1.15))
    result = mesh_scene(n.Union(node, speck), resolution=RESOLUTION, sharp=True, refine=True,
                        remove_specks=True)
    refined = result.report["refined"]
    assert result.report["specks_removed"] == 1 and refined["rounds"] > 0
    assert (refined["genus_before"], refined["components_before"]) == (0, 1)
    assert (result.check.genus, result.check.components) == (0, 1)
    assert not result.check.problems
