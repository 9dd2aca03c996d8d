"""The sphere tracer against analytic geometry and float64 references.

Every render here is small (at most 64 x 64; 160 x 120 for the framing tests).
Truth comes from outside the tracer: ray-sphere and ray-plane intersections, the
shadow and mirror geometry worked out by hand, and a dense float64 search along
each ray with the node's NumPy reference.  tests/test_render_depth.py holds the
depth to per-pixel truth.
"""

import argparse
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import sdfmesh
from sdfmesh.cli import render as render_cli
from sdfmesh.camera import (Camera, bounded_part, box_corners, finite_bounds, frame_bounds,
                            frame_points, framing_box)
from sdfmesh.errors import SceneError, SdfmeshError, UsageError
from sdfmesh.render import (STATUS_MISS, STATUS_OUT_OF_STEPS, Light, RenderSettings,
                            Renderer, check_image_memory, linear_to_srgb8, render,
                            settings_from_table, time_color, view_from_table)
from sdfmesh.scene import scene_from_table

EPS = 1e-3  # the relative hit tolerance used by the geometric tests
UP = Light(direction=(0.0, 1.0, 0.0))


def lean(**kw):
    """One light, nothing else: every pixel value is predictable."""
    base = dict(lights=(Light(direction=(0.3, 1.0, 0.5)),), shadows="none", hit_tolerance=EPS,
                background=(0.0, 0.0, 0.0))
    base.update(kw)
    return RenderSettings(**base)


def tolerance(t, renderer):
    """The tracer's hit tolerance at distance t (kernels/render.cl: hit_tolerance)."""
    from sdfmesh.render import MIN_TOLERANCE_SCALE
    return np.maximum(EPS * t, MIN_TOLERANCE_SCALE * max(1.0, renderer.radius))


def float_slack(t):
    """float32 rounding of positions (|p| < 10) and of t accumulated over the steps."""
    return 2e-5 * (1 + t)


def ray_sphere(o, d, centre, r):
    """First intersection t (NaN if none), closest approach distance and cos(incidence)."""
    oc = o - np.asarray(centre)
    b = np.sum(oc * d, axis=-1)
    c = np.sum(oc * oc, axis=-1) - r * r
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        t = np.where(disc >= 0, -b - np.sqrt(disc), np.nan)
    closest = np.sqrt(np.maximum(np.sum(oc * oc, axis=-1) - b * b, 0))
    p = oc + t[..., None] * d
    cos = -np.sum(p * d, axis=-1) / r
    return t, closest, cos


def srgb_to_linear(v):
    s = np.asarray(v, dtype=float) / 255
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


# -- the camera model (no device) ----------------------------------------------------------
def test_each_pixel_centre_ray_projects_back_to_that_pixel_centre():
    cam = Camera(position=(1.0, 2.0, 5.0), target=(0.2, -0.1, 0.0), up=(0.1, 1.0, 0.0), fov=50,
                 width=37, height=23)
    o, d = cam.rays()
    xy, depth = cam.project((o + 4.0 * d).reshape(-1, 3))
    i, j = np.mgrid[0:23, 0:37]
    assert np.allclose(xy[:, 0], (j + 0.5).ravel(), atol=1e-9)
    assert np.allclose(xy[:, 1], (i + 0.5).ravel(), atol=1e-9)
    assert np.all(depth > 0)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1)


def test_world_up_is_image_up_and_right_is_right():
    cam = Camera(position=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), width=40, height=30)
    (above, right), _ = cam.project([[0, 1, 0], [1, 0, 0]])
    assert above[1] < 15 and abs(above[0] - 20) < 1e-9   # row 0 is the top
    assert right[0] > 20 and abs(right[1] - 15) < 1e-9   # looking along -z, +x is to the right


def test_vertical_fov_spans_the_image_height():
    cam = Camera(position=(0.0, 0.0, 0.0), target=(0.0, 0.0, -1.0), fov=90, width=64, height=32)
    (top, bottom, left), _ = cam.project([[0, 1, -1], [0, -1, -1], [-2, 0, -1]])
    assert np.allclose(top, [32, 0]) and np.allclose(bottom, [32, 32])
    assert np.allclose(left, [0, 16])  # aspect 2: the half-width at depth 1 is 2


def test_framing_puts_every_corner_of_the_bounds_in_the_picture():
    lo, hi = np.array([-1.0, -0.3, -0.7]), np.array([1.0, 0.3, 0.7])
    cam = frame_bounds(lo, hi, width=80, height=50, fov=40)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    xy, depth = cam.project(corners)
    assert np.all(depth > 0)
    assert np.all((xy >= 0) & (xy <= [80, 50]))
    # and tightly: some corner is near the frame's edge (the 8% margin)
    assert np.max(np.abs(xy - [40, 25]) / [40, 25]) > 0.85


def test_unbounded_scenes_get_a_finite_framing_box():
    lo, hi = finite_bounds([-np.inf] * 3, [np.inf, 0.0, np.inf])
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and hi[1] == 0 and lo[1] < 0
    cam = frame_bounds([-np.inf] * 3, [np.inf, 0.0, np.inf])
    assert np.all(np.isfinite(cam.position))


def test_framing_points_keeps_every_ball_around_them_in_the_picture():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(200, 3)) * (0.5, 0.2, 0.3) + (1.0, -2.0, 0.5)
    grow = 0.1
    cam = frame_points(points, grow, width=90, height=60, fov=35)
    # Each ball's extreme points along the image's axes project inside the central 92%.
    right, up, _ = cam.basis()
    for axis in (right, up):
        for sign in (1, -1):
            xy, depth = cam.project(points + sign * grow * axis)
            assert np.all(depth > 0)
            assert np.all(np.abs(xy - [45, 30]) <= [45 * 0.92 + 1e-9, 30 * 0.92 + 1e-9])
    xy, _ = cam.project(points)
    assert np.max(np.abs(xy - [45, 30]) / [45, 30]) > 0.7  # and tightly
    # Corners without growth are the old box framing, unchanged.
    lo, hi = np.array([-1.0, -0.3, -0.7]), np.array([1.0, 0.3, 0.7])
    assert frame_points(box_corners(lo, hi)) == frame_bounds(lo, hi)


def test_the_bounded_part_leaves_out_unbounded_planes():
    floor = sdfmesh.plane((0.0, 1.0, 0.0), -1.0)
    ball = sdfmesh.sphere(0.5).translate((0.0, 1.0, 0.0))
    assert bounded_part(floor) is None and bounded_part(ball) is ball
    part = bounded_part((ball | floor).translate((2.0, 0.0, 0.0)))
    assert np.allclose(part.bounds(), ([1.5, 0.5, -0.5], [2.5, 1.5, 0.5]))
    # A difference is bounded by its first child; what it cuts away may be anything.
    cut = bounded_part(sdfmesh.difference(ball | floor, floor))
    assert np.allclose(cut.bounds(), ball.bounds())
    assert bounded_part(sdfmesh.difference(floor, ball)) is None
    assert bounded_part(floor & sdfmesh.plane((1.0, 0.0, 0.0), 0.0)) is None
    lo, hi, bounded = framing_box(ball | floor)
    assert bounded and np.allclose((lo, hi), ball.bounds())
    lo, hi, bounded = framing_box(floor)
    assert not bounded and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))


def test_orbit_turns_the_camera_about_the_target():
    cam = Camera(position=(3.0, 1.0, 0.0), target=(0.0, 1.0, 0.0))
    quarter = cam.orbit(90)
    assert np.allclose(quarter.position, (0.0, 1.0, -3.0), atol=1e-12)
    assert np.allclose(cam.orbit(360).position, cam.position, atol=1e-12)


@pytest.mark.parametrize("kw, field, fragment", [
    (dict(fov=0), "camera.fov", "between 0 and 180"),
    (dict(width=0), "camera.width", ">= 1, got 0"),
    (dict(height=2.5), "camera.height", "whole number"),
    (dict(target=(3.0, 2.0, 1.0)), "camera.target", "must differ"),
    (dict(up=(6.0, 4.0, 2.0)), "camera.up", "parallel"),
    (dict(position="x"), "camera.position", "list of 3 numbers, got 'x'"),
])
def test_bad_cameras_are_refused_by_name(kw, field, fragment):
    args = dict(position=(3.0, 2.0, 1.0))
    args.update(kw)
    with pytest.raises(SceneError) as e:
        Camera(**args)
    assert e.value.path == field and fragment in str(e.value)


# -- settings (no device) ------------------------------------------------------------------
@pytest.mark.parametrize("field, value, fragment", [
    ("shadows", "soft-ish", "one of none, hard, soft, got 'soft-ish'"),
    ("reflection_depth", -1, ">= 0, got -1"),
    ("reflection_depth", 1.5, "whole number"),
    ("reflectivity", 1.5, "<= 1"),
    ("supersample", 0, ">= 1, got 0"),
    ("max_steps", 0, ">= 1, got 0"),
    ("hit_tolerance", 0.0, ">= 1e-06"),
    ("ambient", -0.1, ">= 0"),
    ("color", [1.0, 0.5], "list of 3 numbers"),
    ("color", [2.0, 0.5, 0.5], "in [0, 1]"),
    ("ao", "yes", "true or false, got 'yes'"),
    ("texture", 2.0, "<= 1"),
    ("time", float("nan"), "finite number"),
    ("lights", "sun", "list of lights"),
    ("color_rates", [1.0, -1.0, 1.0], ">= 0"),
])
def test_bad_settings_raise_errors_naming_the_field(field, value, fragment):
    with pytest.raises(SceneError) as e:
        RenderSettings(**{field: value})
    assert e.value.path == f"render.{field}" and fragment in str(e.value)


def test_the_render_table_is_validated_key_by_key():
    with pytest.raises(SceneError) as e:
        settings_from_table({"shadow": "hard"})
    assert e.value.path == "render.shadow" and "unknown setting" in str(e.value)
    with pytest.raises(SceneError) as e:
        settings_from_table({"lights": [{"direction": [0, 0, 0]}]})
    assert e.value.path == "render.lights[0].direction"
    with pytest.raises(SceneError) as e:
        settings_from_table({"lights": [{"direction": [0, 1, 0], "position": [0, 2, 0]}]})
    assert e.value.path == "render.lights[0]" and "exactly one" in str(e.value)
    with pytest.raises(SceneError) as e:
        view_from_table({"camera": "x"})
    assert str(e.value) == "render.camera: must be a list of 3 numbers, got 'x'"
    ok = settings_from_table({"camera": [3, 2, 1], "shadows": "soft", "lights": [
        {"position": [0, 3, 0], "intensity": 2.0}]})
    assert ok.shadows == "soft" and ok.lights[0].position == (0.0, 3.0, 0.0)


def test_time_colour_stays_in_range_varies_smoothly_and_spans_zero_to_one():
    rates, phases = (0.9, 1.3, 1.7), (2.2, 1.6, 0.9)
    ts = np.linspace(0, 40, 8001)
    c = np.array([time_color(t, rates, phases) for t in ts])
    assert c.min() >= 0 and c.max() <= 1
    assert np.all(c.min(axis=0) < 0.01) and np.all(c.max(axis=0) > 0.99)  # each rises and falls
    # Smooth: |dc/dt| <= rate / 2, so no step between samples exceeds it.
    steps = np.abs(np.diff(c, axis=0)) / (ts[1] - ts[0])
    assert np.all(steps <= np.array(rates) / 2 + 1e-9)
    # Each channel at its own rate: the channels are not copies of each other.
    assert np.std(c[:, 0] - c[:, 1]) > 0.1 and np.std(c[:, 1] - c[:, 2]) > 0.1


def test_huge_images_are_refused_before_any_allocation():
    with pytest.raises(UsageError, match="memory budget"):
        check_image_memory(20000, 20000, budget=1 << 30)
    with pytest.raises(UsageError, match="--width: must be <= 32768"):
        check_image_memory(40000, 10)


def test_srgb_reference_matches_the_transfer_function():
    assert list(linear_to_srgb8([0.0, 0.0031308, 0.2, 0.5, 1.0])) == [0, 10, 124, 188, 255]


# -- the tracer (OpenCL) -------------------------------------------------------------------
device = pytest.mark.device


@device
def test_sphere_depth_equals_the_analytic_intersection():
    node = sdfmesh.sphere(1.0)
    cam = Camera(position=(0.3, 0.4, 3.0), target=(0.0, 0.0, 0.0), fov=45, width=64, height=64)
    renderer = Renderer(node)
    result = renderer.render(cam, lean())
    o, d = cam.rays()
    t_true, closest, cos = ray_sphere(o, d, (0, 0, 0), 1.0)
    hit = result.hit
    must_hit = np.isfinite(t_true)
    tol_far = tolerance(np.linalg.norm(cam.position) + 1, renderer)
    must_miss = closest > 1.0 + tol_far + float_slack(4)
    assert np.all(hit[must_hit]) and not np.any(hit[must_miss])
    assert result.hits + result.misses + result.out_of_steps == 64 * 64
    assert result.out_of_steps == 0 and not result.camera_inside
    assert np.array_equal(np.isnan(result.depth), ~hit)
    # The tracer never passes the surface (exact SDF, steps <= d) and stops when
    # d < tol(t).  The SDF along a ray into a convex body is convex in t, so
    # d(t) >= (t* - t) cos(incidence): the depth error is at most tol(t*) / cos.
    t = result.depth[must_hit].astype(float)
    ts, c = t_true[must_hit], cos[must_hit]
    gap = ts - t
    assert np.all(gap >= -float_slack(ts))
    assert np.all(gap <= tolerance(ts, renderer) / c + float_slack(ts))
    # ... and the SDF where it stopped is below the hit tolerance.
    p = o[must_hit] + t[:, None] * d[must_hit]
    assert np.all(np.linalg.norm(p, axis=1) - 1 < tolerance(t, renderer) + float_slack(t))
    # Normals point out of the sphere at the hit point.
    n = result.normals[must_hit]
    assert np.all(np.sum(n * p, axis=1) > 0.999)


@device
def test_a_sphere_above_the_view_centre_is_in_the_upper_half_of_the_image():
    cam = Camera(position=(0.0, -1.2, 4.0), target=(0.0, -1.2, 0.0), width=48, height=48)
    result = render(sdfmesh.sphere(0.5), cam, lean())
    rows, cols = np.nonzero(result.hit)
    assert rows.size > 0 and rows.max() < 24          # above the middle row
    assert abs(cols.mean() - 23.5) < 0.5              # centred left to right
    # Moving the camera to the left (-x) puts the sphere in the right half.
    cam = Camera(position=(-1.2, 0.0, 4.0), target=(-1.2, 0.0, 0.0), width=48, height=48)
    rows, cols = np.nonzero(render(sdfmesh.sphere(0.5), cam, lean()).hit)
    assert cols.min() >= 24 and abs(rows.mean() - 23.5) < 0.5


def ray_hits_box(o, d, lo, hi):
    with np.errstate(divide="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    near = np.max(np.minimum(a, b), axis=-1)
    far = np.min(np.maximum(a, b), axis=-1)
    return (near <= far) & (far > 0)


@device
def test_misses_show_the_background_and_running_out_of_steps_is_counted_apart():
    # A small second ball off screen makes the bounds reach well in front of the big one.
    node = sdfmesh.sphere(1.0) | sdfmesh.sphere(0.2).translate((0.0, 2.5, 2.5))
    cam = Camera(position=(0.0, 0.0, 4.0), fov=90, width=32, height=32)
    bg = (0.2, 0.5, 0.0031308)
    renderer = Renderer(node)
    result = renderer.render(cam, lean(background=bg, max_steps=1))
    status = result.status & 3
    o, d = cam.rays()
    t_true, _, _ = ray_sphere(o, d, (0, 0, 0), 1.0)
    # One step from the bounds, 1.7 in front of the ball, reaches no surface:
    # every ray that would hit ran out of steps instead; none is called a hit.
    assert result.hits == 0
    assert np.all(status[np.isfinite(t_true)] == STATUS_OUT_OF_STEPS)
    # Rays that miss the bounding box are misses, drawn in the background colour.
    lo, hi = node.bounds()
    in_box = ray_hits_box(o, d, lo - 0.01, hi + 0.01)
    assert np.all(status[~in_box] == STATUS_MISS) and (~in_box).sum() > 100
    assert np.all(result.rgb[status == STATUS_MISS] == linear_to_srgb8(bg))
    assert result.hits + result.misses + result.out_of_steps == 32 * 32
    full = renderer.render(cam, lean(background=bg))
    assert full.out_of_steps == 0 and np.all(full.hit[np.isfinite(t_true)])


def ground_and_ball():
    """The half-space y <= 0 and a ball of radius 0.5 centred at (0, 1, 0)."""
    return sdfmesh.plane((0.0, 1.0, 0.0), 0.0) | sdfmesh.sphere(0.5).translate((0.0, 1.0, 0.0))


def ground_hits(cam, max_distance=20.0):
    """For each pixel: the ray's ground point, its distance and whether it surely hits the
    ground first (it passes the ball by more than the hit tolerance: a ray that grazes the
    ball within it may stop on the ball's silhouette)."""
    o, d = cam.rays()
    t_ground = -o[..., 1] / d[..., 1]
    g = o + t_ground[..., None] * d
    t_ball, closest, _ = ray_sphere(o, d, (0, 1, 0), 0.5)
    passes_ball = closest > 0.5 + EPS * t_ground + float_slack(t_ground)
    on_ground = (d[..., 1] < 0) & passes_ball & (t_ground < max_distance)
    cos = -d[..., 1]
    return g, t_ground, cos, on_ground


@device
def test_a_known_occluder_casts_a_hard_shadow_exactly_where_geometry_says():
    cam = Camera(position=(0.0, 3.0, 3.0), target=(0.0, 0.0, 0.0), fov=50, width=64, height=64)
    settings = lean(lights=(UP,), shadows="hard", ambient=0.0, specular=0.0, diffuse=1.0,
                    color=(1.0, 1.0, 1.0))
    renderer = Renderer(ground_and_ball())
    result = renderer.render(cam, settings)
    g, t_g, cos, on_ground = ground_hits(cam)
    assert np.all(result.hit[on_ground])
    # With the light straight above, the ground is in shadow exactly under the
    # ball: where x^2 + z^2 < 0.5^2.  Pixels are trusted to within the tracer's
    # error in the ground point (tol / cos, plus the 2 tol start offset along the
    # normal) and the shadow ray's own tolerance (the ball grows by tol(t), t < 2).
    rho = np.hypot(g[..., 0], g[..., 2])
    tol = tolerance(t_g, renderer)
    margin = tol / cos + 2 * tol + tolerance(2.0, renderer) + float_slack(t_g)
    shadow = on_ground & (rho < 0.5 - margin)
    lit = on_ground & (rho > 0.5 + margin)
    assert shadow.sum() > 20 and lit.sum() > 1000
    value = result.rgb[..., 0]
    assert np.all(value[shadow] == 0)       # no ambient: only the blocked light is missing
    assert np.all(value[lit] >= 254)        # n.l = 1 and a white surface: full brightness


@device
def test_soft_shadows_have_an_umbra_a_penumbra_and_full_light_beyond_it():
    cam = Camera(position=(0.0, 3.0, 3.0), target=(0.0, 0.0, 0.0), fov=50, width=64, height=64)
    k = 8.0
    settings = lean(lights=(UP,), shadows="soft", softness=k, ambient=0.0, specular=0.0,
                    diffuse=1.0, color=(1.0, 1.0, 1.0))
    result = render(ground_and_ball(), cam, settings)
    g, _, _, on_ground = ground_hits(cam)
    rho = np.hypot(g[..., 0], g[..., 2])
    # The continuous penumbra min over t of k h(t) / t, with h the distance to the
    # ball from (x, t, z); the tracer samples that min at its steps, so it is never
    # darker than this (up to its tolerances).
    t = np.linspace(1e-3, 1.6, 4000)
    h = np.sqrt(rho[..., None] ** 2 + (t - 1) ** 2) - 0.5
    expected = np.clip(np.min(k * h / t, axis=-1), 0, 1)
    got = srgb_to_linear(result.rgb[..., 0])
    assert np.all(got[on_ground & (rho < 0.45)] == 0)                  # umbra
    assert np.all(got[on_ground & (expected >= 1)] > 0.99)             # fully lit
    penumbra = on_ground & (got > 0.05) & (got < 0.95)
    assert penumbra.sum() > 30
    assert np.all(got[on_ground] >= expected[on_ground] - 0.03)


@device
def test_a_mirror_plane_reflects_the_ball_where_reflected_rays_hit_it():
    cam = Camera(position=(0.0, 1.2, 3.5), target=(0.0, 0.0, 0.0), fov=50, width=64, height=64)
    # A perfect mirror (k = 1) with a black sky: a ground pixel is bright only if
    # its reflected ray hits the ball, which shows its ambient colour (0.5).
    ambient_only = dict(lights=(), ambient=0.5, diffuse=0.0, specular=0.0, color=(1.0, 1.0, 1.0),
                        max_distance=30.0)
    settings = lean(reflection_depth=1, reflectivity=1.0, **ambient_only)
    renderer = Renderer(ground_and_ball())
    result = renderer.render(cam, settings)
    g, t_g, cos, on_ground = ground_hits(cam)
    _, d = cam.rays()
    mirrored = d * np.array([1.0, -1.0, 1.0])
    t_ball, closest, _ = ray_sphere(g, mirrored, (0, 1, 0), 0.5)
    tol = tolerance(t_g, renderer)
    margin = tol / cos + 2 * tol + tolerance(t_g + 3.0, renderer) + float_slack(t_g)
    sees_ball = on_ground & (closest < 0.5 - margin)
    sees_sky = on_ground & (closest > 0.5 + margin)
    assert sees_ball.sum() > 30 and sees_sky.sum() > 1000
    value = result.rgb[..., 0]
    assert np.all(value[sees_ball] == linear_to_srgb8(0.5))
    assert np.all(value[sees_sky] == 0)
    # Without reflections the same pixels show the ground's own (ambient) colour.
    plain = renderer.render(cam, lean(**ambient_only))
    assert np.all(plain.rgb[..., 0][on_ground] == linear_to_srgb8(0.5))


@device
def test_a_camera_inside_the_solid_is_reported_and_not_drawn_as_a_wall():
    # Inside the ball, looking down: the ball around the camera is cut away and
    # the ground below is seen at its true distance.
    cam = Camera(position=(0.1, 1.0, 0.0), target=(0.1, 0.0, 0.0), up=(0.0, 0.0, -1.0), fov=60,
                 width=32, height=32)
    renderer = Renderer(ground_and_ball())
    result = renderer.render(cam, lean())
    assert result.camera_inside and result.camera_distance < 0
    assert result.hits == 32 * 32
    o, d = cam.rays()
    t_ground = -o[..., 1] / d[..., 1]
    tol = tolerance(t_ground, renderer)
    assert np.all(np.abs(result.depth - t_ground) <= tol / -d[..., 1] + float_slack(t_ground))
    outside = renderer.render(Camera(position=(0.1, 3.0, 0.0), target=(0.1, 0.0, 0.0),
                                     up=(0.0, 0.0, -1.0), width=16, height=16), lean())
    assert not outside.camera_inside and outside.camera_distance > 0


def first_crossings(node, o, d, t0, t1, step):
    """A dense float64 search: the first sample t in [t0, t1] where node.reference < 0 (or inf)."""
    n = int(np.ceil((t1 - t0).max() / step)) + 1
    ts = t0[:, None] + step * np.arange(n)[None, :]
    inside_segment = ts <= t1[:, None]
    p = o[:, None, :] + ts[..., None] * d[:, None, :]
    f = node.reference(p.reshape(-1, 3)).reshape(ts.shape)
    neg = (f < 0) & inside_segment
    first = np.where(neg.any(axis=1), ts[np.arange(len(ts)), neg.argmax(axis=1)], np.inf)
    return first


@device
def test_an_fbm_displaced_shape_with_l_above_1_is_never_stepped_through():
    node = sdfmesh.displace(sdfmesh.sphere(0.8), amplitude=0.2, frequency=3.0, octaves=3, warp=0.5,
                            seed=5)
    assert node.lipschitz() > 5
    cam = Camera(position=(0.0, 0.3, 2.6), target=(0.0, 0.0, 0.0), fov=40, width=24, height=24)
    renderer = Renderer(node)
    result = renderer.render(cam, lean())
    o, d = cam.rays()
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    depth = result.depth.ravel().astype(float)
    hit = result.hit.ravel()
    assert 100 < hit.sum() < 24 * 24 and result.out_of_steps == 0
    # Search every ray densely between where it enters the bounds and 1.1 beyond.
    t0 = np.full(len(o), 1.3)
    t1 = np.full(len(o), 3.8)
    step = 2e-3
    first = first_crossings(node, o, d, t0, t1, step)
    # A hit is at or before the first point inside (never beyond it) ...
    assert np.all(depth[hit] <= first[hit] + float_slack(3))
    # ... and close to the surface: the reference there is below the tolerance.
    p = o[hit] + depth[hit, None] * d[hit]
    assert np.all(node.reference(p) < tolerance(depth[hit], renderer) + 1e-5)
    # A miss never passed through the solid.
    assert np.all(np.isinf(first[~hit]))

    # The check has teeth: stepping by d instead of d / L does step through.
    renderer.lipschitz = 1.0
    reckless = renderer.render(cam, lean())
    r_depth, r_hit = reckless.depth.ravel().astype(float), reckless.hit.ravel()
    stepped_through = (r_hit & (r_depth > first + 0.01)) | (~r_hit & np.isfinite(first))
    assert stepped_through.sum() > 0


@device
def test_colour_changes_with_time_and_the_background_does_not():
    cam = Camera(position=(0.0, 0.0, 4.0), width=32, height=32)
    renderer = Renderer(sdfmesh.sphere(1.0))
    a = renderer.render(cam, lean(time=0.0, background=(0.1, 0.2, 0.3)))
    b = renderer.render(cam, lean(time=2.0, background=(0.1, 0.2, 0.3)))
    assert np.array_equal(a.hit, b.hit)
    assert np.array_equal(a.rgb[~a.hit], b.rgb[~b.hit])
    assert np.abs(a.rgb[a.hit].astype(int) - b.rgb[b.hit].astype(int)).max() > 20


@device
def test_ambient_occlusion_darkens_a_crease_and_never_brightens():
    node = sdfmesh.plane((0.0, 1.0, 0.0), 0.0) | sdfmesh.box((1.0, 1.0, 1.0)).translate((0, 0.5, 0))
    cam = Camera(position=(2.0, 1.5, 2.5), target=(0.0, 0.2, 0.0), width=48, height=48)
    only_ambient = dict(lights=(), ambient=1.0, diffuse=0.0, specular=0.0, color=(0.8, 0.8, 0.8))
    renderer = Renderer(node)
    plain = renderer.render(cam, lean(**only_ambient)).rgb.astype(int)
    occluded = renderer.render(cam, lean(ao=True, ao_distance=0.3, **only_ambient)).rgb.astype(int)
    assert np.all(occluded <= plain)
    assert (plain - occluded).max() > 40          # the crease where box meets ground
    assert np.mean(occluded == plain) > 0.5       # open faces keep their light


@device
def test_the_fbm_lighting_texture_varies_a_flat_face():
    cam = Camera(position=(0.0, 3.0, 0.01), target=(0.0, 0.0, 0.0), width=32, height=32)
    node = sdfmesh.plane((0.0, 1.0, 0.0), 0.0)
    flat = dict(lights=(UP,), specular=0.0, color=(0.8, 0.8, 0.8))
    renderer = Renderer(node)
    plain = renderer.render(cam, lean(**flat)).rgb[..., 0].astype(int)
    textured = renderer.render(cam, lean(texture=0.8, **flat)).rgb[..., 0].astype(int)
    assert plain.std() < 1 and textured.std() > 5
    assert np.all(textured <= plain)


@device
def test_supersampling_smooths_edges_and_keeps_the_centre_ray_geometry():
    cam = Camera(position=(0.0, 0.0, 4.0), width=32, height=32)
    renderer = Renderer(sdfmesh.sphere(1.0))
    one = renderer.render(cam, lean(ambient=1.0, lights=(), color=(1, 1, 1)))
    for n in (2, 3):
        many = renderer.render(cam, lean(ambient=1.0, lights=(), color=(1, 1, 1), supersample=n))
        assert np.array_equal(many.status, one.status)
        assert np.array_equal(many.depth, one.depth, equal_nan=True)
        grey = (many.rgb[..., 0] > 5) & (many.rgb[..., 0] < 250)
        assert grey.sum() > 20                                  # the silhouette is blended
        assert np.all(many.rgb[~grey] == one.rgb[~grey])        # flat regions unchanged


# -- the command line ----------------------------------------------------------------------
def run_cli(*argv):
    """`sdfmesh render ...` through the real entry point: errors are one line on stderr."""
    from sdfmesh import cli

    return cli.main(["render", *map(str, argv)])


def write_scene(tmp_path, render_table=""):
    p = tmp_path / "s.toml"
    p.write_text('[sdf]\ntype = "menger"\nlevel = 2\n' + render_table)
    return p


@pytest.mark.parametrize("flags, message", [
    (["--width", "0"], "--width: must be >= 1, got 0"),
    (["--camera", "1,2"], "--camera: must be three numbers x,y,z, got '1,2'"),
    (["--fov", "180"], "--fov: must be between 0 and 180 degrees, got 180"),
    (["--supersample", "9"], "--supersample: must be <= 8, got 9"),
    (["--reflectivity", "2"], "--reflectivity: must be <= 1"),
    (["--frames", "0"], "--frames: must be >= 1, got 0"),
    (["--set", "render.bogus=1"], "render.bogus: unknown setting"),
    (["--set", "render.camera=x"], "render.camera: must be a list of 3 numbers, got 'x'"),
])
def test_cli_mistakes_are_one_line_errors_with_exit_code_2(tmp_path, capsys, flags, message):
    code = run_cli(write_scene(tmp_path), "-o", tmp_path / "x.png", *flags)
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()


def test_cli_refuses_a_bad_output_before_rendering(tmp_path, capsys):
    assert run_cli(write_scene(tmp_path), "-o", tmp_path / "x.jpg") == 2
    assert "unknown file type '.jpg'" in capsys.readouterr().err
    assert run_cli(write_scene(tmp_path), "-o", tmp_path / "x.png", "--depth", tmp_path / "d.txt") == 2


@device
def test_cli_writes_image_depth_and_normals_of_the_same_size(tmp_path, capsys):
    scene = write_scene(tmp_path, "[render]\ncamera = [3.0, 2.5, 3.5]\nshadows = \"soft\"\n")
    out, depth, normals = tmp_path / "m.png", tmp_path / "d.npy", tmp_path / "n.npy"
    code = run_cli(scene, "-o", out, "--width", 40, "--height", 24, "--depth", depth,
                   "--normals", normals, "--target", "0,0,0", "--fov", 40, "--ao")
    assert code == 0
    assert f"wrote {out}: 40x24" in capsys.readouterr().out
    image = np.asarray(Image.open(out))
    d, n = np.load(depth), np.load(normals)
    assert image.shape == (24, 40, 3) and d.shape == (24, 40) and n.shape == (24, 40, 3)
    assert d.dtype == np.float32 and np.isnan(d).any() and np.isfinite(d).any()
    hit = np.isfinite(d)
    assert np.allclose(np.linalg.norm(n[hit], axis=1), 1, atol=1e-4)
    assert np.all(np.isnan(n[~hit]))
    assert not list(tmp_path.glob("*.part"))  # atomic writes leave nothing behind


@device
def test_cli_animation_writes_a_looping_gif_or_numbered_frames(tmp_path, capsys):
    scene = write_scene(tmp_path)
    gif = tmp_path / "spin.gif"
    assert run_cli(scene, "-o", gif, "--frames", 4, "--width", 24, "--height", 24, "-q") == 0
    with Image.open(gif) as im:
        assert im.n_frames == 4 and im.info.get("loop") == 0
    assert run_cli(scene, "-o", tmp_path / "f.png", "--frames", 3, "--width", 16, "--height", 16,
                   "--depth", tmp_path / "d.npy") == 0
    assert "wrote" in capsys.readouterr().out
    frames = sorted(p.name for p in tmp_path.glob("f-*.png"))
    assert frames == ["f-0000.png", "f-0001.png", "f-0002.png"]
    assert np.load(tmp_path / "d.npy").shape == (3, 16, 16)


@device
def test_render_takes_camera_and_settings_from_the_scene_table():
    scene = scene_from_table({"sdf": {"type": "sphere", "radius": 1.0},
                              "render": {"camera": [0.0, 0.0, 5.0], "width": 20, "height": 10,
                                         "shadows": "none"}})
    result = render(scene)
    assert result.rgb.shape == (10, 20, 3)
    assert result.camera.position == (0.0, 0.0, 5.0) and result.camera.target == (0.0, 0.0, 0.0)
    assert result.settings.shadows == "none"


# -- framing: the default camera frames the solid, not its loose or unbounded bounds ----------
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SPONGE_ON_FLOOR = """\
[sdf]
type = "union"

[[sdf.children]]
type = "menger"
level = 2

[[sdf.children]]
type = "plane"
normal = [0.0, 1.0, 0.0]
offset = -1.0
"""


def sponge_on_floor_file(tmp_path):
    """A level-2 sponge on [-1, 1]^3 standing on the half-space y <= -1."""
    from sdfmesh.scene import parse_toml

    table = parse_toml(SPONGE_ON_FLOOR, "floor.toml")
    root = scene_from_table(table).root
    lo, hi = root.bounds()
    assert root.type_name == "union" and np.all(np.isinf(lo)) and np.isinf(hi[0])  # unbounded
    path = tmp_path / "floor.toml"
    path.write_text(SPONGE_ON_FLOOR)
    return path


def rendered_depth(tmp_path, scene, *flags, width=160, height=120):
    out, depth = tmp_path / "x.png", tmp_path / "d.npy"
    assert run_cli(scene, "-o", out, "--width", width, "--height", height, "--depth", depth,
                   "--shadows", "none", "-q", *flags) == 0
    assert Image.open(out).size == (width, height)
    return np.load(depth)


def assert_framed(mask, share=0.6, off_centre=0.04):
    """The object's pixels are centred, fill a fair share of the picture and are not cut off."""
    h, w = mask.shape
    rows, cols = np.nonzero(mask)
    assert rows.size > 0
    centre = np.array([(cols.mean() + 0.5) / w - 0.5, (rows.mean() + 0.5) / h - 0.5])
    assert np.all(np.abs(centre) <= off_centre), f"centroid off the centre by {centre}"
    span = max(rows.max() - rows.min() + 1, (cols.max() - cols.min() + 1)) / min(h, w)
    assert span >= share, f"the object spans {span:.0%} of the smaller side"
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()), \
        "the object is cut off at the image's edge"


def sponge_pixels(cam, depth):
    """The pixels that show the sponge on [-1, 1]^3 and not the floor y = -1, for an image
    rendered with camera `cam`.  Checked: the floor's pixels outside the sponge's box are
    at the ray-plane distance, which they are only if `cam` is the camera used."""
    o, dirs = cam.rays()
    p = o + depth[..., None] * dirs
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = (-1.0 - o[..., 1]) / dirs[..., 1]
        in_box = np.all(np.abs(p) <= 1.05, axis=-1)  # and the hits grazing its outline
    floor = np.isfinite(depth) & ~in_box
    near = floor & (t_floor < 2 * np.linalg.norm(cam.position))  # not grazing the floor
    assert near.sum() > 1000 and np.allclose(depth[near], t_floor[near], rtol=1e-4)
    return in_box & ~(np.abs(depth - t_floor) <= 1e-4 * t_floor)  # the floor through a hole


@device
def test_the_default_camera_sees_all_of_the_solid_and_keeps_a_given_position_or_target():
    from sdfmesh.render import make_camera

    # Two balls, the small one (wider than a probe cell, 0.065) far off in a corner.
    node = sdfmesh.sphere(0.6).translate((0.2, 0.1, 0.0)) | sdfmesh.sphere(0.1).translate(
        (1.5, 1.5, 1.5))
    cam = make_camera(node, {"width": 64, "height": 48})
    rng = np.random.default_rng(5)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for centre, r in (((0.2, 0.1, 0.0), 0.6), ((1.5, 1.5, 1.5), 0.1)):
        xy, depth = cam.project(np.asarray(centre) + r * u)
        assert np.all(depth > 0) and np.all((xy >= 0) & (xy <= [64, 48]))
    placed = make_camera(node, {"position": (0.0, 0.0, 6.0)})
    assert placed.position == (0.0, 0.0, 6.0)
    aimed = make_camera(node, {"target": (0.2, 0.1, 0.0)})
    assert aimed.target == (0.2, 0.1, 0.0)


@device
def test_cli_frames_the_mandelbulb_and_not_its_loose_bounds(tmp_path):
    d = rendered_depth(tmp_path, EXAMPLES / "mandelbulb.toml")
    assert_framed(np.isfinite(d))


@device
def test_cli_frames_a_sponge_standing_on_an_unbounded_floor(tmp_path):
    from sdfmesh.render import make_camera
    from sdfmesh.scene import load_scene

    scene = sponge_on_floor_file(tmp_path)
    d = rendered_depth(tmp_path, scene)
    # The CLI's camera, to place each pixel's hit in 3D.  It is checked below
    # against the floor: if the CLI had used another camera, the floor's depth
    # would not be the ray-plane distance of these rays.
    cam = make_camera(load_scene(scene).root, {"width": 160, "height": 120})
    assert_framed(sponge_pixels(cam, d))


@device
def test_cli_explicit_camera_and_target_win_over_the_framing(tmp_path):
    scene = sponge_on_floor_file(tmp_path)
    d = rendered_depth(tmp_path, scene, "--camera", "0.5,2,6", "--target", "0,-1,0", "--fov", 50)
    cam = Camera(position=(0.5, 2.0, 6.0), target=(0.0, -1.0, 0.0), fov=50, width=160, height=120)
    assert sponge_pixels(cam, d).sum() > 100
    _, dirs = cam.rays()
    # The target is seen at the image's centre: the centre rays point at (0, -1, 0).
    centre_ray = dirs[59:61, 79:81].mean(axis=(0, 1))
    to_target = np.subtract((0.0, -1.0, 0.0), cam.position)
    assert np.dot(centre_ray / np.linalg.norm(centre_ray), to_target / np.linalg.norm(to_target)) \
        > 0.9999
