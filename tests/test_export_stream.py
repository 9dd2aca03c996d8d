"""A mesh streamed to its file brick by brick is the mesh held whole; failures leave nothing."""

import numpy as np
import pytest
import trimesh

import sdfmesh
from sdfmesh import nodes as n

pytestmark = pytest.mark.device
SCENE = n.Menger(level=2)


@pytest.fixture(scope="module")
def held():
    return sdfmesh.mesh_scene(SCENE, resolution=64, brick=16)


@pytest.mark.parametrize("suffix", [".ply", ".glb"])
def test_indexed_formats_hold_the_same_arrays(held, tmp_path, suffix):
    out = tmp_path / f"m{suffix}"
    result = sdfmesh.mesh_scene(SCENE, resolution=64, brick=16, stream_to=out)
    assert result.vertices is None and not out.exists()  # nothing replaces the target yet
    result.write(out)
    mesh = trimesh.load(out, force="mesh", process=False)
    np.testing.assert_array_equal(np.asarray(mesh.vertices, np.float32), held.vertices)
    np.testing.assert_array_equal(np.asarray(mesh.faces), held.faces)
    assert result.check.genus == held.check.genus == 81
    np.testing.assert_allclose(result.report["bounds"], held.report["bounds"], rtol=1e-6)
    assert "manifold3d skipped: the streamed mesh is never held whole" in result.check.checks
    assert [p.name for p in tmp_path.iterdir()] == [out.name]


def test_stl_holds_the_same_triangles(held, tmp_path):
    out = tmp_path / "m.stl"
    sdfmesh.mesh_scene(SCENE, resolution=64, brick=16, stream_to=out).write(out)
    mesh = trimesh.load(out, force="mesh", process=False)
    np.testing.assert_array_equal(np.asarray(mesh.triangles, np.float32),
                                  held.vertices[held.faces])


def test_a_failed_check_leaves_the_old_file(tmp_path, monkeypatch):
    from sdfmesh import bricks, meshers

    real = meshers.mesh_block
    monkeypatch.setattr(bricks.meshers, "mesh_block",
                        lambda values, mesher="flying-edges": (lambda v, f: (v, f[:-1]))(
                            *real(values, mesher)))
    out = tmp_path / "m.glb"
    out.write_bytes(b"old")
    result = sdfmesh.mesh_scene(SCENE, resolution=64, brick=16, stream_to=out)
    assert not result.check.manifold
    with pytest.raises(sdfmesh.ValidationError, match="boundary edges"):
        result.write(out)
    assert out.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["m.glb"]


def test_what_a_stream_cannot_do_is_refused_before_work(tmp_path):
    for kwargs, message in (({"project": True}, "--project"),
                            ({"check": "strict"}, "--check strict"),
                            ({"mesher": "skimage"}, "flying-edges")):
        with pytest.raises(sdfmesh.UsageError, match=message):
            sdfmesh.mesh_scene(SCENE, resolution=32, stream_to=tmp_path / "m.stl", **kwargs)
    with pytest.raises(sdfmesh.UsageError, match=r"\.stl, \.ply or \.glb"):
        sdfmesh.mesh_scene(SCENE, resolution=32, stream_to=tmp_path / "m.obj")
    assert not list(tmp_path.iterdir())
