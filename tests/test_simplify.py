"""The simplifier keeps topology and its distance bound, measured from outside it.

Topology is counted by sdfmesh.validate.check_mesh (and manifold3d), not by the
simplifier's bookkeeping; distances are exact point-to-triangle distances from
dense surface samples (tests/truth.py); flat inputs are exact voxel surfaces.
"""

import numpy as np
import pytest

import sdfmesh.simplify as simplify_module
from sdfmesh.simplify import simplify
from sdfmesh.validate import check_mesh
from truth import menger_occupancy, point_triangle_distance


# -- inputs -------------------------------------------------------------------

def voxel_surface(occupied, spacing=1.0):
    """The boundary of a voxel set: two triangles per exposed voxel face, welded."""
    occ = np.pad(np.asarray(occupied, bool), 1)
    shape = np.array(occ.shape) + 1
    quads = []
    for axis in range(3):
        below = np.take(occ, range(occ.shape[axis] - 1), axis=axis)
        above = np.take(occ, range(1, occ.shape[axis]), axis=axis)
        u, w = (axis + 1) % 3, (axis + 2) % 3
        for outward, where in ((True, below & ~above), (False, above & ~below)):
            cell = np.argwhere(where)
            cell[:, axis] += 1
            corners = []
            for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):  # counter-clockwise about +axis
                c = cell.copy()
                c[:, u] += du
                c[:, w] += dw
                corners.append(np.ravel_multi_index(c.T, shape))
            quad = np.stack(corners, 1)
            quads.append(quad if outward else quad[:, ::-1])
    quad = np.concatenate(quads)
    tris = np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])
    used, inverse = np.unique(tris, return_inverse=True)
    verts = (np.stack(np.unravel_index(used, shape), 1) - 1.0) * spacing
    return verts, inverse.reshape(-1, 3)


def rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.fixture(scope="module")
def curved_meshes():
    """A sphere, a torus (genus 1) and the fBM rock, meshed by the pipeline."""
    from sdfmesh import nodes
    from sdfmesh.pipeline import mesh_scene
    from sdfmesh.scene import load_scene

    shapes = {"sphere": (nodes.Sphere(radius=1.0), 28),
              "torus": (nodes.Torus(major_radius=0.8, minor_radius=0.3), 32),
              "rock": (load_scene("examples/rock.toml"), 28)}
    out = {}
    for name, (shape, resolution) in shapes.items():
        r = mesh_scene(shape, resolution=resolution)
        out[name] = (np.asarray(r.vertices, np.float64), np.asarray(r.faces))
    return out


# -- independent measures ----------------------------------------------------

def surface_samples(verts, faces, per_face=3, seed=0):
    """Vertices, edge midpoints and random points of every face."""
    rng = np.random.default_rng(seed)
    a, b, c = (verts[faces[:, k]] for k in range(3))
    r = rng.random((len(faces), per_face, 2))
    flip = r.sum(axis=2) > 1
    r[flip] = 1 - r[flip]
    inside = a[:, None] + r[..., :1] * (b - a)[:, None] + r[..., 1:] * (c - a)[:, None]
    return np.concatenate([verts, (a + b) / 2, (b + c) / 2, (c + a) / 2, inside.reshape(-1, 3)])


def distance_to_mesh(points, verts, faces):
    """Exact distance from each point to the nearest triangle.

    Only triangles that could hold the nearest point are measured: those whose
    centroid lies within (distance to the nearest vertex + the largest
    triangle's radius) of the point.
    """
    from scipy.spatial import cKDTree

    corners = verts[faces]
    centroid = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centroid[:, None], axis=2).max()
    upper, _ = cKDTree(verts).query(points)
    candidates = cKDTree(centroid).query_ball_point(points, upper + radius + 1e-12)
    point = np.repeat(np.arange(len(points)), [len(c) for c in candidates])
    tri = np.concatenate([np.asarray(c, np.int64) for c in candidates])
    order = np.argsort(tri, kind="stable")
    point, tri = point[order], tri[order]
    best = np.full(len(points), np.inf)
    cuts = np.flatnonzero(np.diff(tri)) + 1
    for p, t in zip(np.split(point, cuts), np.split(tri, cuts)):
        a, b, c = corners[t[0]]
        np.minimum.at(best, p, point_triangle_distance(points[p], a, b, c))
    return best


def hausdorff(v1, f1, v2, f2):
    return max(distance_to_mesh(surface_samples(v1, f1), v2, f2).max(),
               distance_to_mesh(surface_samples(v2, f2), v1, f1).max())


def assert_same_topology(before, after):
    b, a = check_mesh(*before), check_mesh(*after)
    assert a.manifold and a.watertight and not a.degenerate_triangles, a.problems
    assert (a.genus, a.components) == (b.genus, b.components)
    return b, a


# -- flat faces -----------------------------------------------------------------

def test_a_voxel_box_becomes_twelve_triangles():
    verts, faces = voxel_surface(np.ones((5, 4, 3), bool))
    out = simplify(verts, faces, 1e-3)
    before, after = assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(out.faces) == 12
    assert after.volume == pytest.approx(60.0, abs=1e-9)


def test_a_rotated_box_flat_to_rounding_becomes_twelve_triangles():
    """Faces not aligned with the axes, flat only to float32 rounding."""
    verts, faces = voxel_surface(np.ones((6, 3, 4), bool), spacing=0.1)
    verts = (verts @ rotation(1).T + 0.3).astype(np.float32)
    out = simplify(verts, faces, 1e-4)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(out.faces) == 12


def test_a_zero_tolerance_merges_only_what_is_flat_to_the_bit():
    """Tolerance 0 (or a tiny one): a rotated box, flat only to rounding, is too curved
    for any cap; nothing is split or merged, and nothing fails."""
    verts, faces = voxel_surface(np.ones((6, 3, 4), bool), spacing=0.1)
    verts = (verts @ rotation(1).T + 0.3).astype(np.float32)
    for tolerance in (0.0, 1e-300):
        out = simplify(verts, faces, tolerance)
        assert_same_topology((verts, faces), (out.vertices, out.faces))
        assert out.info["error_bound"] <= tolerance
        assert len(out.faces) <= len(faces)


def test_the_level_2_sponge_keeps_genus_81_and_collapses_its_faces():
    verts, faces = voxel_surface(menger_occupancy(2))
    out = simplify(verts, faces, 1e-3)
    before, after = assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert before.genus == 81
    # Each face of the sponge is one polygon with holes: 1296 triangles in all,
    # against 2112 for the voxel faces.
    assert len(out.faces) == 1296
    assert after.volume == pytest.approx(before.volume, abs=1e-9)
    # No vertex moved: each output vertex is its source vertex.
    assert np.array_equal(out.vertices, verts[out.source_vertex])


def test_separate_parts_stay_separate():
    occ = np.zeros((9, 4, 4), bool)
    occ[:4], occ[5:] = True, True
    verts, faces = voxel_surface(occ)
    out = simplify(verts, faces, 1e-3)
    before, after = assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert after.components == 2 and len(out.faces) == 24


def test_a_shallow_pyramid_taller_than_the_tolerance_is_not_flattened():
    """The apex of a 4 x 4 box face raised by 3 tolerances must stay (a fold is not flat)."""
    verts, faces = voxel_surface(np.ones((4, 4, 4), bool))
    top = np.flatnonzero(np.all(verts == [2, 2, 4], axis=1))
    verts[top, 2] += 3e-3
    out = simplify(verts, faces, 1e-3)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert top[0] in out.source_vertex
    assert hausdorff(verts, faces, out.vertices.astype(float), out.faces) <= 1e-3


def test_a_face_whose_holes_touch_at_a_vertex_still_merges_around_it():
    """The top face's outline touches itself where a pit and a bump meet corner to corner.

    Such a region is not a disk with holes; only its faces at that vertex must
    stay as they are (the whole region used to), and the vertex must stay.
    """
    occ = np.zeros((4, 4, 3), bool)
    occ[:, :, :2] = True
    occ[2, 2, 1] = False  # a pit
    occ[1, 1, 2] = True  # a bump, touching the pit's corner at (2, 2, 2)
    verts, faces = voxel_surface(occ)
    out = simplify(verts, faces, 1e-3)
    assert_same_topology((verts, faces), (verts[out.source_vertex], out.faces))
    pinch = np.flatnonzero(np.all(verts == [2, 2, 2], axis=1))[0]
    assert pinch in out.source_vertex
    on_top = np.all(out.vertices[out.faces][:, :, 2] == 2, axis=1)
    before = np.all(verts[faces][:, :, 2] == 2, axis=1)
    assert before.sum() == 28 and on_top.sum() <= 12
    assert hausdorff(verts, faces, out.vertices.astype(float), out.faces) <= 1e-9


def test_faces_without_error_to_spare_leave_their_region_not_all_of_it():
    """A corner of the top face has used up its error; a bump elsewhere needs some.

    The region cannot hold both, so the corner's faces stay as they are and
    the rest of the face (bump included) still merges within the tolerance.
    """
    verts, faces = voxel_surface(np.ones((6, 6, 1), bool))
    bump = np.flatnonzero(np.all(verts == [3, 3, 1], axis=1))
    verts[bump, 2] += 0.03
    centre = verts[faces].mean(axis=1)
    top = centre[:, 2] > 0.99
    corner = top & (centre[:, 0] < 1) & (centre[:, 1] < 1)
    face_error = np.where(corner, 0.09, 0.0)
    out = simplify(verts, faces, 0.1, face_error=face_error)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert out.info["error_bound"] <= 0.1
    out_top = out.vertices[out.faces][:, :, 2].min(axis=1) >= 1
    assert top.sum() == 72 and out_top.sum() <= 8
    # the corner's two triangles are still there, vertex for vertex
    kept = {tuple(sorted(t)) for t in out.source_vertex[out.faces].tolist()}
    assert {tuple(sorted(t)) for t in faces[corner].tolist()} <= kept
    assert hausdorff(verts, faces, out.vertices.astype(float), out.faces) <= 0.1


def test_the_rounded_plane_keys_change_nothing(monkeypatch):
    """Joining faces by rounded plane keys gives what the face-by-face test gives."""
    import sdfmesh.simplify as module

    verts, faces = voxel_surface(menger_occupancy(2), spacing=0.1)
    verts = (verts @ rotation(2).T + 0.3).astype(np.float32)
    fast = simplify(verts, faces, 1e-4)
    monkeypatch.setattr(module, "_plane_keys", lambda geometry, limit: None)
    slow = simplify(verts, faces, 1e-4)
    assert len(fast.faces) == len(slow.faces) == 1296
    assert np.array_equal(fast.source_vertex, slow.source_vertex)


def _same_result(a, b):
    return (np.array_equal(a.faces, b.faces) and np.array_equal(a.source_vertex, b.source_vertex)
            and np.array_equal(a.face_error, b.face_error) and a.info == b.info)


@pytest.mark.parametrize("shape", ["sponge", "rock"])
def test_the_speed_paths_change_nothing(monkeypatch, curved_meshes, shape):
    """Tiny odd blocks and the argsort pairing (keys too large to pack) give the
    result bit for bit."""
    import sdfmesh.simplify as module

    if shape == "sponge":
        verts, faces = voxel_surface(menger_occupancy(2), spacing=0.1)
        verts = (verts @ rotation(3).T + 0.3).astype(np.float32)
        tolerance = 1e-3
    else:
        verts, faces = curved_meshes["rock"]
        tolerance = 0.02  # slivers, regions set aside
    fast = simplify(verts, faces, tolerance)
    monkeypatch.setattr(module, "BLOCK", 7)
    assert _same_result(fast, simplify(verts, faces, tolerance))
    monkeypatch.undo()
    monkeypatch.setattr(module, "_index_bits", lambda m, n_vertices: 0)
    assert _same_result(fast, simplify(verts, faces, tolerance))


def test_a_broken_triangulation_is_caught_and_its_region_kept(monkeypatch):
    """Plant a fault: the bulk triangulator turns one triangle inside out.

    The output's edges no longer pair up there; the check must find it and keep
    that region's faces as they were, so the mesh stays closed with its genus.
    """
    import sdfmesh.simplify as module

    real = module._triangulate_small
    calls = []

    def inside_out(loops, flat, starts, ends):
        done, faces = real(loops, flat, starts, ends)
        if not calls:  # the first attempt only
            faces = faces.copy()
            faces[0] = faces[0, ::-1]
        calls.append(1)
        return done, faces

    monkeypatch.setattr(module, "_triangulate_small", inside_out)
    verts, faces = voxel_surface(np.ones((5, 4, 3), bool))
    out = simplify(verts, faces, 1e-3)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(calls) == 2 and out.info["attempts"] == 2
    # The turned triangle's face and the two faces across its outer edges (one
    # box face of each direction: 4 x 3, 5 x 3 and 5 x 4 squares) keep their
    # triangles; the other three faces still merge.
    before = {tuple(sorted(t)) for t in faces.tolist()}
    unchanged = sum(tuple(sorted(t)) in before for t in out.source_vertex[out.faces].tolist())
    assert unchanged == 2 * (12 + 15 + 20) and len(out.faces) < len(faces)


# -- locked boundaries: a brick and its neighbour ------------------------------

def boundary_edges(faces):
    """Directed edges without a twin."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = {tuple(x) for x in e.tolist()}
    return {x for x in key if (x[1], x[0]) not in key}


def test_open_pieces_keep_their_seam_and_weld_back_into_the_closed_sponge():
    verts, faces = voxel_surface(menger_occupancy(2))
    centre_x = verts[faces].mean(axis=1)[:, 0]
    welded = []
    for side in (centre_x < 4.5, centre_x >= 4.5):
        piece = faces[side]
        seam = np.zeros(len(verts), bool)
        seam[np.array(sorted(boundary_edges(piece))).ravel()] = True
        out = simplify(verts, piece, 1e-3, locked=seam)
        assert len(out.faces) < len(piece)
        # every seam vertex kept, unmoved, and the seam's edges kept one by one
        assert set(np.flatnonzero(seam)) <= set(out.source_vertex.tolist())
        assert np.array_equal(out.vertices, verts[out.source_vertex])
        global_faces = out.source_vertex[out.faces]
        assert boundary_edges(global_faces) == boundary_edges(piece)
        check = check_mesh(verts, global_faces, use_manifold3d=False)
        assert check.nonmanifold_edges == 0 and check.misoriented_edges == 0
        welded.append(global_faces)
    whole = np.concatenate(welded)
    assert_same_topology((verts, faces), (verts, whole))
    final = simplify(verts, whole, 1e-3)  # the last pass, nothing locked
    assert_same_topology((verts, faces), (final.vertices, final.faces))
    assert len(final.faces) == 1296


# -- curved surfaces and the distance bound ------------------------------------

@pytest.mark.parametrize("name, tolerance", [("sphere", 0.02), ("torus", 0.01),
                                             ("rock", 0.03)])
def test_curved_meshes_keep_topology_and_the_measured_bound(curved_meshes, name, tolerance):
    verts, faces = curved_meshes[name]
    out = simplify(verts, faces, tolerance)
    before, after = assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(out.faces) < len(faces)
    assert out.info["error_bound"] <= tolerance
    measured = hausdorff(verts, faces, out.vertices.astype(float), out.faces)
    assert measured <= tolerance * (1 + 1e-6)
    assert abs(after.volume - before.volume) <= tolerance * before.area


@pytest.fixture(scope="module")
def finer_curved_meshes():
    """A sphere and a torus at 64 cells: caps of many faces fit the tolerance."""
    from sdfmesh import nodes
    from sdfmesh.pipeline import mesh_scene

    out = {}
    for name, shape in (("sphere", nodes.Sphere(radius=1.0)),
                        ("torus", nodes.Torus(major_radius=0.8, minor_radius=0.3))):
        r = mesh_scene(shape, resolution=64)
        out[name] = (np.asarray(r.vertices, np.float64), np.asarray(r.faces))
    r = mesh_scene(nodes.Sphere(radius=1.0), resolution=64, sharp=True)  # crossings on f = 0
    out["sharp sphere"] = (np.asarray(r.vertices, np.float64), np.asarray(r.faces))
    return out


@pytest.mark.parametrize("name, shrink", [("sphere", 3.0), ("torus", 1.5)])
def test_a_curved_surface_splits_into_caps_that_shrink_it(finer_curved_meshes, name, shrink):
    """A whole sphere is one region far from any plane; split into caps by normal it
    shrinks (before the split: not one triangle fewer at 64 cells), and the bound
    still holds, measured against the input."""
    verts, faces = finer_curved_meshes[name]
    tolerance = 0.02  # about half a voxel
    out = simplify(verts, faces, tolerance)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(out.faces) <= len(faces) / shrink  # measured: 3.9x and 1.7x
    assert out.info["error_bound"] <= tolerance
    assert hausdorff(verts, faces, out.vertices.astype(float), out.faces) <= tolerance * (1 + 1e-6)


def test_exact_crossings_cost_few_more_triangles_than_interpolated_ones(finer_curved_meshes):
    """--sharp puts a sphere's vertices exactly on it; its thin faces' normals then turn
    a degree or two, into normal bins their neighbours are not in.  Alone in a cap, a
    face keeps its corners and breaks the chains around it: 12,270 triangles against
    the interpolated sphere's 8,580 (1.43x) before such faces joined the cap around
    them, 9,590 against 8,170 (1.17x) after.  The bound holds, measured."""
    tolerance = 0.02
    plain = simplify(*finer_curved_meshes["sphere"], tolerance)
    verts, faces = finer_curved_meshes["sharp sphere"]
    exact = simplify(verts, faces, tolerance)
    assert_same_topology((verts, faces), (exact.vertices, exact.faces))
    assert len(exact.faces) <= 1.3 * len(plain.faces)
    assert hausdorff(verts, faces, exact.vertices.astype(float), exact.faces) <= tolerance * (1 + 1e-6)


def _first_regions(verts, faces, tolerance):
    """The simplifier's first regions of a mesh (half the tolerance for the chains, as
    _merge_flat gives them), and its face geometry."""
    tris = faces.astype(np.int64)
    chain = tolerance / 2
    topo = simplify_module._Topology(tris, len(verts))
    geometry = simplify_module._FaceGeometry(verts, tris)
    joins = simplify_module._joinable(topo, geometry, tolerance, chain, np.zeros(len(tris)))
    regions = simplify_module._Regions(joins, geometry, tolerance - chain, np.zeros(len(tris)),
                                       np.zeros(len(tris), bool))
    return regions, geometry


def test_neighbouring_caps_join_where_their_union_fits(finer_curved_meshes):
    """Caps are cubes in normal space, as wide as the tube's sharp curvature allows in
    every direction; joined in pairs where the union still fits, they run along the
    ring.  Each union must fit its budget and keep one cap key; the torus then shrinks
    2.04x (1.80x before caps joined) within the bound, measured."""
    verts, faces = finer_curved_meshes["torus"]
    tolerance = 0.02
    regions, geometry = _first_regions(verts, faces, tolerance)
    regions.split_curved(simplify_module._normal_bin_size(tolerance, geometry))
    caps_before = int(regions.merged.sum())
    bad_before = int(regions._bad_regions().sum())
    regions.merge_caps()
    assert regions.merged.sum() < 0.8 * caps_before
    assert regions._bad_regions().sum() <= bad_before  # no union breaks the budget
    for region in np.unique(regions.label[~regions._keep]):
        assert len(np.unique(regions._cap[regions.label == region])) == 1

    out = simplify(verts, faces, tolerance)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(out.faces) <= len(faces) / 1.95
    assert hausdorff(verts, faces, out.vertices.astype(float), out.faces) <= tolerance * (1 + 1e-6)


def test_mutual_best_pairs_are_a_matching_and_ties_still_choose():
    """Each region joins at most one other per round; with every score tied the first
    pair is still chosen (before, ties went by side and could choose none)."""
    tied = simplify_module._mutual_best(np.array([[0, 1], [0, 2], [1, 2]]), np.ones(3), 3)
    assert list(tied) == [0]
    rng = np.random.default_rng(3)
    for _ in range(50):
        pairs = np.unique(np.sort(rng.integers(0, 12, (30, 2)), axis=1), axis=0)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        score = rng.integers(0, 4, len(pairs)).astype(float)
        chosen = simplify_module._mutual_best(pairs, score, 12)
        regions = pairs[chosen].ravel()
        assert len(regions) == len(np.unique(regions))
        assert len(chosen) >= 1  # the lowest-scoring pair of all is always mutual


def test_a_cap_formed_again_stays_inside_its_cap(finer_curved_meshes):
    """Setting faces of split caps aside forms their regions again; the regions
    must stay inside their caps (joined back across them, a cap is as curved as
    before the split and loses its faces ring by ring)."""
    verts, faces = finer_curved_meshes["sphere"]
    tolerance = 0.02
    regions, geometry = _first_regions(verts, faces, tolerance)
    assert regions.count == 1  # the whole sphere, one region far from any plane
    regions.split_curved(simplify_module._normal_bin_size(tolerance, geometry))
    caps = regions.label.copy()
    assert regions.merged.sum() > 100
    # one face of every tenth cap set aside: all those caps are formed again
    first = np.unique(caps, return_index=True)[1]
    regions.set_aside(first[::10])
    formed = ~regions._keep
    cap_of_region = {}
    for region, cap in zip(regions.label[formed], caps[formed]):
        assert cap_of_region.setdefault(region, cap) == cap


def test_an_unsound_fast_triangulation_gets_a_second_chance(monkeypatch, finer_curved_meshes):
    """Plant a fault in the vectorised triangulations (a fan or a batch): one
    triangle of each polygon they do turned inside out.  Those regions must be
    triangulated again alone, not set aside: the same number of triangles as
    with no fast path at all, in one attempt."""
    import sdfmesh.simplify as module

    verts, faces = finer_curved_meshes["sphere"]
    real = module._triangulate_fast

    def inside_out(loops, flat, starts, ends):
        rows, owner, done, quick = real(loops, flat, starts, ends)
        rows = rows.copy()
        first = np.unique(owner[quick[owner]], return_index=True)[1]
        rows[np.flatnonzero(quick[owner])[first]] = rows[np.flatnonzero(quick[owner])[first]][:, ::-1]
        return rows, owner, done, quick

    def none(loops, flat, starts, ends):
        return np.zeros(len(starts), bool), np.zeros((0, 3), np.int64)

    monkeypatch.setattr(module, "_triangulate_fast", inside_out)
    planted = simplify(verts, faces, 0.02)
    monkeypatch.undo()
    monkeypatch.setattr(module, "_triangulate_convex", none)
    monkeypatch.setattr(module, "_triangulate_batches", none)
    alone = simplify(verts, faces, 0.02)
    assert_same_topology((verts, faces), (planted.vertices, planted.faces))
    assert len(planted.faces) == len(alone.faces) < len(faces) / 3
    assert planted.info["attempts"] == alone.info["attempts"]


def test_focus_merges_only_the_regions_that_touch_it():
    """The whole mesh's pass after its bricks': a box's faces, focus on one corner's
    vertices: the three faces at that corner merge, the other three keep theirs."""
    verts, faces = voxel_surface(np.ones((4, 4, 4), bool))
    focus = np.all(verts == 0, axis=1)
    out = simplify(verts, faces, 1e-3, focus=focus)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    on_far_side = np.any(np.all(verts[faces] == 4, axis=1), axis=1)  # faces on x, y or z = 4
    before = {tuple(sorted(t)) for t in faces[on_far_side].tolist()}
    after = {tuple(sorted(t)) for t in out.source_vertex[out.faces].tolist()}
    assert before <= after  # untouched, face for face
    # Each near face keeps its 4 corners and the 3 vertices inside each of its 2
    # edges with a far face (whose triangles stay): 10 corners, 8 triangles.
    assert len(out.faces) == len(before) + 3 * 8


@pytest.mark.parametrize("name", ["sphere", "torus", "rock"])
def test_the_curved_pass_keeps_topology(curved_meshes, name):
    """manifold3d's pass (opt-in) reduces much more; its distance is not asserted."""
    verts, faces = curved_meshes[name]
    out = simplify(verts, faces, 0.02, curved=True)
    assert_same_topology((verts, faces), (out.vertices, out.faces))
    assert len(out.faces) < len(faces) / 2
    assert np.array_equal(out.vertices, verts[out.source_vertex])


def test_two_passes_compose_within_one_tolerance(curved_meshes):
    verts, faces = curved_meshes["sphere"]
    tolerance = 0.02
    first = simplify(verts, faces, tolerance / 2)
    second = simplify(first.vertices, first.faces, tolerance, face_error=first.face_error)
    assert second.info["error_bound"] <= tolerance
    assert len(second.faces) <= len(first.faces)
    assert_same_topology((verts, faces), (second.vertices, second.faces))
    assert np.array_equal(second.vertices, verts[first.source_vertex[second.source_vertex]])
    assert hausdorff(verts, faces, second.vertices.astype(float), second.faces) <= tolerance


def test_faces_that_used_up_their_tolerance_merge_only_where_exactly_flat():
    verts, faces = voxel_surface(np.ones((3, 3, 3), bool))
    raised = np.flatnonzero(np.all(verts == [1, 1, 3], axis=1))
    verts[raised, 2] += 1e-6  # one top vertex off its plane
    out = simplify(verts, faces, 1e-3, face_error=np.full(len(faces), 1e-3))
    assert out.info["error_bound"] <= 1e-3
    assert raised[0] in out.source_vertex  # the faces around it had nothing to spare
    assert 12 < len(out.faces) < len(faces)  # the exactly flat rest still merged


# -- refusals -------------------------------------------------------------------

def _flat_tetrahedron():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 1e-4]], float)
    return verts, np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])


def _flat_octahedron(equator, tip=1e-3):
    """Four equator vertices on z = 0 and two tips: the speck around one sample."""
    verts = np.array([*equator, [0, 0, tip], [0, 0, -tip]], float)
    faces = [[i, (i + 1) % 4, 4] for i in range(4)] + [[(i + 1) % 4, i, 5] for i in range(4)]
    return verts, np.array(faces)


@pytest.mark.parametrize("speck", [
    # Its three upper faces are one plane within the tolerance; merged, they would
    # lie back to back with its base.
    _flat_tetrahedron(),
    # Each half a plane within the tolerance: the two squares, triangulated, would be a
    # tetrahedron on one plane (every edge folded), which manifold3d swaps away.
    _flat_octahedron([[1, 0, 0], [0, 0.9, 0], [-1.1, 0, 0], [0, -1, 0]]),
    _flat_octahedron([[1, 0.05, 0], [0, 1, 0], [-1, 0, 0], [0.1, -1, 0]]),
], ids=["tetrahedron", "octahedron", "skew octahedron"])
def test_a_speck_thinner_than_the_tolerance_keeps_its_volume(speck):
    """A closed part thinner than the tolerance must not become one of no volume
    (faces back to back or folded onto each other): manifold3d would delete it."""
    verts, faces = speck
    before = check_mesh(verts, faces, use_manifold3d=False).volume
    out = simplify(verts, faces, 1e-2)
    check = check_mesh(out.vertices, out.faces, use_manifold3d=True)
    assert check.manifold and check.components == 1 and not check.problems
    assert check.manifold3d_triangles == len(out.faces)
    assert check.volume == pytest.approx(before)


def test_refuses_non_manifold_and_malformed_input():
    verts, faces = voxel_surface(np.ones((2, 2, 2), bool))
    with pytest.raises(ValueError, match="more than two"):
        simplify(verts, np.concatenate([faces, faces[:1]]), 0.1)
    with pytest.raises(ValueError, match="oriented"):
        simplify(verts, np.concatenate([faces[1:], faces[:1, ::-1]]), 0.1)
    with pytest.raises(ValueError):
        simplify(verts[:, :2], faces, 0.1)
    with pytest.raises(ValueError):
        simplify(verts, faces, -1.0)
    with pytest.raises(ValueError):
        simplify(verts, faces, 0.1, locked=np.zeros(3, bool))
    with pytest.raises(ValueError, match="seams"):
        simplify(verts, faces, 0.1, seams=np.zeros(3, np.uint8))
