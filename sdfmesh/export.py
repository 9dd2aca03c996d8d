"""Writing meshes by file suffix with trimesh, atomically.

The mesh is written to a temporary file beside the target and renamed over it
only when complete, so an interrupted or failed write never leaves a partial
file and never destroys an existing one.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import OutputError, UsageError

FORMATS = {".stl": "stl", ".glb": "glb", ".gltf": "gltf", ".obj": "obj", ".ply": "ply",
           ".3mf": "3mf"}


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


def atomic_write(path: str | os.PathLike, write) -> Path:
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


def write_mesh(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray) -> Path:
    path = check_output_path(path)
    file_type = FORMATS[path.suffix.lower()]
    mesh = to_trimesh(verts, faces)
    if file_type == "gltf":
        # One self-contained file: buffers embedded as base64.
        files = mesh.export(file_type="gltf", embed_buffers=True)  # {name: bytes}, one entry
        (payload,) = files.values()
        return atomic_write(path, lambda f: f.write(payload))
    return atomic_write(path, lambda f: mesh.export(file_obj=f, file_type=file_type))


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))
