"""Refine a sharp mesh where its faces stand off the surface (--refine).

One vertex per cell cannot follow a surface that bends within a cell: a groove
whose radius is under two voxels, a rounded edge, a fillet.  There the chords
between the cells' vertices stand a tenth of a voxel or more off f = 0, while
flat faces and the creases that --sharp recovers are exact.

This pass splits each edge whose midpoint is farther than a threshold from the
surface, moves the new vertex onto f = 0 (Newton steps along the gradient), and
splits each face by the pattern of its split edges (one, two or three).  Every
edge is split for both of its faces, so the mesh stays closed and manifold with
the same genus; a vertex that is itself off the surface is moved onto it too.
This repeats for a few rounds, each halving the edges that are still off.

Nothing may fold.  A move that would turn a face more than 78 degrees from the
face it came from, or make a face pass through another, is halved, then
quartered, then taken back: the new vertex stays on the edge it split, where
it changes nothing.  So refining can leave a place as it was, never worse; the
report counts what it left (a sheet of material thinner than a voxel, which the
grid never saw, is one such place).

Creases the grid cut off.  Where a vertex's neighbours lie on two sheets whose
normals are over 30 degrees apart (the tip of a wedge thinner than a voxel,
which the grid saw as a chamfer), the vertex goes where their tangent planes
meet, if that point is on f = 0: along the gradient it would land on one sheet
and fold the faces that reach the other.  A face that a crease point puts onto
the other sheet turns past the face it came from; it may, if it then lies on
f = 0 facing as the surface does.  A crease move refused is tried along the
gradient instead; each round's moves get three tries, each after the others
were made; no move may flatten a face (zero-area once written in float32).

Only faces near the ones that are off are touched (a band two vertex rings
wide, whose outer edges are never split), so a flat sponge of millions of faces
costs one evaluation per face and is given back unchanged.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from .geometry import face_cross, gradient, project_to_surface, triangle_cross
from .simplify import FOLD_DOT, _twins

ROUNDS = 4          # each round halves the edges still off: a voxel edge becomes 1/16 at most
SHORTEST = 1 / 16   # voxels: edges this short are never split again
CHUNK = 1 << 20     # faces whose centroids are measured at once
MOST_CELLS = 64     # a face's box in more cells of the crossing search than this is wide
GROWTH = 2.0        # the refined mesh has at most this many times the faces it started with
ROUND_GROWTH = 0.6  # and one round adds at most this share of them (more: detail the grid
                    # never saw, nearly everywhere, as on a Mandelbulb, not a tight rounding)
HALVINGS = 2        # a move that turns a face or makes faces cross: half, a quarter, none
MIN_TURN_COSINE = 0.2  # a face may turn up to 78 degrees from the face it came from
CREASE_COSINE = np.cos(np.radians(30.0))  # neighbours' normals this far apart: two sheets
ON_SHEET_COSINE = 0.9  # a face on f = 0 within 26 degrees of the surface's normal lies on it
MIN_HEIGHT = 1e-5   # voxels: a moved face lower than this over its longest edge is refused
CLEARANCE = 1e-4    # voxels: no moved vertex comes nearer than this to a face it is not on
FOLD_COSINE = FOLD_DOT  # neighbours' normals more than 172 degrees apart: folded (as simplify)
SETTLE_PASSES = 3   # tries for the moves of a round, each after the others' moves are made


@dataclass
class Refined:
    vertices: np.ndarray
    faces: np.ndarray
    info: dict = field(default_factory=dict)


def refine(verts: np.ndarray, faces: np.ndarray, sdf, lipschitz: float, voxel: float,
           threshold: float) -> Refined:
    """Split the faces of (verts, faces) that stand more than `threshold` (scene units)
    off f = 0, where sdf(points (N, 3) float64) -> f (N,)."""
    surface = _Surface(sdf, lipschitz, voxel)
    info = {"threshold_voxels": threshold / voxel, "faces_before": int(len(faces)),
            "faces_off": 0, "rounds": 0, "edges_split": 0, "vertices_moved": 0,
            "crease_targets": 0, "moves_taken_back": 0, "moves_undone_for_crossings": 0,
            "stopped_by_growth": False, "edges_still_off": 0, "vertices_still_off": 0,
            # the band's edges, at their midpoints: new vertices sit on edges that were off
            # (the report's max_vertex_error can rise while the mesh comes nearer)
            "worst_midpoint_before_voxels": None, "worst_midpoint_after_voxels": None,
            "faces_after": int(len(faces)), "genus_before": None, "components_before": None}
    if not len(faces):
        return Refined(verts, faces, info)
    off = _faces_off(verts, faces, surface, threshold)
    info["faces_off"] = int(np.count_nonzero(off))
    if not info["faces_off"]:
        return Refined(verts, faces, info)  # as given: nothing to refine
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    band = _band(faces, off, len(verts))
    kept, work = faces[~band], faces[band]
    frozen = _boundary_keys(work, len(verts))  # shared with faces outside the band
    # what the band's faces could reach: vertices move a voxel a round at most
    near = _near_band(verts, kept, work, (ROUNDS + 2) * voxel)
    origin = _unit(face_cross(verts, work))  # each face's plane before refining
    budget = int(GROWTH * len(faces)) - len(kept)
    for _ in range(ROUNDS):
        step = _Round(verts, work, surface, threshold, frozen, near)
        if not info["rounds"]:
            info["worst_midpoint_before_voxels"] = step.worst / voxel
        if not step.any():
            break
        grown = step.faces_after()
        if grown > budget or grown - len(work) > ROUND_GROWTH * len(faces):
            info["stopped_by_growth"] = True
            break
        verts, work, origin = step.apply(origin, info)
        info["rounds"] += 1
    else:
        step = _Round(verts, work, surface, threshold, frozen, near)
    info["worst_midpoint_after_voxels"] = step.worst / voxel
    info["edges_still_off"] = int(np.count_nonzero(step.off))  # midpoints over the threshold
    info["vertices_still_off"] = int(len(step.move))
    out = np.vstack([kept, work]).astype(np.int32)
    info["faces_after"] = int(len(out))
    return Refined(verts, out, info)


class _Surface:
    """Distances to f = 0 (|f| / L) and projections onto it."""

    def __init__(self, sdf, lipschitz, voxel):
        self.sdf, self.lipschitz, self.voxel = sdf, lipschitz, voxel

    def distance(self, p):
        return np.abs(self.sdf(p)) / self.lipschitz

    def project(self, p):
        return project_to_surface(self.sdf, p, steps=4, eps=1e-3 * self.voxel,
                                  max_move=self.voxel)


def _faces_off(verts, faces, surface, threshold) -> np.ndarray:
    """Faces whose centroid is over half the threshold off, or with a vertex over it."""
    vertex_off = surface.distance(verts) > threshold
    off = vertex_off[faces].any(axis=1)
    for start in range(0, len(faces), CHUNK):  # in chunks: the centroids of 12 M faces take 0.4 GB
        rows = faces[start:start + CHUNK]
        centroid = (verts[rows[:, 0]] + verts[rows[:, 1]] + verts[rows[:, 2]]) / 3
        off[start:start + CHUNK] |= surface.distance(centroid) > 0.5 * threshold
    return off


def _band(faces, off, n_vertices) -> np.ndarray:
    """The faces within two vertex rings of the faces that are off."""
    near = np.zeros(n_vertices, bool)
    near[faces[off].ravel()] = True
    for _ in range(2):
        touching = near[faces].any(axis=1)
        near[faces[touching].ravel()] = True
    return near[faces].any(axis=1)


def _near_band(verts, kept, band, reach) -> np.ndarray:
    """The faces of `kept` whose centroids lie within `reach` of a band face's centroid
    or somewhat farther (cells of `reach` and their neighbours): the only ones that the
    band's vertices, which move less than `reach` in all, can pass through."""
    def cells(rows):
        centroid = (verts[rows[:, 0]] + verts[rows[:, 1]] + verts[rows[:, 2]]) / 3
        return np.floor(centroid / reach).astype(np.int64)

    band_cells = cells(band)
    low = band_cells.min(axis=0) - 1
    size = band_cells.max(axis=0) + 2 - low
    shifts = np.array(list(np.ndindex(3, 3, 3))) - 1  # a cell and its 26 neighbours
    reached = np.unique(np.concatenate([_packed(band_cells + shift, low, size)
                                        for shift in shifts]))
    kept_cells = cells(kept)
    inside = np.all((kept_cells >= low) & (kept_cells < low + size), axis=1)
    near = np.zeros(len(kept), bool)
    near[inside] = np.isin(_packed(kept_cells[inside], low, size), reached)
    return kept[near]


def _edge_keys(faces, n_vertices) -> np.ndarray:
    """(F, 3) int64: edge k of each face, (v_k, v_k+1), as one number, either direction."""
    a, b = faces, np.roll(faces, -1, axis=1)
    return np.minimum(a, b) * n_vertices + np.maximum(a, b)


def _boundary_keys(faces, n_vertices) -> tuple[np.ndarray, int]:
    keys, counts = np.unique(_edge_keys(faces, n_vertices), return_counts=True)
    return keys[counts == 1], n_vertices


class _Round:
    """One round: which edges split and which vertices move, and the faces after."""

    def __init__(self, verts, faces, surface, threshold, frozen, near):
        self.verts, self.faces, self.surface, self.near = verts, faces, surface, near
        self.threshold = threshold
        frozen_keys, frozen_n = frozen
        n = len(verts)
        keys = _edge_keys(faces, n)
        self.edges, self.edge_of = np.unique(keys, return_inverse=True)
        self.edge_of = self.edge_of.reshape(-1, 3)
        a, b = self.edges // n, self.edges % n
        self.mid = 0.5 * (verts[a] + verts[b])
        length = np.linalg.norm(verts[a] - verts[b], axis=1)
        frozen_here = np.isin(_rekey(self.edges, n, frozen_n), frozen_keys)
        distance = surface.distance(self.mid)
        self.worst = float(distance.max()) if len(distance) else 0.0
        self.off = distance > threshold
        self.split = self.off & ~frozen_here & (length > SHORTEST * surface.voxel)
        used = np.unique(faces)
        on_border = np.zeros(n, bool)
        on_border[np.concatenate([a[frozen_here], b[frozen_here]])] = True
        vertex_off = np.zeros(n, bool)
        vertex_off[used] = surface.distance(verts[used]) > threshold
        self.move = np.flatnonzero(vertex_off & ~on_border)

    def any(self) -> bool:
        return bool(self.split.any() or len(self.move))

    def faces_after(self) -> int:
        count = self.split[self.edge_of].sum(axis=1)
        return int(len(self.faces) + count.sum())  # 1, 2 or 3 splits: 2, 3 or 4 faces

    def apply(self, origin, info):
        n = len(self.verts)
        split_ids = np.flatnonzero(self.split)
        new_id = np.full(len(self.edges), -1, np.int64)
        new_id[split_ids] = n + np.arange(len(split_ids))
        start = np.vstack([self.verts, self.mid[split_ids]])
        moving = np.concatenate([self.move, n + np.arange(len(split_ids))])
        faces, parent = _split_faces(self.faces, new_id[self.edge_of], start)
        origin = origin[parent]
        target = start.copy()
        plain = start.copy()
        target[moving], found, plain[moving] = self._targets(start, faces, moving, info)
        creased = np.zeros(len(start), bool)  # vertices bound for a crease
        creased[moving[found]] = True
        verts, turned, crossed = self._tries(start, target, plain, creased, faces, origin,
                                             moving)
        info["moves_taken_back"] += turned  # refused in the last try: for good
        info["moves_undone_for_crossings"] += crossed
        info["edges_split"] += int(len(split_ids))
        info["vertices_moved"] += int(np.any(verts[self.move] != start[self.move], axis=1).sum())
        return verts, faces, origin

    def _tries(self, start, target, plain, creased, faces, origin, moving):
        """The moves settled up to SETTLE_PASSES times, each try after the others' moves
        are made; a crease point refused in the first goes along the gradient after it."""
        verts, turned, crossed = start, 0, 0
        for attempt in range(SETTLE_PASSES):
            left = np.linalg.norm(verts[moving] - target[moving], axis=1)
            short = moving[left > 1e-9 * self.surface.voxel]
            if not len(short):
                break
            verts, turned, crossed = _settle(verts, target, faces, origin, self.near, short,
                                             self.surface, self.threshold, creased)
            if attempt == 0:
                stuck = moving[creased[moving] & np.all(verts[moving] == start[moving], axis=1)]
                target[stuck] = plain[stuck]
                creased[stuck] = False
        return verts, turned, crossed

    def _targets(self, verts, faces, moving, info):
        """Where each moving vertex goes: onto the crease where two of its neighbours'
        sheets meet, if there is one, else along the gradient."""
        plain = self._onto_surface(verts[moving])
        crease, found = _crease_points(verts, faces, moving, self.surface, self.threshold)
        target = np.where(found[:, None], crease, plain)
        info["crease_targets"] += int(np.count_nonzero(found))
        return target, found, plain

    def _onto_surface(self, p):
        """Projected onto f = 0 (Newton steps along the gradient); a point whose steps did
        not bring it nearer (they can go back and forth across a crease) stays put."""
        q = self.surface.project(p)
        nearer = self.surface.distance(q) < self.surface.distance(p)  # False where NaN
        stay = ~(nearer & np.isfinite(q).all(axis=1))
        q[stay] = p[stay]
        return q


def _crease_points(verts, faces, ids, surface, threshold):
    """For each vertex of `ids`, the point nearest it where the tangent planes of two of
    its neighbours meet, if they lie on f = 0 with normals more than 30 degrees apart:
    the crease of two sheets, such as the tip of a thin wedge that the grid cut off.
    Projecting along the gradient would put such a vertex on one sheet, folding the
    faces that reach the other.  Found where that point is on f = 0 (within half the
    threshold) and within a voxel: (len(ids), 3) points and a mask."""
    n = len(verts)
    u, w = _neighbours(faces, ids, n)
    found = np.zeros(len(ids), bool)
    points = verts[ids].copy()
    if not len(u):
        return points, found
    near = np.unique(w)
    on = np.zeros(n, bool)
    on[near] = surface.distance(verts[near]) < threshold
    u, w = u[on[w]], w[on[w]]
    if not len(u):
        return points, found
    normal = np.zeros((n, 3))
    sheet = np.unique(w)
    normal[sheet] = _unit(gradient(surface.sdf, verts[sheet], 1e-3 * surface.voxel))
    order = np.lexsort((np.linalg.norm(verts[w] - verts[u], axis=1), u))
    u, w = u[order], w[order]
    first = _firsts(u)  # each vertex's nearest neighbour on f = 0
    one = np.full(n, -1, np.int64)
    one[u[first]] = w[first]
    apart = np.einsum("ij,ij->i", normal[w], normal[one[u]]) < CREASE_COSINE
    u2, w2 = u[apart], w[apart]
    second = _firsts(u2)  # ... and its nearest on another sheet
    two = np.full(n, -1, np.int64)
    two[u2[second]] = w2[second]
    has = two[ids] >= 0
    rows = np.flatnonzero(has)
    at = ids[rows]
    point = _planes_meet(verts[at], verts[one[at]], normal[one[at]], verts[two[at]],
                         normal[two[at]])
    good = ((np.linalg.norm(point - verts[at], axis=1) <= surface.voxel)
            & (surface.distance(point) < 0.5 * threshold))  # False where NaN
    points[rows[good]] = point[good]
    found[rows[good]] = True
    return points, found


def _neighbours(faces, ids, n) -> tuple[np.ndarray, np.ndarray]:
    """(vertex of ids, its neighbour) pairs: every edge of `faces` at a vertex of ids."""
    asked = np.zeros(n, bool)
    asked[ids] = True
    after = np.roll(faces, -1, axis=1)
    ring = np.unique(np.r_[(faces * n + after).ravel(), (after * n + faces).ravel()])
    u, w = ring // n, ring % n
    keep = asked[u] & (u != w)
    return u[keep], w[keep]


def _firsts(keys) -> np.ndarray:
    """In sorted keys, where each run of equal keys starts."""
    return np.r_[True, keys[1:] != keys[:-1]][:len(keys)]


def _planes_meet(start, p1, n1, p2, n2):
    """The point nearest `start` on both planes (p1, unit n1) and (p2, unit n2)."""
    c = np.einsum("ij,ij->i", n1, n2)
    e1 = np.einsum("ij,ij->i", n1, p1 - start)
    e2 = np.einsum("ij,ij->i", n2, p2 - start)
    det = 1 - c * c  # over 1/4: the normals are more than 30 degrees apart
    a, b = (e1 - c * e2) / det, (e2 - c * e1) / det
    return start + a[:, None] * n1 + b[:, None] * n2


def _rekey(keys, n_now, n_then):
    """Edge keys made with n_now vertices, written as they were with n_then (the band's
    vertices keep their numbers; new ones come after them, so no old edge's key is lost)."""
    lo, hi = keys // n_now, keys % n_now
    return np.where(hi < n_then, lo * n_then + hi, -1)


def _split_faces(faces, mid, verts) -> tuple[np.ndarray, np.ndarray]:
    """Each face split by the pattern of its split edges; mid[f, k] is the new vertex on
    edge k (v_k, v_k+1) of face f, or -1.  Returns the faces (counter-clockwise order
    kept) and the face each came from."""
    count = (mid >= 0).sum(axis=1)
    whole = np.flatnonzero(count == 0)
    out, parent = [faces[whole]], [whole]

    def add(rows, *children):
        for child in children:
            out.append(np.stack(child, axis=1))
            parent.append(rows)

    one = np.flatnonzero(count == 1)  # turned so that the split is on edge 0 (a, b)
    k = np.argmax(mid[one] >= 0, axis=1)
    a, b, c = faces[one[:, None], (k[:, None] + np.arange(3)) % 3].T
    m = mid[one, k]
    add(one, (a, m, c), (m, b, c))
    two = np.flatnonzero(count == 2)  # turned so that edge 2 (c, a) is the one left whole
    turn = (np.argmax(mid[two] < 0, axis=1)[:, None] + 1 + np.arange(3)) % 3
    a, b, c = faces[two[:, None], turn].T
    m0, m1 = mid[two[:, None], turn[:, :2]].T
    short = (np.linalg.norm(verts[a] - verts[m1], axis=1)
             <= np.linalg.norm(verts[m0] - verts[c], axis=1))  # the quad's shorter diagonal
    add(two, (m0, b, m1))
    add(two[short], (a[short], m0[short], m1[short]), (a[short], m1[short], c[short]))
    add(two[~short], (a[~short], m0[~short], c[~short]), (m0[~short], m1[~short], c[~short]))
    three = np.flatnonzero(count == 3)
    a, b, c = faces[three].T
    m0, m1, m2 = mid[three].T
    add(three, (a, m0, m2), (m0, b, m1), (m2, m1, c), (m0, m1, m2))
    return np.vstack(out), np.concatenate(parent)


def _settle(start, target, faces, origin, near, moving, surface=None, threshold=0.0,
            creased=None):
    """Vertices moved from `start` toward `target`, as far as no face turns more than
    acos(MIN_TURN_COSINE) from the plane of the face it came from (`origin`, unit
    normals of the mesh before refining; a face of a vertex in `creased` may, if it
    ends on the surface's sheet, see _on_sheet), no face flattens (_flat) or folds
    onto a neighbour (_folded), and no face passes through another (of `faces`, or of
    the unchanged faces `near` them).  The vertices of a face that would make half
    their move, then a quarter, then none, until no face does: at its start
    a vertex lies on the face it split, or where it was before this round, so the mesh
    at the start is that of the round before, which was sound.  Returns the vertices
    and how many made no move for a turn and for a crossing.  With `surface`, a vertex
    that part of its move would leave farther from f = 0 than its start makes none."""
    min_height = MIN_HEIGHT * surface.voxel if surface is not None else 0.0
    clearance = CLEARANCE * surface.voxel if surface is not None else 0.0
    share = np.zeros(len(start))  # how much of its move each vertex makes
    share[moving] = 1.0
    every, row = _within_reach(start, target, np.vstack([faces, near]), share > 0, len(faces))
    twin = _twins(every, len(start))  # the half-edge across each, -1 outside `every`
    given_up = {"turn": 0, "crossing": 0}
    changed = share > 0  # faces without a changed vertex are as they were when last checked
    for attempt in itertools.count():
        verts = start + share[:, None] * (target - start)
        touched = np.flatnonzero(changed[faces].any(axis=1))
        normal = face_cross(verts, faces[touched])
        refused = _turned(normal, origin[touched])
        if creased is not None:  # a crease point may put a face onto the other sheet
            excused = np.flatnonzero(refused & creased[faces[touched]].any(axis=1))
            refused[excused] = ~_on_sheet(verts, faces[touched[excused]], normal[excused],
                                          surface, threshold)
        refused |= (_flat(verts, faces[touched], normal, min_height)
                    | _folded(verts, every, row[touched], normal, twin))
        turned = touched[refused]
        crossing = crossing_faces(verts, every, row[touched], clearance)
        if not len(turned) and not len(crossing):
            return verts, given_up["turn"], given_up["crossing"]
        for_turn = np.zeros(len(start), bool)
        for_turn[faces[turned].ravel()] = True
        for_crossing = np.zeros(len(start), bool)
        for_crossing[every[crossing].ravel()] = True
        undo = (for_turn | for_crossing) & (share > 0)
        if attempt >= HALVINGS:
            given_up["turn"] += int(np.count_nonzero(undo & for_turn))
            given_up["crossing"] += int(np.count_nonzero(undo & ~for_turn))
        share[undo] = 0.5 * share[undo] if attempt < HALVINGS else 0.0
        if surface is not None:  # a part of a move is no use if it leads away
            partial = np.flatnonzero(undo & (share > 0))
            middle = start[partial] + share[partial, None] * (target[partial] - start[partial])
            away = ~(surface.distance(middle) <= surface.distance(start[partial]))  # or NaN
            share[partial[away]] = 0.0
        changed = undo


def _within_reach(start, target, every, moving, n_band):
    """The faces of `every` that a moving vertex's faces could meet on the way from start
    to target (a face's box at any share of its moves lies in the box of its corners'
    starts and targets), and the row there of each of the first n_band faces (-1: not
    kept, and then none of its vertices moves)."""
    low = np.minimum(start, target)[every].min(axis=1)
    high = np.maximum(start, target)[every].max(axis=1)
    moves = np.flatnonzero(moving[every].any(axis=1))
    keep = np.zeros(len(every), bool)
    if len(moves):
        size = float(np.quantile((high - low).max(axis=1), 0.9))
        keep = _near_asked(low, high, moves, 4 * max(size, 1e-300))
    row = np.cumsum(keep) - 1
    return every[keep], np.where(keep, row, -1)[:n_band]


def _turned(normal, origin) -> np.ndarray:
    """Faces (their cross products) turned past the limit from their origin's plane."""
    return np.einsum("ij,ij->i", normal, origin) < MIN_TURN_COSINE * np.linalg.norm(normal, axis=1)


def _on_sheet(verts, faces, normal, surface, threshold) -> np.ndarray:
    """Faces that lie on f = 0 (corners and centroid within `threshold`) and face as the
    surface does there (within acos(ON_SHEET_COSINE) of its normal at the centroid).
    A face that a crease point puts onto the other sheet turns past the face it came
    from, and is right."""
    if not len(faces):
        return np.zeros(0, bool)
    corners = verts[faces]
    centroid = corners.mean(axis=1)
    on = ((surface.distance(centroid) < threshold)
          & (surface.distance(corners.reshape(-1, 3)) < threshold).reshape(-1, 3).all(axis=1))
    along = _unit(gradient(surface.sdf, centroid, 1e-3 * surface.voxel))
    lies = (np.einsum("ij,ij->i", normal, along)
            >= ON_SHEET_COSINE * np.linalg.norm(normal, axis=1))
    return on & lies  # NaN: not on it


def _folded(verts, faces, rows, normal, twin) -> np.ndarray:
    """Faces (rows of `faces`, their cross products `normal`) folded back onto a
    neighbour across an edge (twin: simplify's half-edge twins of `faces`): unit
    normals more than acos(-FOLD_COSINE) apart, the two nearly on top of each other."""
    across = twin.reshape(-1, 3)[rows]
    has = across >= 0
    beside = np.zeros((len(rows), 3, 3))
    beside[has] = _unit(face_cross(verts, faces[across[has] // 3]))
    return (has & (np.einsum("rj,rkj->rk", _unit(normal), beside) < FOLD_COSINE)).any(axis=1)


def _flat(verts, faces, normal, min_height) -> np.ndarray:
    """Faces no higher than min_height over their longest edge (or of no area at all):
    vertices that a move put on one line, which would be zero-area triangles once the
    mesh is written in float32."""
    corners = verts[faces]
    longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    double_area = np.linalg.norm(normal, axis=1)
    rounded = corners.astype(np.float32)  # as the mesh is written, and checked
    written = np.linalg.norm(triangle_cross(rounded[:, 0], rounded[:, 1], rounded[:, 2]), axis=1)
    return ~((double_area > min_height * longest) & (written > 0))  # NaN: flat


def _unit(v) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def crossing_faces(verts, faces, among, clearance=0.0) -> np.ndarray:
    """The faces of `among` (indices) that pass through another face or that another
    face passes through: an edge properly crossing the other's inside, the two sharing
    no vertex, judged on the vertices as written (float32).  With `clearance`, also a
    vertex closer than that to the inside of a face it is not a corner of."""
    if not len(among):
        return among
    x, y, z = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    low, high = np.minimum(np.minimum(x, y), z), np.maximum(np.maximum(x, y), z)
    first, second = _meeting_boxes(low - clearance, high + clearance, among)
    size = float((high - low).max())  # volumes under 1e-12 size^3 count as zero
    hit = np.zeros(len(first), bool)
    # As written (float32): faces that only graze as held can cross once rounded, and
    # faces that cross by less than the rounding are, as written, apart.
    at = verts.astype(np.float32).astype(np.float64)
    for one, other in ((first, second), (second, first)):
        tri = faces[other]
        corners = at[tri[:, 0]], at[tri[:, 1]], at[tri[:, 2]]
        normal = triangle_cross(*corners)
        for k in range(3):
            a, b = faces[one, k], faces[one, (k + 1) % 3]
            shares_a = (tri == a[:, None]).any(axis=1)
            apart = ~(shares_a | (tri == b[:, None]).any(axis=1))
            hit |= _edge_through(at[a], at[b], *corners, normal, size) & apart
            if clearance > 0:
                hit |= _touching(at[a], corners[0], normal, corners, clearance, size) & ~shares_a
    return np.unique(np.concatenate([first[hit], second[hit]]))


def _touching(p, x, normal, corners, clearance, size) -> np.ndarray:
    """Whether point p lies closer than `clearance` to the plane of the triangle with
    `corners` (x its first, `normal` its cross product), over its inside (its
    projection strictly within the three edges)."""
    tiny = 1e-12 * size ** 3
    height = np.einsum("ij,ij->i", normal, p - x)
    result = np.abs(height) < clearance * np.linalg.norm(normal, axis=1)
    rows = np.flatnonzero(result)
    p, normal = p[rows], normal[rows]
    x, y, z = (c[rows] for c in corners)
    s1 = np.einsum("ij,ij->i", triangle_cross(p, x, y), normal)
    s2 = np.einsum("ij,ij->i", triangle_cross(p, y, z), normal)
    s3 = np.einsum("ij,ij->i", triangle_cross(p, z, x), normal)
    result[rows] = (((s1 > tiny) & (s2 > tiny) & (s3 > tiny))
                    | ((s1 < -tiny) & (s2 < -tiny) & (s3 < -tiny)))
    return result


def _meeting_boxes(low, high, among) -> tuple[np.ndarray, np.ndarray]:
    """(face of `among`, other face) pairs whose boxes (low, high) meet.  Each box is
    entered in every cell of a uniform grid that it overlaps (cells as wide as nine
    boxes in ten, so a box is in a few); boxes that meet share a cell, and only boxes
    in a cell that holds one of `among` are compared."""
    asked = np.zeros(len(low), bool)
    asked[among] = True
    extent = (high - low).max(axis=1)
    scale = float((high.max(axis=0) - low.min(axis=0)).max()) if len(low) else 1.0
    size = max(float(np.quantile(extent, 0.9)) if len(low) else 0.0, 1e-9 * scale, 1e-300)
    first_cell = np.floor(low / size).astype(np.int64)
    span = np.floor(high / size).astype(np.int64) - first_cell + 1
    count = span.prod(axis=1)
    wide = np.flatnonzero(count > MOST_CELLS)  # rare: paired by their boxes alone
    count[wide] = 0
    count[~_near_asked(low, high, among, 4 * size)] = 0
    key, face = _cell_entries(first_cell, span, count)
    first, second = _pairs_in_cells(key, face, asked)
    meet = np.all((low[first] <= high[second]) & (low[second] <= high[first]), axis=1)
    wide_first, wide_second = _pairs_with_wide(low, high, asked, wide)
    return np.r_[first[meet], wide_first], np.r_[second[meet], wide_second]


def _packed(cells, origin, extent) -> np.ndarray:
    """Integer cells (N, 3) as one number each, in the box of cells from `origin` with
    `extent` cells along each axis."""
    c = cells - origin
    return (c[:, 0] * extent[1] + c[:, 1]) * extent[2] + c[:, 2]


def _box_cells(first_cell, span, count):
    """The cells of each face's box, `count` of them from `first_cell` over `span`
    (`count` is span's product, or 0 for a face left out): the face of each entry and
    its cell."""
    face = np.repeat(np.arange(len(count)), count)
    rank = np.arange(len(face)) - np.repeat(np.cumsum(count) - count, count)
    nx, ny = np.repeat(span[:, 0], count), np.repeat(span[:, 1], count)
    return face, first_cell[face] + np.stack([rank % nx, (rank // nx) % ny, rank // (nx * ny)],
                                             axis=1)


def _near_asked(low, high, among, coarse) -> np.ndarray:
    """Faces whose boxes share a cell of a coarse grid with a box of `among` (a cheap
    first cut: a box no wider than `coarse` touches at most 2 such cells along each axis,
    so its 8 corner cells are all of them; a wider one is kept)."""
    low_cell = np.floor(low / coarse).astype(np.int64)
    high_cell = np.floor(high / coarse).astype(np.int64)
    origin = low_cell.min(axis=0)
    extent = high_cell.max(axis=0) - origin + 1
    span = high_cell[among] - low_cell[among] + 1
    _, cells = _box_cells(low_cell[among], span, span.prod(axis=1))
    asked_cells = np.unique(_packed(cells, origin, extent))
    near = (high_cell - low_cell > 1).any(axis=1)
    for corner in np.ndindex(2, 2, 2):
        pick = np.where(np.array(corner, bool), high_cell, low_cell)
        near |= np.isin(_packed(pick, origin, extent), asked_cells)
    return near


def _cell_entries(first_cell, span, count):
    """One (cell key, face) entry per cell that each face's box overlaps, sorted by key."""
    face, cell = _box_cells(first_cell, span, count)
    if not len(face):
        return np.zeros(0, np.int64), face
    origin = cell.min(axis=0)
    key = _packed(cell, origin, cell.max(axis=0) - origin + 1)
    order = np.argsort(key, kind="stable")
    return key[order], face[order]


def _pairs_in_cells(key, face, asked):
    """Every pair of faces entered in one cell, in the cells that hold an asked face."""
    if not len(key):
        return face, face
    group_start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    group_size = np.diff(np.r_[group_start, len(key)])
    wanted = np.add.reduceat(asked[face].astype(np.int64), group_start) > 0
    entry = np.repeat(wanted, group_size)
    key, face = key[entry], face[entry]
    group_start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else group_start[:0]
    group_size = np.diff(np.r_[group_start, len(key)])
    position = np.arange(len(key))
    later = np.repeat(group_start + group_size, group_size) - position - 1  # after it, same cell
    first = np.repeat(position, later)
    second = first + 1 + (np.arange(len(first)) - np.repeat(np.cumsum(later) - later, later))
    first, second = face[first], face[second]
    keep = (asked[first] | asked[second]) & (first != second)
    return first[keep], second[keep]


def _pairs_with_wide(low, high, asked, wide):
    """(wide face, other face) pairs whose boxes meet, one of the two asked about."""
    first, second = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    chunk = max(1, (1 << 22) // max(1, len(low)))  # a chunk's comparisons: 4 M at most
    for start in range(0, len(wide), chunk):
        rows = wide[start:start + chunk]
        meet = np.all((low[rows, None] <= high[None]) & (low[None] <= high[rows, None]), axis=2)
        i, j = np.nonzero(meet)
        keep = (asked[rows[i]] | asked[j]) & (rows[i] != j)
        first.append(rows[i[keep]])
        second.append(j[keep])
    return np.concatenate(first), np.concatenate(second)


def _edge_through(p, q, x, y, z, normal, size) -> np.ndarray:
    """Whether segment p-q passes properly through triangle x-y-z (its cross product
    `normal`): signed volumes, p and q on either side of its plane, and the segment's
    line inside its three edges."""
    tiny = 1e-12 * size ** 3
    sp = np.einsum("ij,ij->i", normal, p - x)
    sq = np.einsum("ij,ij->i", normal, q - x)
    result = ((sp > tiny) & (sq < -tiny)) | ((sp < -tiny) & (sq > tiny))
    rows = np.flatnonzero(result)
    p, q, x, y, z = p[rows], q[rows], x[rows], y[rows], z[rows]
    d = q - p
    s1 = np.einsum("ij,ij->i", triangle_cross(p, x, y), d)
    s2 = np.einsum("ij,ij->i", triangle_cross(p, y, z), d)
    s3 = np.einsum("ij,ij->i", triangle_cross(p, z, x), d)
    inside = (((s1 > tiny) & (s2 > tiny) & (s3 > tiny))
              | ((s1 < -tiny) & (s2 < -tiny) & (s3 < -tiny)))
    result[rows] = inside
    return result
