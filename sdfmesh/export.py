"""Writing meshes by file suffix, atomically.

The mesh is written to a temporary file beside the target and renamed over it
only when complete, so an interrupted or failed write never leaves a partial
file and never destroys an existing one.

Binary STL, binary PLY and GLB are written straight from the vertex and face
arrays, a chunk of faces at a time, so a mesh of tens of millions of triangles
goes out at disk speed with about 15 MB of extra memory.  The other
formats go through trimesh.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
from pathlib import Path

import numpy as np

from .errors import OutputError, UsageError

FORMATS = {".stl": "stl", ".glb": "glb", ".gltf": "gltf", ".obj": "obj", ".ply": "ply",
           ".3mf": "3mf"}

# Faces (or vertices) converted per chunk.  64 K keeps an STL chunk's buffers (about
# 15 MB) close to the CPU caches, which made it faster than chunks of a million or more;
# the per-chunk Python overhead is already negligible at this size.
CHUNK = 1 << 16

_F4 = np.dtype("<f4")
_U4 = np.dtype("<u4")
# 50-byte binary STL record: unit normal, three corners, attribute byte count.
_STL_RECORD = np.dtype([("normal", _F4, (3,)), ("corners", _F4, (3, 3)), ("attribute", "<u2")])
# One PLY face: the list length (always 3) then the three indices.
_PLY_FACE = np.dtype([("count", "u1"), ("indices", _U4, (3,))])
_GLB_MAGIC, _GLB_JSON, _GLB_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _UNSIGNED_INT, _TRIANGLES = 5126, 5125, 4


def check_output_path(path: str | os.PathLike, formats=FORMATS) -> Path:
    """Refuse an unknown suffix or an unwritable folder before any work is done."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in formats:
        raise UsageError(f"{path}: unknown file type {suffix or '(none)'!r}; "
                         f"use one of {', '.join(formats)}")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"{path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise UsageError(f"{path}: the folder {folder} is not writable")
    if path.is_dir():
        raise UsageError(f"{path}: is a folder")
    return path


def atomic_write(path: str | os.PathLike, write, before_rename=None) -> Path:
    """Call write(file_object) on a temporary file, then rename it to `path`."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent or ".")
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        if before_rename is not None:
            before_rename()
        os.replace(tmp, path)
    except BaseException as e:  # Ctrl-C included: remove the partial file, keep the old one
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError):  # a full disk, say: the old file is untouched
            raise OutputError(f"cannot write {path}: {e.strerror or e}; nothing was written") from None
        raise
    return path


def to_trimesh(verts: np.ndarray, faces: np.ndarray):
    import trimesh

    return trimesh.Trimesh(vertices=verts, faces=faces, process=False, validate=False)


# -- checking the arrays -------------------------------------------------------------------


def _mesh_arrays(verts, faces) -> tuple[np.ndarray, np.ndarray]:
    """The arrays as (V, 3) floats and (F, 3) in-range integers, without copying them."""
    verts, faces = np.asarray(verts), np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.dtype.kind not in "fiu":
        raise UsageError(f"vertices must be a (V, 3) array of numbers, not {verts.dtype} "
                         f"{verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
        raise UsageError(f"faces must be a (F, 3) array of integers, not {faces.dtype} "
                         f"{faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise UsageError(f"faces index vertices {faces.min()}..{faces.max()}, "
                         f"but there are {len(verts)} vertices")
    if len(verts) > 2**32 - 1 or len(faces) > 2**32 - 1:
        raise UsageError(f"{len(verts)} vertices and {len(faces)} faces do not fit 32-bit counts")
    return verts, faces


def _chunks(count: int):
    for start in range(0, count, CHUNK):
        yield start, min(start + CHUNK, count)


def _write(f, array: np.ndarray) -> None:
    """Every array goes out through here, straight from its memory."""
    f.write(memoryview(np.ascontiguousarray(array)).cast("B"))


def _write_as(f, array: np.ndarray, dtype: np.dtype) -> None:
    """Write `array` as `dtype`: in place when it already is, else converted a chunk at a time."""
    if array.dtype == dtype and array.flags.c_contiguous:
        _write(f, array)
        return
    buffer = np.empty((min(CHUNK, len(array)),) + array.shape[1:], dtype)
    for start, stop in _chunks(len(array)):
        part = buffer[: stop - start]
        np.copyto(part, array[start:stop], casting="unsafe")
        _write(f, part)


# -- binary STL ---------------------------------------------------------------------------


class _StlRecords:
    """Buffers, reused chunk after chunk, that turn faces into 50-byte STL records."""

    def __init__(self, size: int, dtype: np.dtype):
        self.records = np.zeros(size, _STL_RECORD)  # attribute bytes stay 0
        self.gathered = np.empty((size, 3, 3), dtype)
        self.corners = self.gathered if dtype == _F4 else np.empty((size, 3, 3), _F4)
        self.edges = np.empty((2, 3, size), _F4)  # one coordinate per row: long, fast loops
        self.normal = np.empty((3, size), _F4)
        self.scratch = np.empty((2, size), _F4)

    def fill(self, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
        n = len(faces)
        np.take(verts, faces, axis=0, out=self.gathered[:n], mode="clip")  # indices checked
        corners = self.corners[:n]
        if self.corners is not self.gathered:  # float64 in, float32 out
            np.copyto(corners, self.gathered[:n], casting="unsafe")
        records = self.records[:n]
        # As raw bytes the 36 corner bytes of a record copy in one run.
        _bytes(records, 12, 36)[...] = corners.view(np.uint8).reshape(n, 36)
        records["normal"] = self._unit_normals(corners).T
        return records

    def _unit_normals(self, corners: np.ndarray) -> np.ndarray:
        """Unit normals from the float32 corners written, so they agree with the file."""
        n = len(corners)
        u, w = self.edges[0][:, :n], self.edges[1][:, :n]
        for j in range(3):
            np.subtract(corners[:, 1, j], corners[:, 0, j], out=u[j])
            np.subtract(corners[:, 2, j], corners[:, 0, j], out=w[j])
        normal, tmp, length = self.normal[:, :n], self.scratch[0][:n], self.scratch[1][:n]
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            np.multiply(u[j], w[k], out=normal[i])
            np.multiply(u[k], w[j], out=tmp)
            normal[i] -= tmp
        np.einsum("ij,ij->j", normal, normal, out=length)
        np.sqrt(length, out=length)
        # A degenerate face keeps its zero normal rather than NaN.
        np.divide(1.0, length, out=length, where=length > 0)
        normal *= length
        return normal


def _bytes(records: np.ndarray, offset: int, size: int) -> np.ndarray:
    """Bytes offset..offset+size of every record, as a (n, size) uint8 view."""
    return np.ndarray((len(records), size), np.uint8, buffer=records, offset=offset,
                      strides=(records.itemsize, 1))


def _stream_stl(f, verts: np.ndarray, faces: np.ndarray) -> None:
    # The header must not start with "solid", which readers take for ASCII STL.
    f.write(b"binary STL written by sdfmesh".ljust(80, b"\0") + struct.pack("<I", len(faces)))
    chunk = _StlRecords(min(CHUNK, len(faces)), verts.dtype)
    for start, stop in _chunks(len(faces)):
        _write(f, chunk.fill(verts, faces[start:stop]))


def write_stl(f, verts: np.ndarray, faces: np.ndarray) -> None:
    """Binary STL to an open binary file."""
    _stream_stl(f, *_mesh_arrays(verts, faces))


# -- binary little-endian PLY -----------------------------------------------------------


def _ply_header(n_verts: int, n_faces: int) -> bytes:
    return ("ply\nformat binary_little_endian 1.0\ncomment written by sdfmesh\n"
            f"element vertex {n_verts}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {n_faces}\nproperty list uchar uint vertex_indices\nend_header\n"
            ).encode("ascii")


def _stream_ply(f, verts: np.ndarray, faces: np.ndarray) -> None:
    f.write(_ply_header(len(verts), len(faces)))
    _write_as(f, verts, _F4)
    records = np.empty(min(CHUNK, len(faces)), _PLY_FACE)
    records["count"] = 3
    for start, stop in _chunks(len(faces)):
        part = records[: stop - start]
        part["indices"] = faces[start:stop]
        _write(f, part)


def write_ply(f, verts: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY to an open binary file."""
    _stream_ply(f, *_mesh_arrays(verts, faces))


# -- GLB (binary glTF 2.0) ----------------------------------------------------------------


def _bounds(verts: np.ndarray) -> tuple[list[float], list[float]]:
    """The float32 bounds glTF requires on positions; rounding to float32 keeps the order,
    so the bounds of the input rounded are the bounds of the values written."""
    # Column by column: a reduction along the rows of a (V, 3) array is several times slower.
    low = np.array([verts[:, i].min() for i in range(3)]).astype(_F4)
    high = np.array([verts[:, i].max() for i in range(3)]).astype(_F4)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise UsageError("vertices must be finite numbers to be written as glTF")
    return [float(x) for x in low], [float(x) for x in high]


def _gltf_json(n_verts: int, n_faces: int, low, high) -> dict:
    positions, indices = 12 * n_verts, 12 * n_faces
    return {
        "asset": {"version": "2.0", "generator": "sdfmesh"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1,
                                    "mode": _TRIANGLES}]}],
        "buffers": [{"byteLength": positions + indices}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": positions, "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": positions, "byteLength": indices,
             "target": _ELEMENT_ARRAY_BUFFER},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": _FLOAT, "count": n_verts, "type": "VEC3",
             "min": low, "max": high},
            {"bufferView": 1, "componentType": _UNSIGNED_INT, "count": 3 * n_faces,
             "type": "SCALAR"},
        ],
    }


def _empty_gltf_json() -> dict:
    # glTF forbids zero-count accessors: an empty mesh is an empty scene.
    return {"asset": {"version": "2.0", "generator": "sdfmesh"}, "scene": 0,
            "scenes": [{"nodes": []}]}


def _padded(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def _as_unsigned(faces: np.ndarray) -> np.ndarray:
    # In-range int32 indices have the bytes of uint32 ones: no conversion needed.
    return faces.view(_U4) if faces.dtype == np.dtype("<i4") else faces


def _stream_glb(f, verts: np.ndarray, faces: np.ndarray) -> None:
    empty = len(verts) == 0 or len(faces) == 0
    doc = _empty_gltf_json() if empty else _gltf_json(len(verts), len(faces), *_bounds(verts))
    text = _padded(json.dumps(doc, separators=(",", ":"), allow_nan=False).encode(), b" ")
    # Both views are whole multiples of 12 bytes, so the BIN chunk needs no padding.
    binary = 0 if empty else 12 * (len(verts) + len(faces))
    total = 12 + 8 + len(text) + (8 + binary if binary else 0)
    if total > 2**32 - 1:
        raise UsageError(f"the mesh needs {total} bytes, more than a GLB file can hold (4 GiB)")
    f.write(struct.pack("<III", _GLB_MAGIC, 2, total) + struct.pack("<II", len(text), _GLB_JSON))
    f.write(text)
    if binary:
        f.write(struct.pack("<II", binary, _GLB_BIN))
        _write_as(f, verts, _F4)
        _write_as(f, _as_unsigned(faces), _U4)


def write_glb(f, verts: np.ndarray, faces: np.ndarray) -> None:
    """GLB (binary glTF 2.0) to an open binary file: one mesh of positions and indices."""
    _stream_glb(f, *_mesh_arrays(verts, faces))


# -- by suffix ----------------------------------------------------------------------------

_STREAMERS = {"stl": _stream_stl, "ply": _stream_ply, "glb": _stream_glb}


def write_mesh(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray,
               before_rename=None) -> Path:
    """Write a mesh by suffix, atomically.  before_rename() runs once the temporary file
    is complete and may raise to keep it from ever replacing `path` (a check that
    finishes while the file is written)."""
    path = check_output_path(path)
    file_type = FORMATS[path.suffix.lower()]
    if file_type in _STREAMERS:
        stream = _STREAMERS[file_type]
        verts, faces = _mesh_arrays(verts, faces)  # refused before any file is made
        return atomic_write(path, lambda f: stream(f, verts, faces), before_rename)
    mesh = to_trimesh(verts, faces)
    if file_type == "gltf":
        # One self-contained file: buffers embedded as base64.
        files = mesh.export(file_type="gltf", embed_buffers=True)  # {name: bytes}, one entry
        (payload,) = files.values()
        return atomic_write(path, lambda f: f.write(payload), before_rename)
    return atomic_write(path, lambda f: mesh.export(file_obj=f, file_type=file_type),
                        before_rename)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))
