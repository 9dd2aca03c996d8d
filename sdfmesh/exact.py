"""Exact distances for shapes whose SDF is only a bound, so that errors are measured honestly.

A mesh's distance to the surface is measured as |f| / L, which is exact for
exact SDFs and only a lower bound otherwise: the Menger sponge's iterative SDF
underestimates the distance near the seams between its sub-cells, so |f| would
report a chamfered edge as closer than it is.  For the sponge the distance is
computed here from its explicit cubes instead.
"""

from __future__ import annotations

import numpy as np

from .nodes import Menger, Node


def exact_distance(root: Node):
    """A float64 signed distance p (N, 3) -> (N,) for the scene's root, or None where
    |f| / L is already exact (or no better one is known here)."""
    if isinstance(root, Menger):
        return lambda p: menger_distance(p, root.level, root.size)
    return None


def menger_distance(p: np.ndarray, level: int, size: float) -> np.ndarray:
    """Signed distance to the level-n sponge of edge `size` about the origin.

    The sponge is the union of the solid cells of a 3^n lattice (a cell is removed
    when two or more of its base-3 digits are the middle digit, at any level).
    A point's nearest boundary lies in the 3 x 3 x 3 cells around it whenever it is
    closer than one cell, which every point near a mesh is: outside, the distance
    to the nearest solid cell there; inside, to the nearest empty one (cells beyond
    the lattice are empty).  Farther points get NaN rather than a wrong answer.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    n = 3 ** level
    cell = size / n
    u = (p + size / 2) / cell  # lattice coordinates
    home = np.floor(u).astype(np.int64)
    solid_at = _solid_lookup(level)
    outside_best = np.full(len(p), np.inf)
    inside_best = np.full(len(p), np.inf)
    for off in np.indices((3, 3, 3)).reshape(3, -1).T - 1:
        c = home + off
        solid = solid_at(c)
        gap = np.maximum(np.maximum(c - u, u - (c + 1)), 0.0)
        d = np.sqrt(np.einsum("ij,ij->i", gap, gap)) * cell
        np.minimum(outside_best, d, out=outside_best, where=solid)
        np.minimum(inside_best, d, out=inside_best, where=~solid)
    inside = solid_at(home)
    result = np.where(inside, -inside_best, outside_best)
    return np.where(np.abs(result) <= cell, result, np.nan)


def _solid_lookup(level: int):
    """_solid as a table of the lattice and one cell around it, where that is small
    (level <= 5: 245^3 bytes); a measure of 75,000 points asks 28 times each."""
    n = 3 ** level
    if level > 5:
        return lambda c: _solid(c, level)
    axis = np.arange(-1, n + 1)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    table = _solid(grid, level).reshape(n + 2, n + 2, n + 2)

    def solid_at(c):  # farther cells clip onto the border, which is empty like them
        k = np.clip(c, -1, n) + 1
        return table[k[:, 0], k[:, 1], k[:, 2]]
    return solid_at


def _solid(c: np.ndarray, level: int) -> np.ndarray:
    """Is lattice cell c (N, 3) one of the sponge's solid cells?"""
    n = 3 ** level
    solid = np.all((c >= 0) & (c < n), axis=1)
    c = np.clip(c, 0, n - 1)
    for k in range(level):
        digit = (c // 3 ** k) % 3
        solid &= np.sum(digit == 1, axis=1) < 2
    return solid
