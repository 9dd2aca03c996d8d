"""Writing a mesh piece by piece, for meshes too large to hold: binary STL, PLY and GLB.

Bricks arrive one at a time (from this process or from a cluster); each brick's
new vertices and its triangles go straight to disk.  The counts that the headers
need are known only at the end, so the header space is reserved and filled in
last; PLY and GLB keep all vertices before all faces, so the faces go to a
second temporary file, appended at the end.  As with export.write_mesh, nothing
replaces the target until the file is whole and its check has passed.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np

from . import export
from .errors import OutputError, UsageError

STREAMED_FORMATS = ("stl", "ply", "glb")
PLY_HEADER_ROOM = 512  # bytes reserved for the PLY header (counts written at the end)
GLB_JSON_ROOM = 2048  # bytes reserved for the glTF JSON chunk (padded with spaces)


class MeshStream:
    """An output file that grows brick by brick; finish() makes it the target."""

    def __init__(self, path):
        self.path = export.check_output_path(path)
        self.kind = export.FORMATS[self.path.suffix.lower()]
        if self.kind not in STREAMED_FORMATS:
            raise UsageError(f"{self.path}: a streamed mesh is written as .stl, .ply or .glb, "
                             f"not {self.path.suffix}")
        self.vertices = self.triangles = 0
        self.low = np.full(3, np.inf, np.float32)
        self.high = np.full(3, -np.inf, np.float32)
        self._main = self._temporary()
        self._faces = self._temporary() if self.kind != "stl" else None
        self._main.write(b"\0" * self._header_room())

    def _temporary(self):
        try:
            fd, name = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part",
                                        dir=self.path.parent)
        except OSError as e:
            raise OutputError(f"cannot write {self.path}: {e.strerror or e}") from None
        handle = os.fdopen(fd, "w+b")
        handle.temp_name = name
        return handle

    def _header_room(self) -> int:
        return {"stl": 84, "ply": PLY_HEADER_ROOM, "glb": 12 + 8 + GLB_JSON_ROOM + 8}[self.kind]

    def add(self, new_verts: np.ndarray, faces: np.ndarray, piece_verts: np.ndarray,
            piece_faces: np.ndarray):
        """One brick: its new vertices (numbered on from those written) and its faces in
        the whole mesh's numbering; STL takes the corners from the piece itself."""
        try:
            if self.kind == "stl":
                records = export._StlRecords(len(piece_faces), export._F4)
                export._write(self._main, records.fill(piece_verts, piece_faces))
            else:
                export._write_as(self._main, new_verts, export._F4)
                self._write_faces(faces)
        except OSError as e:
            self.abort()
            raise OutputError(f"cannot write {self.path}: {e.strerror or e}; nothing was "
                              "written") from None
        if len(new_verts):
            self.low = np.minimum(self.low, new_verts.min(axis=0))
            self.high = np.maximum(self.high, new_verts.max(axis=0))
        self.vertices += len(new_verts)
        self.triangles += len(faces)

    def _write_faces(self, faces: np.ndarray):
        if self.kind == "ply":
            records = np.empty(len(faces), export._PLY_FACE)
            records["count"] = 3
            records["indices"] = faces
            export._write(self._faces, records)
        else:
            export._write_as(self._faces, export._as_unsigned(np.ascontiguousarray(faces)),
                             export._U4)

    def finish(self, before_rename=None) -> Path:
        """Headers, faces appended, fsync; then before_rename() (which may refuse) and the
        rename over the target."""
        try:
            if self.vertices + self.triangles > 2 ** 32 - 1:
                raise UsageError(f"{self.vertices} vertices and {self.triangles} triangles do "
                                 "not fit 32-bit counts")
            if self._faces is not None:
                self._faces.flush()
                self._faces.seek(0)
                shutil.copyfileobj(self._faces, self._main, 16 << 20)
            self._main.seek(0)
            self._main.write(self._header())
            self._main.flush()
            os.fsync(self._main.fileno())
            if before_rename is not None:
                before_rename()
            os.chmod(self._main.temp_name, 0o644)
            os.replace(self._main.temp_name, self.path)
        except BaseException as e:
            self.abort()
            if isinstance(e, OSError):
                raise OutputError(f"cannot write {self.path}: {e.strerror or e}; nothing was "
                                  "written") from None
            raise
        self._close(remove_main=False)
        return self.path

    def _header(self) -> bytes:
        if self.kind == "stl":
            return (b"binary STL written by sdfmesh".ljust(80, b"\0")
                    + struct.pack("<I", self.triangles))
        if self.kind == "ply":
            core = export._ply_header(self.vertices, self.triangles)
            end = b"end_header\n"
            body = core[: -len(end)]
            pad = PLY_HEADER_ROOM - len(core) - len(b"comment \n")
            return body + b"comment " + b" " * pad + b"\n" + end
        doc = export._gltf_json(self.vertices, self.triangles, [float(v) for v in self.low],
                                [float(v) for v in self.high])
        text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
        text = text.ljust(GLB_JSON_ROOM, b" ")  # spaces are the JSON chunk's own padding
        binary = 12 * (self.vertices + self.triangles)
        total = 12 + 8 + len(text) + 8 + binary
        if total > 2 ** 32 - 1:
            raise UsageError(f"the mesh needs {total} bytes, more than a GLB file can hold")
        return (struct.pack("<III", export._GLB_MAGIC, 2, total)
                + struct.pack("<II", len(text), export._GLB_JSON) + text
                + struct.pack("<II", binary, export._GLB_BIN))

    def abort(self):
        """Remove the temporary files: the target is left as it was."""
        self._close(remove_main=True)

    def _close(self, remove_main: bool):
        for handle, remove in ((self._main, remove_main), (self._faces, True)):
            if handle is None or handle.closed:
                continue
            handle.close()
            if remove:
                try:
                    os.unlink(handle.temp_name)
                except FileNotFoundError:
                    pass
