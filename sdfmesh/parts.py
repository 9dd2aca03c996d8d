"""A mesh's connected parts: labels, the volume each encloses, and dropping small ones."""

from __future__ import annotations

import numpy as np

from .geometry import face_cross_chunks


def drop_unused_vertices(verts: np.ndarray, faces: np.ndarray):
    used = np.zeros(len(verts), dtype=bool)
    used[faces.ravel()] = True
    if used.all():
        return verts, faces
    remap = np.cumsum(used) - 1
    return verts[used], remap[faces]


def component_labels(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Connected parts of a mesh: their count and a label per face."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    start = faces.ravel()
    end = np.roll(faces, -1, axis=1).ravel()
    graph = csr_matrix((np.ones(len(start), dtype=np.int8), (start, end)),
                       shape=(n_vertices, n_vertices))
    count, labels = connected_components(graph, directed=False)
    return count, labels[faces[:, 0]]


def volumes_by_label(verts, faces, face_label, count: int, centre=None, chunk: int = 1 << 20):
    """The volume each labelled part encloses, summed in float64 a chunk of faces at a
    time, about `centre` (which keeps the sums well conditioned far from the origin)."""
    centre = np.zeros(3) if centre is None else np.asarray(centre, dtype=np.float64)
    volumes = np.zeros(count)
    for s, a, cross in face_cross_chunks(verts, faces, chunk, centre):
        volumes += np.bincount(face_label[s:s + len(a)], minlength=count,
                               weights=np.einsum("ij,ij->i", a, cross) / 6.0)
    return volumes


def _part_volumes(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A part label per face, and the volume each part encloses."""
    count, face_label = component_labels(faces, len(verts))
    return face_label, volumes_by_label(verts, faces, face_label, count)


def component_volumes(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Enclosed volume of each connected part, largest first."""
    _, volumes = _part_volumes(verts, faces)
    return np.sort(volumes[volumes != 0])[::-1]


def remove_small_parts(verts, faces, min_volume: float):
    """Drop connected parts that enclose less than min_volume (sampling specks at sharp tips)."""
    face_label, volumes = _part_volumes(verts, faces)
    keep = volumes[face_label] >= min_volume
    removed = int(np.sum(volumes < min_volume))
    verts, faces = drop_unused_vertices(verts, faces[keep])
    return verts, faces, removed
