"""Sphere against sphere, in NumPy: the touching pairs, and the impulses that part them.

Pairs are found on a uniform grid whose cell is the largest diameter, sorted by cell.
Each touching pair that approaches gets an impulse along the centre line, equal and
opposite, and each overlapping pair is pushed apart, mass-weighted, so the centre of
mass does not move.  Why this never adds energy is in sdfmesh/simulate.py's notes.
"""

from __future__ import annotations

import numpy as np

from .balls import Balls

# Half of the 27 neighbouring cells: each pair of cells is visited from one side only.
_HALF_NEIGHBOURS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                             if (a, b, c) > (0, 0, 0)], dtype=np.int64)
# Cells are keyed by x + y K + z K^2: unique while |cell| < K / 2.  Further out the int64
# arithmetic wraps and two cells may share a key; that only adds candidate pairs, which the
# distance test drops, and duplicates, which are then removed.
_KEY_BASE = np.int64(1 << 21)
_CELL_LIMIT = float(1 << 40)


def _cell_key(cells: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        return cells[:, 0] + _KEY_BASE * (cells[:, 1] + _KEY_BASE * cells[:, 2])


def touching_pairs(position: np.ndarray, radius: np.ndarray, reach: float = 0.0):
    """Pairs (i, j), i < j, whose surfaces are closer than `reach`; found on a uniform grid
    whose cell is the largest diameter plus `reach`, with the spheres sorted by cell."""
    n = len(position)
    size = 2 * float(radius.max()) + reach
    cells = np.floor(np.clip(position / size, -_CELL_LIMIT, _CELL_LIMIT)).astype(np.int64)
    keys = _cell_key(cells)
    order = np.argsort(keys, kind="stable")
    cells, sorted_keys = cells[order], keys[order]   # work in cell order: lookups stay local
    same_a, same_b = _same_cell_pairs(sorted_keys)
    found_i, found_j = [same_a], [same_b]
    for offset in _HALF_NEIGHBOURS:
        a, b = _pairs_towards(cells + offset, sorted_keys)
        found_i.append(a)
        found_j.append(b)
    i, j = np.concatenate(found_i), np.concatenate(found_j)
    i, j = order[i], order[j]
    i, j = np.minimum(i, j), np.maximum(i, j)
    if np.abs(cells).max(initial=0) >= _KEY_BASE // 2:
        pair = np.unique(i * n + j)
        i, j = pair // n, pair % n
    gap = np.linalg.norm(position[j] - position[i], axis=1) - radius[i] - radius[j]
    close = (gap < reach) & (i != j)
    return i[close], j[close]


def _same_cell_pairs(sorted_keys: np.ndarray):
    """(a, b), a < b, indices into the sorted order, of spheres that share a cell key."""
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    counts = np.diff(np.r_[starts, len(sorted_keys)])
    a_list, b_list = [], []
    for gap in range(1, int(counts.max(initial=1))):
        # Every sphere paired with the one `gap` places later in the same cell.
        a = np.arange(len(sorted_keys) - gap)
        same = sorted_keys[a] == sorted_keys[a + gap]
        a_list.append(a[same])
        b_list.append(a[same] + gap)
    if not a_list:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(a_list), np.concatenate(b_list)


def _pairs_towards(neighbour_cells: np.ndarray, sorted_keys: np.ndarray):
    """(a, b): sphere a (sorted index) with every sphere b in the cell neighbour_cells[a]."""
    wanted = _cell_key(neighbour_cells)
    start = np.searchsorted(sorted_keys, wanted, "left")
    count = np.searchsorted(sorted_keys, wanted, "right") - start
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    a = np.repeat(np.arange(len(sorted_keys)), count)
    first = np.repeat(np.cumsum(count) - count, count)
    return a, np.repeat(start, count) + np.arange(total) - first


def resting_speed(gravity, dt: float) -> float:
    """Impacts slower than this (what gravity adds in two steps) do not bounce: resting
    spheres pressed together or onto the floor would otherwise jitter for ever."""
    return 2 * float(np.linalg.norm(gravity)) * dt


def collide_balls(balls: Balls, restitution: float, reach: float = 0.0,
                  gravity=(0.0, 0.0, 0.0), dt: float = 0.0, walls: np.ndarray | None = None,
                  iterations: int = 8) -> int:
    """Impulses and separation between touching spheres, in place; returns the pair count.

    1. Pairs closing faster than resting_speed bounce (one pass, with restitution).
    2. The contacts are then solved `iterations` times (Jacobi) on the velocities the step
       will end with (v + g dt), against each other and against `walls` (N, 3): the unit
       normal of the scene surface each sphere touches, or 0.  A stack needs this: its
       spheres must end the step still, not sink into one another or into the floor.
    3. Overlaps are pushed apart, mass-weighted, but never into a wall.
    """
    i, j = touching_pairs(balls.position, balls.radius, reach)
    if len(i) == 0:
        return 0
    walls = np.zeros_like(balls.position) if walls is None else walls
    n = len(balls.position)
    _pair_impulses(balls.velocity, balls, i, j, restitution, resting_speed(gravity, dt))
    gravity_dt = np.asarray(gravity, dtype=np.float64) * dt
    ending = balls.velocity + gravity_dt
    for _ in range(iterations):
        resolved = _pair_impulses(ending, balls, i, j, 0.0, 0.0)
        _stop_at_walls(ending, walls)
        if not resolved:
            break
    balls.velocity[:] = ending - gravity_dt
    for _ in range(iterations):
        if not _separate(balls, i, j, walls, n):
            break
    return len(i)


def _pair_impulses(v, balls: Balls, i, j, restitution: float, faster_than: float) -> bool:
    """One Jacobi pass of impulses on velocities v for pairs closing faster than
    `faster_than`; False when no pair was closing."""
    m = balls.mass
    normal, _ = _unit_centre_lines(balls.position[j] - balls.position[i])
    inv_i, inv_j = 1 / m[i], 1 / m[j]
    closing = np.sum((v[j] - v[i]) * normal, axis=1)
    acting = closing < -faster_than
    if not acting.any():
        return False
    impulse = np.where(acting, -(1 + restitution) * closing / (inv_i + inv_j), 0.0)
    impulse *= _shared_scale(i, j, acting, len(m))
    _scatter_add(v, i, -(impulse * inv_i)[:, None] * normal)
    _scatter_add(v, j, (impulse * inv_j)[:, None] * normal)
    return True


def _stop_at_walls(v, walls):
    """Remove velocity into the wall each sphere touches (the floor holds it up)."""
    into = np.minimum(np.sum(v * walls, axis=1), 0.0)
    v -= into[:, None] * walls


def _separate(balls: Balls, i, j, walls, n) -> bool:
    """One pass pushing overlapping pairs apart; a sphere pressed against a wall stays and
    the other one moves.  False when nothing overlaps."""
    p, r, m = balls.position, balls.radius, balls.mass
    normal, dist = _unit_centre_lines(p[j] - p[i])
    overlap = np.maximum(r[i] + r[j] - dist, 0.0)
    overlapping = overlap > 1e-9 * r[i]
    if not overlapping.any():
        return False
    overlap *= _shared_scale(i, j, overlapping, n)
    inv_i, inv_j = 1 / m[i], 1 / m[j]
    held_i = np.sum(walls[i] * normal, axis=1) > 0  # moving i by -normal would go into its wall
    held_j = np.sum(walls[j] * normal, axis=1) < 0
    inv_i = np.where(held_i & ~held_j, 0.0, inv_i)
    inv_j = np.where(held_j & ~held_i, 0.0, inv_j)
    share_i = inv_i / (inv_i + inv_j)  # the lighter sphere moves further
    _scatter_add(p, i, -(overlap * share_i)[:, None] * normal)
    _scatter_add(p, j, (overlap * (1 - share_i))[:, None] * normal)
    return True


def _unit_centre_lines(d: np.ndarray):
    dist = np.linalg.norm(d, axis=1)
    same = dist == 0  # concentric spheres: separate them along y
    normal = np.where(same[:, None], [0.0, 1.0, 0.0], d / np.where(same, 1.0, dist)[:, None])
    return normal, dist


def _shared_scale(i, j, acting, n):
    """1 / the larger number of acting pairs either sphere is in: keeps simultaneous
    impulses from adding energy (see the module notes)."""
    count = np.bincount(i[acting], minlength=n) + np.bincount(j[acting], minlength=n)
    return 1.0 / np.maximum(np.maximum(count[i], count[j]), 1)


def _scatter_add(target: np.ndarray, index: np.ndarray, values: np.ndarray):
    for axis in range(target.shape[1]):
        target[:, axis] += np.bincount(index, weights=values[:, axis], minlength=len(target))
