"""The tracer's depth against per-pixel truth computed in float64 outside the tracer.

Truth is the first intersection of each pixel-centre ray (sdfmesh/camera.py's
camera model) with the solid: for a sphere in closed form, for other shapes by
a dense float64 search of the node's NumPy reference along the ray followed by
bisection of the first sign change.  Neither uses the tracer's marching.
"""

from pathlib import Path

import numpy as np
import pytest

import sdfmesh
from sdfmesh.camera import Camera
from sdfmesh.render import Light, Renderer, RenderSettings

device = pytest.mark.device
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def plain(**kw):
    """Depth does not depend on the lighting; the default hit tolerance is half a pixel."""
    return RenderSettings(lights=(Light(direction=(0.3, 1.0, 0.5)),), shadows="none", **kw)


# -- truth -----------------------------------------------------------------------------------
def ray_sphere(o, d, centre, r):
    """The first intersection t of each ray with the sphere, NaN where it misses."""
    oc = o - np.asarray(centre, dtype=float)
    b = np.sum(oc * d, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - r * r)
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, -b - np.sqrt(disc), np.nan)


def ray_box_span(o, d, lo, hi):
    """Where each ray is inside the box (lo, hi): t0 <= t1, or t0 > t1 where it misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    t0 = np.maximum(np.max(np.minimum(a, b), axis=-1), 0.0)
    t1 = np.min(np.maximum(a, b), axis=-1)
    return t0, t1


def first_roots(node, o, d, step, grow=0.05, block=64, bisections=60):
    """The first t where node.reference(o + t d) changes sign from + to <= 0, NaN if never.

    Dense samples every `step` along the part of the ray inside the grown bounds,
    `block` samples at a time (a ray is dropped at its first sign change), then
    bisection of the first bracket in float64.  o, d: (N, 3).
    """
    lo, hi = node.bounds()
    t0, t1 = ray_box_span(o, d, np.asarray(lo) - grow, np.asarray(hi) + grow)
    a, b = np.full(len(o), np.nan), np.full(len(o), np.nan)
    left = np.flatnonzero(t1 > t0)
    assert np.all(node.reference(o[left] + t0[left, None] * d[left]) > 0)  # starts outside
    start = 0
    while len(left):
        ts = t0[left, None] + step * (start + np.arange(block + 1))[None, :]
        p = o[left, None, :] + ts[..., None] * d[left, None, :]
        f = node.reference(p.reshape(-1, 3)).reshape(ts.shape)
        inside = f[:, 1:] <= 0  # sample 0 of a block repeats the last of the one before
        k = inside.argmax(axis=1)
        done = inside.any(axis=1)
        rows = left[done]
        a[rows], b[rows] = ts[done, k[done]], ts[done, k[done] + 1]
        start += block
        left = left[~done & (ts[:, -1] < t1[left])]
    rows = np.flatnonzero(np.isfinite(a))
    lo_t, hi_t, oo, dd = a[rows], b[rows], o[rows], d[rows]
    for _ in range(bisections):
        m = 0.5 * (lo_t + hi_t)
        pos = node.reference(oo + m[:, None] * dd) > 0
        lo_t, hi_t = np.where(pos, m, lo_t), np.where(pos, hi_t, m)
    roots = np.full(len(o), np.nan)
    roots[rows] = 0.5 * (lo_t + hi_t)
    return roots


def away_from_silhouettes(t_true, jump=0.05):
    """Pixels whose 3 x 3 neighbourhood all hit, with no depth jump above `jump` (relative):
    the pixels not within one pixel of an outline or an occluding contour."""
    h, w = t_true.shape
    pad = np.pad(t_true, 1, constant_values=np.nan)
    ok = np.isfinite(t_true)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            nb = pad[di:di + h, dj:dj + w]
            with np.errstate(invalid="ignore"):
                ok &= np.isfinite(nb) & (np.abs(nb - t_true) <= jump * t_true)
    return ok


def clear_misses(t_true):
    """Pixels whose 3 x 3 neighbourhood all miss."""
    pad = np.pad(np.isfinite(t_true), 1, constant_values=False)
    h, w = t_true.shape
    near_hit = np.zeros((h, w), bool)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            near_hit |= pad[di:di + h, dj:dj + w]
    return ~near_hit


def depth_errors(node, cam, t_true):
    """(relative errors at every pixel both hit, at those away from silhouettes, the result)."""
    result = Renderer(node).render(cam, plain())
    interior = away_from_silhouettes(t_true)
    assert interior.sum() > 0.3 * np.isfinite(t_true).sum()
    # The silhouette itself is where the tolerance decides; elsewhere hits are hits.
    assert np.all(result.hit[interior]), "a ray that surely hits was not a hit"
    assert not np.any(result.hit[clear_misses(t_true)]), "a ray that surely misses was a hit"
    both = result.hit & np.isfinite(t_true)
    rel = (result.depth.astype(float) - t_true) / t_true
    return rel[both], rel[interior], result


SPHERE_CAMERA = Camera(position=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), fov=40, width=160,
                       height=160)


# -- exact SDFs: the depth is on the surface, not half a pixel in front of it --------------------
@device
def test_sphere_depth_is_the_analytic_intersection_to_float_precision():
    """The case of issue 14: every depth sample stopped short (median -2.0e-3 relative)."""
    centre, r = (0.5, 0.3, 0.0), 0.8
    node = sdfmesh.sphere(r).translate(centre)
    o, d = SPHERE_CAMERA.rays()
    t_true = ray_sphere(o, d, centre, r)
    rel, rel_interior, _ = depth_errors(node, SPHERE_CAMERA, t_true)
    assert np.median(np.abs(rel)) <= 1e-5, f"median relative depth error {np.median(rel):.3g}"
    assert np.abs(rel_interior).max() <= 1e-4, f"worst {np.abs(rel_interior).max():.3g}"


@device
def test_without_refinement_the_depth_stops_short_and_estimates_are_not_refined():
    """The tracer as it was (refinement off) fails the check above: it has teeth."""
    centre, r = (0.5, 0.3, 0.0), 0.8
    renderer = Renderer(sdfmesh.sphere(r).translate(centre))
    assert renderer.refine
    renderer.refine = False
    result = renderer.render(SPHERE_CAMERA, plain())
    o, d = SPHERE_CAMERA.rays()
    t_true = ray_sphere(o, d, centre, r)
    both = result.hit & np.isfinite(t_true)
    rel = (result.depth[both] - t_true[both]) / t_true[both]
    assert np.all(rel < 0) and np.median(np.abs(rel)) > 100 * 1e-5  # short by the tolerance
    # A distance estimate is drawn at the tolerance, as before: its f = 0 lies deep inside.
    assert not Renderer(sdfmesh.mandelbulb()).refine


def test_the_dense_search_finds_the_analytic_sphere_intersection():
    """The truth tool for box and torus, checked where the answer is known in closed form."""
    cam = Camera(position=(0.0, 0.0, 4.0), width=40, height=40, fov=40)
    centre, r = (0.5, 0.3, 0.0), 0.8
    o, d = (a.reshape(-1, 3) for a in cam.rays())
    found = first_roots(sdfmesh.sphere(r).translate(centre), o, d, step=4e-3)
    exact = ray_sphere(o, d, centre, r)
    interior = away_from_silhouettes(exact.reshape(40, 40)).ravel()
    assert np.array_equal(np.isfinite(found)[interior], np.isfinite(exact)[interior])
    assert np.abs(found - exact)[interior].max() < 1e-12


@device
@pytest.mark.parametrize("name", ["box", "torus"])
def test_box_and_torus_depths_match_a_float64_root_finder(name):
    if name == "box":  # three faces, edges and corners in view
        node = sdfmesh.box((1.2, 0.8, 1.0)).rotate((1.0, 2.0, 0.5), 30.0).translate(
            (0.1, -0.1, 0.0))
        cam = Camera(position=(1.5, 1.2, 3.5), target=(0.0, 0.0, 0.0), fov=40, width=96, height=96)
    else:  # tilted: the near tube hides part of the far one, and the hole shows through
        node = sdfmesh.torus(0.8, 0.3).rotate((1.0, 0.0, 0.0), 60.0)
        cam = Camera(position=(0.3, 0.5, 3.6), target=(0.0, 0.0, 0.0), fov=40, width=96, height=96)
    assert node.is_exact()
    o, d = cam.rays()
    t_true = first_roots(node, o.reshape(-1, 3), d.reshape(-1, 3), step=2e-3).reshape(96, 96)
    rel, rel_interior, _ = depth_errors(node, cam, t_true)
    assert np.median(np.abs(rel)) <= 1e-5, f"median relative depth error {np.median(rel):.3g}"
    assert np.abs(rel_interior).max() <= 1e-4, f"worst {np.abs(rel_interior).max():.3g}"


# -- a shape with L > 1 is still never stepped through ---------------------------------------
ROCK_CAMERA = Camera(position=(0.4, 0.5, 3.0), target=(0.0, 0.0, 0.0), fov=45, width=32, height=32)
ROCK_TOLERANCE = 1e-3  # finer than the 32-pixel image's default (1.3e-2), so the checks are tight


@pytest.fixture(scope="module")
def rock():
    """The rock, each ray's first crossing (NaN: none found) and its rays."""
    node = sdfmesh.load_scene(EXAMPLES / "rock.toml").root
    o, d = (a.reshape(-1, 3) for a in ROCK_CAMERA.rays())
    return node, o, d, first_roots(node, o, d, step=2.5e-3)


def stepped_through(result, first):
    """Rays whose hit lies beyond the first crossing by more than the hit tolerance (plus
    float32 rounding of positions at |p| < 4), and rays that cross but missed."""
    depth, hit = result.depth.ravel().astype(float), result.hit.ravel()
    crosses = np.isfinite(first)
    with np.errstate(invalid="ignore"):
        beyond = hit & crosses & (depth > first * (1 + result.tolerance) + 1e-5)
    return beyond | (~hit & crosses)


@device
def test_the_fbm_rock_is_never_stepped_through_and_its_hits_are_refined(rock):
    node, o, d, first = rock
    assert node.lipschitz() > 5
    result = Renderer(node).render(ROCK_CAMERA, plain(hit_tolerance=ROCK_TOLERANCE))
    depth, hit = result.depth.ravel().astype(float), result.hit.ravel()
    crosses = np.isfinite(first)
    assert crosses.sum() > 300 and result.out_of_steps == 0
    assert not stepped_through(result, first).any()
    # Hits where the dense search saw no crossing graze the surface within the tolerance.
    graze = hit & ~crosses
    p = o[graze] + depth[graze, None] * d[graze]
    assert np.all(node.reference(p) < result.tolerance * depth[graze] + 1e-5)
    # Refinement works for L > 1 too: the depth is the crossing, not a tolerance short.
    rel = np.abs(depth[crosses] - first[crosses]) / first[crosses]
    assert np.median(rel) <= 1e-5, f"median relative depth error {np.median(rel):.3g}"


@device
def test_the_rock_check_has_teeth_overlong_steps_step_through(rock):
    node, o, d, first = rock
    renderer = Renderer(node)
    # Steps of 4 d, as if L were 1/4.  (Steps of d, as if L were 1, happen not to
    # pass through this rock from this camera: its true slope is well below 10.)
    renderer.lipschitz = 0.25
    result = renderer.render(ROCK_CAMERA, plain(hit_tolerance=ROCK_TOLERANCE))
    assert stepped_through(result, first).sum() > 0
