"""The node contract without OpenCL: references against independent truth, Lipschitz
bounds on random pairs, bounds that contain the shape."""

import math

import numpy as np
import pytest
from conftest import catalogue, sample_box
from truth import menger_member, sierpinski_distance

from sdfmesh import nodes as n
from sdfmesh.nodes import NODE_TYPES

CATALOGUE = catalogue()


def test_catalogue_covers_every_node_type():
    covered = {node.type_name for node in CATALOGUE.values()}
    assert covered == set(NODE_TYPES)


def _pairs(node, rng, count=20000):
    p = sample_box(node, count, rng)
    direction = rng.normal(size=p.shape)
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    step = 10 ** rng.uniform(-4, -0.5, count)
    return p, p + direction * step[:, None], step


@pytest.mark.parametrize("name", [k for k, v in CATALOGUE.items() if v.lipschitz_is_bound()])
def test_reference_obeys_its_lipschitz_bound(name, rng):
    node = CATALOGUE[name]
    a, b, step = _pairs(node, rng)
    ratio = np.abs(node.reference(a) - node.reference(b)) / step
    assert ratio.max() <= node.lipschitz() * (1 + 1e-9)


def test_mandelbulb_says_its_lipschitz_is_only_an_estimate(rng):
    node = CATALOGUE["mandelbulb"]
    assert node.distance_kind() == "estimate"
    assert n.Union(node, n.Sphere()).distance_kind() == "estimate"
    # And it really is not a bound: some pairs exceed L (so the label is not modesty).
    a, b, step = _pairs(node, rng, 100000)
    ratio = np.abs(node.reference(a) - node.reference(b)) / step
    assert ratio.max() > node.lipschitz()


@pytest.mark.parametrize("name", ["displace", "displace_warp"])
def test_fbm_bound_is_derived_not_guessed(name, rng):
    """The bound from the noise code holds, and the displacement really needs most
    of one: the measured slope of the displacement alone is a sizeable share of it."""
    node = CATALOGUE[name]
    a, b, step = _pairs(node, rng, 50000)
    child = node.children[0]
    disp = lambda p: node.reference(p) - child.reference(p)  # noqa: E731
    ratio = np.abs(disp(a) - disp(b)) / step
    assert ratio.max() <= node.displacement_lipschitz()
    assert ratio.max() > 0.02 * node.displacement_lipschitz()


@pytest.mark.parametrize("name", [k for k, v in CATALOGUE.items() if v.is_exact()])
def test_exact_distances_have_unit_gradient(name, rng):
    node = CATALOGUE[name]
    p = sample_box(node, 5000, rng)
    eps = 1e-6
    grad = np.stack([(node.reference(p + eps * e) - node.reference(p - eps * e)) / (2 * eps)
                     for e in np.eye(3)], axis=1)
    norm = np.linalg.norm(grad, axis=1)
    assert np.median(np.abs(norm - 1)) < 1e-6


@pytest.mark.parametrize("name", [k for k in CATALOGUE if k != "plane"])
def test_bounds_contain_the_solid(name, rng):
    node = CATALOGUE[name]
    lo, hi = node.bounds()
    span = hi - lo
    p = rng.uniform(lo - span, hi + span, (40000, 3))
    outside = np.any((p < lo) | (p > hi), axis=1)
    assert np.all(node.reference(p[outside]) > 0)


def test_primitives_at_known_points():
    assert n.Sphere(radius=2).reference(np.array([[3.0, 0, 0]]))[0] == pytest.approx(1.0)
    b = n.Box(size=(2, 4, 6))
    assert b.reference(np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 3.0, 0]])) == pytest.approx(
        [-1.0, 1.0, math.sqrt(2)])
    t = n.Torus(major_radius=2, minor_radius=0.5)
    assert t.reference(np.array([[2.0, 0, 0], [0, 0, 3.0], [0, 1.0, 0]])) == pytest.approx(
        [-0.5, 0.5, math.sqrt(5) - 0.5])
    c = n.Cylinder(radius=1, height=2)
    assert c.reference(np.array([[0, 0, 0.0], [0, 3.0, 0], [2.0, 2.0, 0]])) == pytest.approx(
        [-1.0, 2.0, math.sqrt(2)])
    pl = n.Plane(normal=(0, 0, 2), offset=1)
    assert pl.reference(np.array([[5.0, 5.0, 3.0]]))[0] == pytest.approx(2.0)


def test_rotate_turns_right_handed():
    # A box long in x, turned 90 degrees about z, is long in y.
    long_x = n.Box(size=(4, 1, 1))
    turned = n.Rotate(long_x, axis=(0, 0, 1), degrees=90)
    assert turned.reference(np.array([[0, 1.9, 0.0]]))[0] < 0
    assert turned.reference(np.array([[1.9, 0, 0.0]]))[0] > 0
    lo, hi = turned.bounds()
    assert hi == pytest.approx([0.5, 2, 0.5])


def test_menger_sign_matches_base3_membership(rng):
    for level in (1, 2, 3):
        p = rng.uniform(-1.1, 1.1, (60000, 3))
        d = n.menger_reference(p, level)
        member = menger_member(p, level)
        clear = np.abs(d) > 1e-9
        assert np.array_equal(d[clear] < 0, member[clear])


def test_menger_formula_needs_the_outer_abs(rng):
    """Without r = |1 - 3|a||, the sponge has no holes: the centre line of a tunnel is inside.
    With it, the centre of the level-1 tunnel is outside, by one third of the half-size."""
    centre_of_tunnel = np.array([[0.0, 0.0, 0.9]])
    assert n.menger_reference(centre_of_tunnel, 1)[0] == pytest.approx(1 / 3)


@pytest.mark.parametrize("level", [0, 1, 2])
def test_sierpinski_against_brute_force_distance(level, rng):
    """Against the exact distance to the explicit set of small tetrahedra: same sign,
    exact inside, never above the true distance outside."""
    p = rng.uniform(-1.3, 1.3, (3000, 3))
    near = rng.uniform(-1, 1, (3000, 3)) * 0.02 + rng.choice(
        np.array([[1, 1, 1], [0, 0, 1], [0.5, 0.5, 0], [-1, 1, -1.0]]), 3000)
    p = np.vstack([p, near])
    f = n.sierpinski_reference(p, level)
    truth = sierpinski_distance(p, level)
    clear = np.abs(truth) > 1e-9
    assert np.array_equal(f[clear] < 0, truth[clear] < 0)
    inside = truth < 0
    assert np.allclose(f[inside], truth[inside], atol=1e-12)
    assert np.all(f[~inside] <= truth[~inside] + 1e-12)
    assert np.all(f[~inside] >= truth[~inside] / 3 - 1e-12)  # the face-plane bound's worst case


def test_sierpinski_is_not_the_centre_distance_estimate():
    # The centroid of a level-2 piece is inside the solid: the distance is negative there.
    piece_centre = np.array([[0.75, 0.75, 0.75]])
    assert n.Sierpinski(level=2).reference(piece_centre)[0] < 0


def test_menger_area_formula_matches_the_voxel_model():
    from truth import menger_occupancy

    for level in range(4):
        o = np.pad(menger_occupancy(level), 1)
        exposed = (np.sum(o[1:] != o[:-1]) + np.sum(o[:, 1:] != o[:, :-1])
                   + np.sum(o[:, :, 1:] != o[:, :, :-1]))
        cell = 2.0 / 3 ** level
        assert n.Menger(level=level, size=2.0).analytic_area() == pytest.approx(exposed * cell ** 2)
        assert n.Menger(level=level, size=2.0).analytic_volume() == pytest.approx(
            menger_occupancy(level).sum() * cell ** 3)


def test_sierpinski_volume_and_area_match_the_explicit_pieces():
    from truth import sierpinski_tetrahedra

    for level in range(4):
        pieces = sierpinski_tetrahedra(level) * 1.5
        e1, e2, e3 = (pieces[:, k] - pieces[:, 0] for k in (1, 2, 3))
        volume = np.abs(np.einsum("ij,ij->i", e1, np.cross(e2, e3))).sum() / 6
        faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
        area = sum(0.5 * np.linalg.norm(np.cross(pieces[:, b] - pieces[:, a], pieces[:, c] - pieces[:, a]),
                                        axis=1).sum() for a, b, c in faces)
        node = n.Sierpinski(level=level, size=1.5)
        assert node.analytic_volume() == pytest.approx(volume)
        assert node.analytic_area() == pytest.approx(area)


def test_value_noise_gradient_bound_is_the_true_maximum():
    """Every corner pattern at +-1 (where the convex gradient norm peaks), a grid of positions:
    the largest gradient is 3, just under the bound; a random search never exceeds it."""
    import itertools

    from sdfmesh.reference_noise import NOISE_GRADIENT_BOUND

    corners = np.array(list(itertools.product([-1.0, 1.0], repeat=8))).reshape(-1, 2, 2, 2)
    t = np.linspace(0, 1, 41)
    s, ds = t * t * (3 - 2 * t), 6 * t * (1 - t)
    w, dw = np.stack([1 - s, s]), np.stack([-ds, ds])  # (2, positions)
    gx = np.einsum("kabc,ai,bj,cl->kijl", corners, dw, w, w)
    gy = np.einsum("kabc,ai,bj,cl->kijl", corners, w, dw, w)
    gz = np.einsum("kabc,ai,bj,cl->kijl", corners, w, w, dw)
    largest = np.sqrt(gx ** 2 + gy ** 2 + gz ** 2).max()
    assert largest == pytest.approx(3.0)
    assert largest <= NOISE_GRADIENT_BOUND < 3.1
    # And the noise itself, on random close pairs, stays under it.
    from sdfmesh.reference_noise import value_noise

    rng = np.random.default_rng(5)
    a = rng.uniform(-20, 20, (200000, 3))
    d = rng.normal(size=a.shape)
    d /= np.linalg.norm(d, axis=1)[:, None]
    b = a + 1e-4 * d
    assert np.max(np.abs(value_noise(a, 3) - value_noise(b, 3)) / 1e-4) <= NOISE_GRADIENT_BOUND


# -- wide and deep trees ----------------------------------------------------------------

@pytest.mark.parametrize("count", [2, 3, 5, 40])
def test_a_smooth_union_of_many_children_stays_inside_its_bounds(count, rng):
    """smooth_min folded over n children can fall below their minimum by more than k/4
    (three coincident spheres reach 0.39 k); the bounds grow by the fold's reach."""
    k = 0.4
    node = n.SmoothUnion(*[n.Sphere(radius=0.5)] * count, k=k)
    lo, hi = node.bounds()
    span = hi - lo
    p = rng.uniform(lo - span, hi + span, (40000, 3))
    outside = np.any((p < lo) | (p > hi), axis=1)
    assert np.all(node.reference(p[outside]) > 0)
    # The reach is the worst case: equal values fall by exactly that much.
    reach = n.smooth_union_reach(count) * k
    assert node.reference(np.zeros((1, 3)))[0] == pytest.approx(-0.5 - reach)
    values = rng.uniform(-1, 1, (count, 5000))
    acc = values[0]
    for v in values[1:]:
        acc = n._smin(acc, v, k)
    assert np.all(values.min(axis=0) - acc <= reach + 1e-12)


def test_chains_of_operators_make_one_wide_node_with_the_same_distance(rng):
    a, b, c = n.Sphere(radius=0.6), n.Box(size=(0.8, 0.4, 1.2)), n.Torus().translate((0.3, 0, 0))
    p = rng.uniform(-1.5, 1.5, (5000, 3))
    for flat, nested in (((a | b) | c, n.Union(n.Union(a, b), c)),
                         (a | (b | c), n.Union(a, n.Union(b, c))),
                         ((a & b) & c, n.Intersection(n.Intersection(a, b), c)),
                         ((a - b) - c, n.Difference(n.Difference(a, b), c))):
        assert len(flat.children) == 3 and flat.depth == 3  # the translated torus is 2 deep
        assert np.array_equal(flat.reference(p), nested.reference(p))
    assert len((a - (b - c)).children) == 2  # not associative: kept as written


def test_trees_past_the_limits_are_refused_where_they_cross_them():
    deep = n.Sphere()
    for _ in range(n.MAX_DEPTH - 1):
        deep = n.Offset(deep, distance=0.0)
    assert deep.depth == n.MAX_DEPTH
    with pytest.raises(n.SceneError, match=f"scale: nesting deeper than {n.MAX_DEPTH} levels"):
        n.Scale(deep, factor=2.0)
    sphere = n.Sphere()
    assert n.Union(*[sphere] * (n.MAX_NODES - 1)).node_count == n.MAX_NODES
    with pytest.raises(n.SceneError, match=f"union: {n.MAX_NODES + 1:,} nodes, more than the "):
        n.Union(*[sphere] * n.MAX_NODES)
