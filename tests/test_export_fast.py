"""The direct STL, PLY and GLB writers: exact round trips, valid files, atomic writes."""

import errno
import io
import json
import os
import struct

import numpy as np
import pytest
import trimesh

from sdfmesh import export
from sdfmesh.errors import OutputError, UsageError
from sdfmesh.export import write_glb, write_mesh, write_ply, write_stl

FAST = [".stl", ".ply", ".glb"]
PHI = (1 + 5**0.5) / 2
ICOSAHEDRON_VOLUME = 5 / 12 * (3 + 5**0.5) * 2**3  # edge length 2


def icosahedron():
    """12 vertices, 20 faces wound counter-clockwise seen from outside."""
    verts = np.array([(x, y, 0) for x in (-1, 1) for y in (-PHI, PHI)]
                     + [(0, x, y) for x in (-1, 1) for y in (-PHI, PHI)]
                     + [(y, 0, x) for x in (-1, 1) for y in (-PHI, PHI)], float)
    edge = 4.0  # squared edge length
    d2 = ((verts[:, None] - verts[None]) ** 2).sum(-1)
    faces = [(i, j, k) for i in range(12) for j in range(i + 1, 12) for k in range(j + 1, 12)
             if np.isclose(d2[i, j], edge) and np.isclose(d2[j, k], edge)
             and np.isclose(d2[i, k], edge)]
    faces = np.array(faces)
    a, b, c = (verts[faces[:, i]] for i in range(3))
    inward = (np.cross(b - a, c - a) * (a + b + c)).sum(1) < 0
    faces[inward] = faces[inward][:, ::-1]
    return verts, faces


def random_mesh(n_verts=5003, n_faces=20011, seed=1):
    """Random triangles on three distinct vertices, so none is degenerate."""
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, n_verts, (2 * n_faces, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2])]
    return rng.normal(size=(n_verts, 3)) * 10, faces[:n_faces]


@pytest.fixture(params=["default chunks", "small chunks"])
def chunked(request, monkeypatch):
    """Each test twice: in one chunk, and across many with a ragged last one."""
    if request.param == "small chunks":
        monkeypatch.setattr(export, "CHUNK", 1000)
    return request.param


def read_stl(path):
    data = path.read_bytes()
    (count,) = struct.unpack_from("<I", data, 80)
    assert not data.startswith(b"solid")  # readers would take it for ASCII
    assert len(data) == 84 + 50 * count
    return np.frombuffer(data, export._STL_RECORD, offset=84)


def read_glb(path):
    """The JSON and BIN chunks, checking the container on the way."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<III", data)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_length, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_length % 4 == 0
    doc = json.loads(data[20:20 + json_length])  # padding other than spaces would not parse
    binary = b""
    if 20 + json_length < len(data):
        bin_length, bin_type = struct.unpack_from("<II", data, 20 + json_length)
        assert bin_type == 0x004E4942 and bin_length % 4 == 0
        binary = data[28 + json_length:]
        assert len(binary) == bin_length
    return doc, binary


@pytest.mark.parametrize("vdtype", [np.float32, np.float64])
@pytest.mark.parametrize("fdtype", [np.int32, np.int64, np.uint32])
def test_stl_holds_the_corners_and_outward_unit_normals(vdtype, fdtype, chunked, tmp_path):
    for verts, faces, closed in [(*icosahedron(), True), (*random_mesh(), False)]:
        verts, faces = verts.astype(vdtype), faces.astype(fdtype)
        path = write_mesh(tmp_path / "m.stl", verts, faces)
        records = read_stl(path)
        corners = verts.astype(np.float32)[faces]
        np.testing.assert_array_equal(records["corners"], corners)
        assert (records["attribute"] == 0).all()
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        cross /= np.linalg.norm(cross, axis=1, keepdims=True)
        np.testing.assert_allclose(records["normal"], cross, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(records["normal"], axis=1), 1, atol=1e-6)
        if closed:
            assert ((records["normal"] * corners.mean(1)).sum(1) > 0).all()  # outward
        back = trimesh.load(path, force="mesh", process=False)
        np.testing.assert_allclose(back.triangles, corners, rtol=0, atol=0)


@pytest.mark.parametrize("vdtype", [np.float32, np.float64])
@pytest.mark.parametrize("fdtype", [np.int32, np.int64, np.uint32])
def test_ply_loads_back_the_same_vertices_and_faces(vdtype, fdtype, chunked, tmp_path):
    for verts, faces in [icosahedron(), random_mesh()]:
        verts, faces = verts.astype(vdtype), faces.astype(fdtype)
        path = write_mesh(tmp_path / "m.ply", verts, faces)
        header = path.read_bytes().split(b"end_header\n")[0].decode()
        assert "format binary_little_endian 1.0" in header
        assert f"element vertex {len(verts)}" in header and f"element face {len(faces)}" in header
        assert "property list uchar uint vertex_indices" in header
        back = trimesh.load(path, force="mesh", process=False)
        np.testing.assert_array_equal(back.vertices, verts.astype(np.float32))
        np.testing.assert_array_equal(back.faces, faces)


@pytest.mark.parametrize("vdtype", [np.float32, np.float64])
@pytest.mark.parametrize("fdtype", [np.int32, np.int64, np.uint32])
def test_glb_is_valid_and_loads_back(vdtype, fdtype, chunked, tmp_path):
    for verts, faces in [icosahedron(), random_mesh()]:
        verts, faces = verts.astype(vdtype), faces.astype(fdtype)
        path = write_mesh(tmp_path / "m.glb", verts, faces)
        doc, binary = read_glb(path)
        assert doc["asset"] == {"version": "2.0", "generator": "sdfmesh"}
        assert doc["scenes"][doc["scene"]]["nodes"] == [0] and doc["nodes"] == [{"mesh": 0}]
        (primitive,) = doc["meshes"][0]["primitives"]
        assert primitive["mode"] == 4
        positions = doc["accessors"][primitive["attributes"]["POSITION"]]
        indices = doc["accessors"][primitive["indices"]]
        assert (positions["componentType"], positions["type"]) == (5126, "VEC3")
        assert (indices["componentType"], indices["type"]) == (5125, "SCALAR")
        assert positions["count"] == len(verts) and indices["count"] == faces.size
        v32 = verts.astype(np.float32)
        assert positions["min"] == v32.min(0).tolist() and positions["max"] == v32.max(0).tolist()
        assert doc["buffers"] == [{"byteLength": len(binary)}]
        views = [doc["bufferViews"][a["bufferView"]] for a in (positions, indices)]
        assert [v["target"] for v in views] == [34962, 34963]
        assert all(v["byteOffset"] % 4 == 0 for v in views)

        def view(v, dtype):
            return np.frombuffer(binary, dtype, v["byteLength"] // 4, v["byteOffset"])

        np.testing.assert_array_equal(view(views[0], "<f4").reshape(-1, 3), v32)
        np.testing.assert_array_equal(view(views[1], "<u4").reshape(-1, 3), faces)
        back = trimesh.load(path, force="mesh", process=False)
        np.testing.assert_array_equal(back.vertices, v32)
        np.testing.assert_array_equal(back.faces, faces)


@pytest.mark.parametrize("suffix", FAST)
def test_the_volume_survives(suffix, tmp_path):
    verts, faces = icosahedron()
    assert trimesh.Trimesh(verts, faces, process=False).volume == pytest.approx(ICOSAHEDRON_VOLUME)
    back = trimesh.load(write_mesh(tmp_path / f"m{suffix}", verts, faces), force="mesh")
    assert back.is_watertight
    assert back.volume == pytest.approx(ICOSAHEDRON_VOLUME, rel=1e-6)


@pytest.mark.parametrize("writer, suffix", [(write_stl, ".stl"), (write_ply, ".ply"),
                                            (write_glb, ".glb")])
def test_file_objects_get_the_same_bytes(writer, suffix, tmp_path):
    verts, faces = random_mesh()
    buffer = io.BytesIO()
    writer(buffer, verts, faces)
    assert buffer.getvalue() == write_mesh(tmp_path / f"m{suffix}", verts, faces).read_bytes()


def test_a_degenerate_face_gets_a_zero_normal(tmp_path):
    verts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], np.float32)
    records = read_stl(write_mesh(tmp_path / "m.stl", verts, np.array([[0, 1, 2], [0, 1, 3]])))
    np.testing.assert_array_equal(records["normal"], [[0, 0, 0], [0, 0, 1]])


def test_an_empty_mesh_writes_valid_files(tmp_path):
    verts, faces = np.zeros((0, 3)), np.zeros((0, 3), int)
    assert len(read_stl(write_mesh(tmp_path / "m.stl", verts, faces))) == 0
    doc, binary = read_glb(write_mesh(tmp_path / "m.glb", verts, faces))
    assert binary == b"" and "accessors" not in doc  # glTF forbids empty accessors
    assert b"element face 0" in write_mesh(tmp_path / "m.ply", verts, faces).read_bytes()


@pytest.mark.parametrize("suffix", FAST)
@pytest.mark.parametrize("error, raised", [(KeyboardInterrupt, KeyboardInterrupt),
                                           (OSError(errno.ENOSPC, "No space left on device"),
                                            OutputError)])
def test_a_write_stopped_midway_keeps_the_old_file(suffix, error, raised, tmp_path, monkeypatch):
    target = tmp_path / f"keep{suffix}"
    target.write_bytes(b"old contents")
    monkeypatch.setattr(export, "CHUNK", 1000)
    real_write, calls = export._write, []

    def fail_on_the_third_chunk(f, array):
        calls.append(len(array))
        if len(calls) == 3:
            raise error
        real_write(f, array)

    monkeypatch.setattr(export, "_write", fail_on_the_third_chunk)
    verts, faces = random_mesh()
    with pytest.raises(raised):
        write_mesh(target, verts.astype(np.float64), faces.astype(np.int64))
    assert len(calls) == 3  # it did stop midway
    assert target.read_bytes() == b"old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]


@pytest.mark.parametrize("suffix", FAST)
def test_bad_arrays_are_refused_before_any_file_is_made(suffix, tmp_path):
    verts, faces = icosahedron()
    for bad_verts, bad_faces in [(verts, faces + 1), (verts, faces - 1), (verts[:, :2], faces),
                                 (verts, faces.astype(float))]:
        with pytest.raises(UsageError):
            write_mesh(tmp_path / f"m{suffix}", bad_verts, bad_faces)
    assert list(tmp_path.iterdir()) == []


def test_glb_refuses_non_finite_vertices(tmp_path):
    verts, faces = icosahedron()
    verts[3, 1] = np.nan
    with pytest.raises(UsageError, match="finite"):
        write_mesh(tmp_path / "m.glb", verts, faces)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", FAST)
def test_an_unwritable_folder_is_refused(suffix, tmp_path, monkeypatch):
    verts, faces = icosahedron()
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    with pytest.raises(UsageError, match="not writable"):
        write_mesh(tmp_path / f"m{suffix}", verts, faces)
    monkeypatch.undo()

    def refused(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    # A folder that passes the check but still refuses the file (a read-only mount, say).
    monkeypatch.setattr(export.tempfile, "mkstemp", refused)
    with pytest.raises(OutputError, match="Permission denied"):
        write_mesh(tmp_path / f"m{suffix}", verts, faces)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
def test_a_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises((UsageError, OutputError)):
            write_mesh(folder / "m.stl", *icosahedron())
    finally:
        folder.chmod(0o700)
