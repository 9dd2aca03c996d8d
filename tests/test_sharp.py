"""--sharp: edges and corners from Hermite data, held to exact truth built outside the code.

Distances are measured to the explicit faces (boxes from their corners, the
sponge from its cubes), never with the SDF under test; topology against the
plain marching-cubes mesh and the voxel model's genus.
"""

import numpy as np
import pytest

from sdfmesh import nodes as n
from sdfmesh import sharp
from sdfmesh.geometry import sample_faces
from sdfmesh.pipeline import mesh_scene
from sdfmesh.scene import load_scene

from truth import crossing_pairs, menger_occupancy, menger_signed_distance, solid_genus

pytestmark = pytest.mark.device


def _box_distance(p, half):
    """Signed distance to an axis-aligned box about the origin, from its six faces."""
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    return outside + np.minimum(q.max(axis=1), 0)


def _mesh_points(result, count=20000):
    v = result.vertices.astype(np.float64)
    return np.vstack([v, sample_faces(v, result.faces, count, seed=3)])


def _errors(result, distance):
    return np.abs(distance(_mesh_points(result))) / result.report["voxel_size"]


def test_box_edges_and_corners_come_back():
    half = np.array([0.6, 0.4, 0.5])
    box = n.Box(size=tuple(2 * half))
    plain = mesh_scene(box, resolution=40)
    sharp_ = mesh_scene(box, resolution=40, sharp=True)
    assert _errors(plain, lambda p: _box_distance(p, half)).max() > 0.3  # the chamfers
    assert _errors(sharp_, lambda p: _box_distance(p, half)).max() <= 0.05
    assert sharp_.check.volume == pytest.approx(np.prod(2 * half), rel=1e-5)
    area = 2 * (2 * half[0] * 2 * half[1] + 2 * half[1] * 2 * half[2] + 2 * half[0] * 2 * half[2])
    assert sharp_.check.area == pytest.approx(area, rel=1e-5)
    assert sharp_.check.genus == 0 and sharp_.check.manifold
    # The eight corners are vertices of the mesh.
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3, indexing="ij")).reshape(3, -1).T * half
    gaps = np.linalg.norm(sharp_.vertices[None] - corners[:, None], axis=2).min(axis=1)
    assert gaps.max() < 1e-3 * sharp_.report["voxel_size"]


def test_rotated_box_is_sharper():
    """Turned off the grid's axes, an edge that runs just outside a cell crosses one grid
    edge twice, which no sample sees; there the chamfer is only reduced (README)."""
    half = np.array([0.6, 0.4, 0.5])
    node = n.Rotate(n.Box(size=tuple(2 * half)), axis=(1.0, 2.0, 0.5), degrees=23.0)
    rot = _rotation((1.0, 2.0, 0.5), 23.0)
    exact = lambda p: _box_distance(p @ rot, half)  # noqa: E731  (back into the box's frame)
    before = _errors(mesh_scene(node, resolution=48), exact)
    result = mesh_scene(node, resolution=48, sharp=True)
    after = _errors(result, exact)
    assert np.quantile(after, 0.99) <= 0.05 < np.quantile(before, 0.99)
    assert after.max() < 0.6 * before.max()
    assert result.check.volume == pytest.approx(np.prod(2 * half), rel=1e-4)


def _rotation(axis, degrees):
    """Rodrigues' rotation matrix (row vectors: p @ R.T rotates)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


@pytest.mark.parametrize("level, resolution", [(1, 30), (2, 64)])
def test_menger_sponge_against_its_cubes(level, resolution):
    node = n.Menger(level=level, size=2.0)
    plain = mesh_scene(node, resolution=resolution)
    result = mesh_scene(node, resolution=resolution, sharp=True)
    exact = lambda p: menger_signed_distance(p, level)  # noqa: E731
    assert _errors(plain, exact).max() > 0.3
    assert _errors(result, exact).max() <= 0.05
    assert result.check.genus == solid_genus(menger_occupancy(level)) == plain.check.genus
    assert result.check.components == 1
    assert result.check.volume == pytest.approx(node.analytic_volume(), rel=1e-5)
    assert result.check.area == pytest.approx(node.analytic_area(), rel=1e-5)


def test_the_report_shows_the_vertex_error():
    plain = mesh_scene(n.Menger(level=2), resolution=40)
    result = mesh_scene(n.Menger(level=2), resolution=40, sharp=True)
    assert result.report["max_vertex_error"] < 0.01 < plain.report["max_vertex_error"]
    stats = result.report["sharp"]
    assert stats["face_points"] > 0 and stats["fan_cells"] >= stats["feature_cells"] > 0


@pytest.mark.parametrize("node, resolution", [
    (n.Sphere(radius=0.8), 40),
    (n.Torus(major_radius=0.8, minor_radius=0.3), 48),
])
def test_smooth_shapes_lose_no_accuracy(node, resolution):
    plain = mesh_scene(node, resolution=resolution)
    result = mesh_scene(node, resolution=resolution, sharp=True)
    exact = node.reference  # analytic sphere and torus distances (float64 NumPy)
    before, after = _errors(plain, exact), _errors(result, exact)
    assert after.max() <= before.max() * 1.01
    assert np.sqrt(np.mean(after ** 2)) <= np.sqrt(np.mean(before ** 2)) * 1.01
    assert result.check.genus == plain.check.genus
    assert result.check.volume == pytest.approx(plain.check.volume, rel=2e-3)


def test_the_part_gets_closer_to_its_surface():
    """The example part's rims (a hole, a groove) are circles: sharper, not exact; where
    the groove leaves a face at a slant the solid is a wedge thinner than a voxel,
    which no grid sees (README, Measurements)."""
    scene = load_scene("examples/part.toml")
    plain = mesh_scene(scene, resolution=96)
    result = mesh_scene(scene, resolution=96, sharp=True)
    exact = scene.root.reference
    before, after = _errors(plain, exact), _errors(result, exact)
    assert np.sqrt(np.mean(after ** 2)) < 0.6 * np.sqrt(np.mean(before ** 2))
    assert np.quantile(after, 0.999) < 0.5 * np.quantile(before, 0.999)
    assert after.max() < 0.5 * before.max()
    assert result.check.genus == plain.check.genus and result.check.components == plain.check.components
    vertex_error = np.abs(exact(result.vertices.astype(np.float64))) / result.report["voxel_size"]
    assert np.quantile(vertex_error, 0.999) < 0.01  # feature points are put onto the surface


def test_bricks_agree_on_the_faces_they_share():
    """Face points on a seam are decided from that face alone, so any cut into bricks
    gives the same mesh as one brick."""
    node = n.Menger(level=2)
    one = mesh_scene(node, resolution=48, sharp=True)
    many = mesh_scene(node, resolution=48, sharp=True, brick=16)
    assert many.report["bricks"]["meshed"] > 8
    assert len(one.faces) == len(many.faces) and len(one.vertices) == len(many.vertices)
    np.testing.assert_array_equal(np.unique(one.vertices, axis=0), np.unique(many.vertices, axis=0))
    assert many.check.manifold and many.check.genus == one.check.genus


def test_no_triangle_passes_through_another():
    result = mesh_scene(n.Menger(level=1), resolution=20, sharp=True)
    assert result.report["sharp"]["fan_cells"] > 0
    assert crossing_pairs(result.vertices, result.faces, result.report["voxel_size"]) == []


def test_wild_feature_points_are_kept_inside_their_cells(monkeypatch):
    """A quadric solved without its eigenvalue floor puts points far outside their cells
    (planted: the floor at zero, and the surface search off); they are clamped into the
    cell, and the mesh still does not fold."""
    monkeypatch.setattr(sharp, "EIGEN_FLOOR", 0.0)
    real = sharp._cell_points

    def wild(edges, local, normals, fan, ids, cells, surface, mixed):
        points = real(edges, local, normals, fan, ids, cells, None, mixed)
        corner = np.floor(points)
        return corner + np.clip((points - corner - 0.5) * 40 + 0.5, sharp.INSIDE, 1 - sharp.INSIDE)

    monkeypatch.setattr(sharp, "_cell_points", wild)
    result = mesh_scene(n.Rotate(n.Box(size=(1.0, 0.7, 0.8)), axis=(1, 1, 0), degrees=30),
                        resolution=20, sharp=True)
    assert result.check.manifold and result.check.genus == 0
    assert crossing_pairs(result.vertices, result.faces, result.report["voxel_size"]) == []


def test_broken_premises_are_reported(monkeypatch):
    """check_fans names what breaks the no-fold argument: a cell point on its cell's face,
    a face point off its face, a fan reaching out of its cell."""
    seen = []
    real = sharp.check_fans

    def keep(mesh, marching, cells):
        seen.append((mesh, marching, cells))
        return real(mesh, marching, cells)

    monkeypatch.setattr(sharp, "check_fans", keep)
    mesh_scene(n.Box(size=(1.0, 0.7, 0.8)), resolution=16, sharp=True)
    mesh, marching, cells = seen[0]
    assert len(mesh.face_keys) and real(mesh, marching, cells) == []
    face_point = marching
    centre = len(mesh.local) - 1
    original = mesh.local.copy()
    mesh.local[centre] = np.floor(mesh.local[centre])  # onto its cell's corner
    assert any("cell points" in p for p in real(mesh, marching, cells))
    mesh.local[:] = original
    mesh.local[face_point] += 0.5 * (1 - np.eye(3)[mesh.face_keys[0] % 3])  # off its face
    assert any("face points" in p for p in real(mesh, marching, cells))
    mesh.local[:] = original
    corner = mesh.faces[np.flatnonzero(mesh.faces[:, 2] == centre)[0], 0]
    mesh.local[corner] += 3.0  # a fan's other corner far away
    assert any("outside their cell" in p for p in real(mesh, marching, cells))
    mesh.local[:] = original
    first_cell_point = marching + len(mesh.face_keys)
    row = np.flatnonzero(mesh.faces[:, 2] == centre)[0]
    assert first_cell_point < centre
    mesh.faces[row, 0] = first_cell_point  # a fan triangle on two cell points
    assert any("two cell points" in p for p in real(mesh, marching, cells))


def test_sheet_table_matches_the_brick_triangulation(rng):
    """The halo's sheet counts (from the case table) equal those counted from the
    triangles of the same cells."""
    from sdfmesh import meshers

    values = rng.choice([-1.0, 1.0], size=(9, 9, 9), p=[0.4, 0.6]).astype(np.float32)
    values += rng.uniform(-0.1, 0.1, values.shape).astype(np.float32)
    verts, faces = meshers.mesh_block(values, "flying-edges")
    node, axis, _ = meshers.edge_of_vertex(verts)
    cells = np.array(values.shape) - 1
    tri_cell = sharp._triangle_cells(node, axis, faces)
    edges = sharp._boundary_half_edges(node, axis, faces, tri_cell)
    ids = np.ravel_multi_index(tri_cell.T, cells)
    count = (np.bincount(ids[edges.triangle], minlength=np.prod(cells))
             - np.bincount(ids, minlength=np.prod(cells))) // 2
    all_cells = np.indices(cells).reshape(3, -1).T
    padded = np.pad(values < 0, 1)
    table = sharp.sheets_per_case()[sharp._case(padded, all_cells)]
    np.testing.assert_array_equal(count, table)
    assert table.max() >= 2  # the sample holds ambiguous cells


def test_sharp_needs_flying_edges(tmp_path):
    from sdfmesh.cli import main

    out = tmp_path / "x.stl"
    code = main(["mesh", "examples/menger.toml", "-o", str(out), "--sharp", "--mesher", "skimage",
                 "--resolution", "16", "-q"])
    assert code == 2 and not out.exists()


def test_a_seam_whose_two_sides_disagree_is_caught(monkeypatch, tmp_path):
    """Every other brick forgets its face points (planted): its seam half-edges no longer
    match the neighbour's split ones, and the certificate alone (--check own) refuses."""
    from sdfmesh.errors import ValidationError

    real = sharp._face_points
    calls = []

    def forgetful(edges, *args):
        calls.append(1)
        if len(calls) % 2:
            return real(edges, *args)
        h = len(edges.a)
        return sharp._FacePoints(np.full(h, -1), np.zeros((0, 3)), np.zeros(0, np.int64),
                                 np.zeros(0, bool), np.zeros(0, np.int64))

    monkeypatch.setattr(sharp, "_face_points", forgetful)
    result = mesh_scene(n.Menger(level=2), resolution=40, sharp=True, brick=16, check="own")
    assert not result.check.manifold
    assert any("boundary" in p or "hole" in p for p in result.check.problems)
    with pytest.raises(ValidationError):
        result.write(tmp_path / "x.stl")
    assert not (tmp_path / "x.stl").exists()


def test_sierpinski_pieces_stay_apart_and_on_their_faces():
    """The tetrahedra touch at points (ambiguous cells, which get no face points): the
    parts stay those of marching cubes, and vertices lie on the exact pieces' faces."""
    from truth import sierpinski_distance

    node = n.Sierpinski(level=2, size=1.0)
    plain = mesh_scene(node, resolution=48)
    result = mesh_scene(node, resolution=48, sharp=True)
    assert (result.check.components, result.check.genus) == (plain.check.components,
                                                             plain.check.genus)
    h = result.report["voxel_size"]
    exact = lambda p: sierpinski_distance(p, 2)  # noqa: E731  (from the explicit tetrahedra)
    vertex_error = np.abs(exact(result.vertices.astype(np.float64))) / h
    assert np.quantile(vertex_error, 0.999) < 0.02
    assert _errors(result, exact).max() < _errors(plain, exact).max()


def test_bricks_with_nothing_bent():
    """Small bricks: many hold only flat pieces of the box's faces (no cell is looked at)."""
    result = mesh_scene(n.Box(size=(1.0, 0.7, 0.8)), resolution=24, sharp=True, brick=8)
    assert result.check.manifold and result.check.genus == 0
    assert result.check.volume == pytest.approx(0.56, rel=1e-5)
    plain_sphere = mesh_scene(n.Sphere(radius=1.0), resolution=64, brick=16)
    sphere = mesh_scene(n.Sphere(radius=1.0), resolution=64, sharp=True, brick=16)
    assert sphere.report["sharp"]["fan_cells"] == 0 and len(sphere.faces) == len(plain_sphere.faces)


@pytest.mark.parametrize("level", [1, 2, 3])
def test_exact_sponge_distance_matches_its_cubes(level, rng):
    """exact.py (what compare, bench and the report measure with) against the cubes."""
    from sdfmesh.exact import menger_distance

    size, cell = 2.0, 2.0 / 3 ** level
    p = rng.uniform(-1.0 - cell, 1.0 + cell, (3000, 3))
    got = menger_distance(p, level, size)
    want = menger_signed_distance(p, level, size)
    near = np.abs(want) <= cell * 0.999  # within a cell: always answered
    assert near.sum() > 1000
    assert np.all(np.isfinite(got[near]))
    np.testing.assert_allclose(got[near], want[near], atol=1e-12)
    answered = np.isfinite(got)  # farther answers, where given, are never wrong
    np.testing.assert_allclose(got[answered], want[answered], atol=1e-12)
