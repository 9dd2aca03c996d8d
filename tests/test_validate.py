"""The validator on meshes whose faults are known by construction."""

import numpy as np
import pytest
import trimesh

from sdfmesh.validate import check_mesh

TETRA_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_closed_tetrahedron():
    c = check_mesh(TETRA_V, TETRA_F)
    assert c.manifold and c.watertight and c.genus == 0 and c.components == 1
    assert c.euler_characteristic == 2
    assert c.volume == pytest.approx(1 / 6)
    assert c.area == pytest.approx(1.5 + np.sqrt(3) / 2)


def test_a_missing_face_is_a_hole():
    c = check_mesh(TETRA_V, TETRA_F[:3])
    assert c.boundary_edges == 3 and not c.watertight and not c.manifold


def test_a_flipped_face_is_caught():
    f = TETRA_F.copy()
    f[0] = f[0, ::-1]
    c = check_mesh(TETRA_V, f)
    assert c.misoriented_edges == 3 and not c.manifold


def test_inward_faces_are_caught():
    c = check_mesh(TETRA_V, TETRA_F[:, ::-1])
    assert c.watertight and c.volume < 0 and not c.manifold


def test_two_solids_touching_at_a_vertex_are_a_pinch():
    """Passes an edge-based watertight test, but is not a manifold."""
    second = TETRA_V * -1.0  # shares vertex 0 = origin
    verts = np.vstack([TETRA_V, second[1:]])
    faces2 = TETRA_F[:, ::-1].copy()  # mirrored, so flip to keep it outward
    faces2 = np.where(faces2 == 0, 0, faces2 + 3)
    faces = np.vstack([TETRA_F, faces2])
    assert trimesh.Trimesh(verts, faces, process=False).is_watertight
    c = check_mesh(verts, faces)
    assert c.pinch_vertices == 1 and not c.manifold
    assert any("pinch" in p for p in c.problems)


def test_three_faces_on_one_edge():
    verts = np.vstack([TETRA_V, [[1, 1, -1.0]]])
    faces = np.vstack([TETRA_F, [[1, 2, 4]]])
    c = check_mesh(verts, faces)
    assert c.nonmanifold_edges == 1 and not c.manifold


def test_zero_area_triangle_is_caught():
    verts = np.vstack([TETRA_V, [[0.5, 0.5, 0.0]]])  # on the edge 1-2
    c = check_mesh(verts, np.vstack([TETRA_F, [[1, 4, 2]]]))
    assert c.degenerate_triangles >= 1 and not c.manifold


def test_genus_of_a_torus_and_of_separate_parts():
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    c = check_mesh(torus.vertices, torus.faces)
    assert c.manifold and c.genus == 1 and c.components == 1
    a = trimesh.creation.icosphere()
    b = a.copy()
    b.apply_translation([5, 0, 0])
    both = trimesh.util.concatenate([a, b])
    c = check_mesh(both.vertices, both.faces)
    assert c.manifold and c.components == 2 and c.genus == 0


def test_manifold3d_agrees_on_a_good_mesh():
    s = trimesh.creation.icosphere(subdivisions=3)
    c = check_mesh(s.vertices, s.faces)
    assert c.manifold3d_status == "NoError"
    assert c.manifold3d_triangles == len(s.faces)
    assert c.manifold3d_volume == pytest.approx(s.volume, rel=1e-5)
