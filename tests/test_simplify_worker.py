"""The bricks' simplifier in a child process: the same bits as in this process, its
errors raised here, a dead child replaced without losing a brick."""

import numpy as np
import pytest

from sdfmesh import nodes as n
from sdfmesh.errors import UsageError
from sdfmesh.simplify import simplify
from sdfmesh.simplify_worker import SimplifierProcess, simplifier_choice

from test_simplify import boundary_edges, voxel_surface
from truth import menger_occupancy


@pytest.fixture(scope="module")
def open_piece():
    """Half of a level-2 sponge's voxel surface, its cut locked (as a brick's seam is)."""
    verts, faces = voxel_surface(menger_occupancy(2))
    piece = faces[verts[faces].mean(axis=1)[:, 0] < 4.5]
    seam = np.zeros(len(verts), bool)
    seam[np.array(sorted(boundary_edges(piece))).ravel()] = True
    return verts.astype(np.float32), piece.astype(np.int32), seam


def assert_same(a, b):
    for name in ("vertices", "faces", "source_vertex", "face_error"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.info == b.info


def test_the_child_gives_the_same_bits_as_this_process(open_piece):
    here = simplify(*open_piece[:2], 1e-3, locked=open_piece[2])
    assert len(here.faces) < 0.7 * len(open_piece[1])  # it did simplify
    with SimplifierProcess() as child:
        for _ in range(2):  # and again, from the same child
            assert_same(child.simplify(*open_piece[:2], 1e-3, open_piece[2]), here)
        assert not child.fell_back
    assert child.peak_bytes > 10 * 2 ** 20  # it reported its memory as it left


def test_seams_reach_the_child(open_piece):
    verts, faces, seam = open_piece
    # The sponge's outer face x = 0 called a brick face: no new edge across it.
    seams = np.where(verts[:, 0] == verts[:, 0].min(), np.uint8(1), np.uint8(0))
    here = simplify(verts, faces, 1e-3, locked=seam, seams=seams)
    assert len(here.faces) > len(simplify(verts, faces, 1e-3, locked=seam).faces)  # it mattered
    with SimplifierProcess() as child:
        assert_same(child.simplify(verts, faces, 1e-3, seam, seams), here)


def test_shared_arrays_keep_every_bit_dtype_and_shape():
    """What one side puts, the other gets (a second mapping of the same file), as the
    file grows and with empty arrays among them."""
    import os

    from sdfmesh.child import SharedArrays

    here = SharedArrays()
    there = SharedArrays(os.dup(here.fd))
    rng = np.random.default_rng(0)
    for size in (3, 100_000, 10):  # grows, then fits in what is there
        arrays = [rng.random((size, 3)).astype(np.float32), rng.integers(0, 9, (size, 3)),
                  np.zeros(0, np.uint8), rng.random(size) < 0.5]
        header, end = here.put(arrays)
        got = there.get(header)
        assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(arrays, got))
        answer = [got[0][::-1].copy()]
        back = here.get(there.put(answer, start=end)[0])  # after the question, as the child does
        assert np.array_equal(back[0], arrays[0][::-1])
        assert np.array_equal(there.get(header)[1], arrays[1])  # the question is still there
    here.close()
    there.close()


def test_the_child_imports_this_sdfmesh_not_the_working_directorys(open_piece, tmp_path,
                                                                     monkeypatch):
    """Run from a folder that holds another `sdfmesh` (a checkout, say), the child still
    runs this one: it does not fall back to simplifying here."""
    fake = tmp_path / "sdfmesh"
    fake.mkdir()
    (fake / "__init__.py").write_text("raise ImportError('the wrong sdfmesh')\n")
    monkeypatch.chdir(tmp_path)
    with SimplifierProcess() as child:
        assert_same(child.simplify(*open_piece[:2], 1e-3, open_piece[2]),
                    simplify(*open_piece[:2], 1e-3, locked=open_piece[2]))
        assert not child.fell_back


def test_a_child_that_cannot_start_leaves_no_shared_file_open(open_piece, monkeypatch):
    import os

    from sdfmesh import child as child_module

    opened = []
    make = child_module.SharedArrays

    def shared():
        opened.append(make())
        return opened[-1]

    def refuse(*args, **kwargs):
        raise OSError("no processes left")

    monkeypatch.setattr(child_module, "SharedArrays", shared)
    monkeypatch.setattr(child_module, "start", refuse)
    process = SimplifierProcess()
    assert process.fell_back
    with pytest.raises(OSError):
        os.fstat(opened[0].fd)  # closed
    assert_same(process.simplify(*open_piece[:2], 1e-3, open_piece[2]),
                simplify(*open_piece[:2], 1e-3, locked=open_piece[2]))


def test_the_childs_errors_are_raised_here(open_piece):
    verts, faces, seam = open_piece
    with SimplifierProcess() as child:
        with pytest.raises(ValueError, match="more than two"):
            child.simplify(verts, np.concatenate([faces, faces[:1]]), 1e-3, seam)
        assert not child.fell_back  # a refused mesh is not a dead child
        assert_same(child.simplify(verts, faces, 1e-3, seam),
                    simplify(verts, faces, 1e-3, locked=seam))


def test_a_dead_child_is_replaced_by_this_process(open_piece):
    with SimplifierProcess() as child:
        child._process.kill()
        child._process.wait()
        out = child.simplify(*open_piece[:2], 1e-3, open_piece[2])
        assert child.fell_back
    assert_same(out, simplify(*open_piece[:2], 1e-3, locked=open_piece[2]))


@pytest.mark.device
def test_the_pipeline_gives_the_same_mesh_either_way(monkeypatch):
    from sdfmesh.pipeline import mesh_scene

    meshes = {}
    for where in ("thread", "process"):
        monkeypatch.setenv("SDFMESH_SIMPLIFIER", where)
        r = mesh_scene(n.Menger(level=2), resolution=54, sharp=True, tolerance="0.25vox",
                       brick=16)
        meshes[where] = (r.vertices, r.faces, r.report["simplified"]["error_bound"])
    (va, fa, ea), (vb, fb, eb) = meshes.values()
    assert np.array_equal(va, vb) and np.array_equal(fa, fb) and ea == eb


def test_an_unknown_choice_names_the_variable(monkeypatch):
    monkeypatch.setenv("SDFMESH_SIMPLIFIER", "gpu")
    with pytest.raises(UsageError, match="SDFMESH_SIMPLIFIER='gpu'"):
        simplifier_choice()
    monkeypatch.setenv("SDFMESH_SIMPLIFIER", "Thread")
    assert simplifier_choice() == "thread"
