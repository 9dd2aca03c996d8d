"""The tracer's local bounds (the displacement stand-in, over-relaxed steps) against truth.

The stand-in of a displaced scene (Node.far_tree: the scene without its noise, whose
distance is within the noise's amplitude of the scene's) is checked against the float64
references and random pairs of points, without OpenCL.  The tracer that steps by it is
checked, ray by ray, against a dense float64 search of the scene's reference along each
ray: no hit lies beyond the first point inside, and no ray that passes through the solid
misses it.  The cases are the hard ones for large steps: thin noise features, rays that
graze a displaced surface, and a strong domain warp; shadow rays as well.
"""

import numpy as np
import pytest

import sdfmesh
from sdfmesh import nodes as n
from sdfmesh.camera import Camera
from sdfmesh.codegen import generate, generate_far
from sdfmesh.render import MAX_RELAX, Light, Renderer, RenderSettings
from sdfmesh.sampling import Evaluator

device = pytest.mark.device


def displaced_trees():
    """Trees whose stand-in leaves out one or more displacements, with their slack e."""
    rock = sdfmesh.displace(sdfmesh.sphere(1.0), amplitude=0.12, frequency=1.5, octaves=5,
                            warp=0.4, seed=7)
    twice = sdfmesh.displace(sdfmesh.displace(sdfmesh.torus(0.8, 0.3), amplitude=0.05,
                                              frequency=4.0, octaves=3), amplitude=0.02,
                             frequency=9.0, octaves=2, seed=3)
    scaled = twice.rotate((1.0, 1.0, 0.0), 35.0).scale(1.5)
    cut = sdfmesh.box((1.6, 1.2, 1.4)) - rock.translate((0.4, 0.3, 0.2))
    blended = sdfmesh.smooth_union(rock, sdfmesh.box((0.6, 2.0, 0.6)), k=0.2)
    floor = n.Union(rock.translate((0.0, 1.0, 0.0)), n.Plane(normal=(0.0, 1.0, 0.0), offset=0.0))
    return [("rock", rock, 0.12), ("twice", twice, 0.07), ("scaled", scaled, 0.105),
            ("cut", cut, 0.12), ("blended", blended, 0.12), ("floor", floor, 0.12)]


@pytest.mark.parametrize("name,node,slack", displaced_trees(), ids=lambda v: v if isinstance(v, str) else "")
def test_the_stand_in_is_within_its_slack_and_obeys_its_own_lipschitz_bound(name, node, slack):
    rng = np.random.default_rng(16)
    tree, e = node.far_tree()
    assert e == pytest.approx(slack)
    assert not any(isinstance(m, n.Displace) for m in tree.walk())  # the noise is left out
    p = rng.uniform(-1.6, 1.6, (20000, 3))
    assert np.all(np.abs(node.reference(p) - tree.reference(p)) <= e * (1 + 1e-12))
    # ... and its bound is the base's (1 here), not the scene's.
    assert tree.lipschitz() == 1.0 < node.lipschitz()
    d = rng.normal(size=p.shape)
    d /= np.linalg.norm(d, axis=1)[:, None]
    step = 10 ** rng.uniform(-3, 0, len(p))
    ratio = np.abs(tree.reference(p + step[:, None] * d) - tree.reference(p)) / step
    assert ratio.max() <= tree.lipschitz() * (1 + 1e-9)


def test_a_scene_without_displacement_has_no_stand_in_and_the_mesher_never_sees_one():
    assert generate_far(sdfmesh.menger(level=2)) is None
    assert generate_far(sdfmesh.sphere(1.0) | sdfmesh.box((1.0, 2.0, 1.0))) is None
    rock = displaced_trees()[0][1]
    far = generate_far(rock)
    assert far.lipschitz == 1.0 and far.slack == pytest.approx(0.12)
    assert "scene_far" in far.source and "fbm" not in far.source
    assert "scene_far" not in generate(rock).source  # sampling and meshing are unchanged


# -- truth along the rays ----------------------------------------------------------------------
def first_inside(node, o, d, t0, t1, step):
    """A dense float64 search: the first sample t in [t0, t1] where the reference is <= 0,
    inf where there is none.  o, d: (N, 3)."""
    count = int(np.ceil((t1 - t0) / step)) + 1
    first = np.full(len(o), np.inf)
    for start in range(0, count, 256):  # blocks of samples, to bound memory
        ts = t0 + step * np.arange(start, min(count, start + 256))
        p = o[:, None, :] + ts[None, :, None] * d[:, None, :]
        inside = node.reference(p.reshape(-1, 3)).reshape(len(o), len(ts)) <= 0
        found = inside.any(axis=1) & np.isinf(first)
        first[found] = ts[inside[found].argmax(axis=1)]
    return first


def eager(renderer: Renderer) -> Renderer:
    """Over-relaxed steps and cones on, whatever the scene (the renderer leaves them off
    for L = 1 bounds, where they do not pay): the checks then cover them everywhere."""
    if renderer.stepping == "bounds":
        renderer.relax, renderer.cones = MAX_RELAX, True
    return renderer


def plain(**kw):
    return RenderSettings(lights=(Light(direction=(0.3, 1.0, 0.5)),), shadows="none",
                          hit_tolerance=1e-3, **kw)


def check_never_stepped_through(node, cam, t0, t1, step=2e-3, least_hits=100):
    o, d = (a.reshape(-1, 3) for a in cam.rays())
    first = first_inside(node, o, d, t0, t1, step)
    for stepping in ("bounds", "lipschitz"):
        result = eager(Renderer(node, stepping=stepping)).render(cam, plain())
        depth, hit = result.depth.ravel().astype(float), result.hit.ravel()
        assert result.out_of_steps == 0, stepping
        assert hit.sum() >= least_hits, stepping
        crosses = np.isfinite(first)
        with np.errstate(invalid="ignore"):
            beyond = hit & crosses & (depth > first * (1 + result.tolerance) + 1e-5)
        assert not beyond.any(), f"{stepping}: {beyond.sum()} hits beyond the first point inside"
        assert not (~hit & crosses).any(), f"{stepping}: {(~hit & crosses).sum()} rays passed through"
        # A hit where the search saw no crossing is within the tolerance of the surface.
        graze = hit & ~crosses
        p = o[graze] + depth[graze, None] * d[graze]
        assert np.all(node.reference(p) < result.tolerance * depth[graze] + 1e-5)
    return first


@device
def test_thin_noise_features_are_never_stepped_through():
    # A slab 0.08 thick displaced by up to 0.05 at high frequency: thin walls and spikes,
    # holes where the noise eats through it, seen from above at an angle.
    node = sdfmesh.displace(sdfmesh.box((2.0, 0.08, 2.0)), amplitude=0.05, frequency=5.0,
                            octaves=4, seed=11)
    cam = Camera(position=(0.3, 1.6, 1.9), target=(0.0, 0.0, 0.0), fov=40, width=28, height=28)
    first = check_never_stepped_through(node, cam, 1.5, 3.8)
    assert (~np.isfinite(first)).sum() > 10  # some rays pass through holes or miss the slab


@device
def test_rays_grazing_a_displaced_surface_are_never_stepped_through():
    # A displaced floor seen from just above it: the rays meet it at a few degrees, where
    # a step the length of the distance runs furthest along the surface.
    floor = n.Plane(normal=(0.0, 1.0, 0.0), offset=0.0)
    node = sdfmesh.displace(n.Intersection(floor, sdfmesh.box((6.0, 6.0, 6.0))), amplitude=0.08,
                            frequency=3.0, octaves=4, seed=2)
    cam = Camera(position=(0.0, 0.2, 2.8), target=(0.0, 0.05, 0.0), fov=30, width=24, height=24)
    check_never_stepped_through(node, cam, 0.0, 6.0, step=2.5e-3)


@device
def test_a_strong_domain_warp_is_never_stepped_through():
    node = sdfmesh.displace(sdfmesh.sphere(0.8), amplitude=0.25, frequency=2.5, octaves=3,
                            warp=1.0, seed=5)
    assert node.lipschitz() > 20
    cam = Camera(position=(0.2, 0.4, 2.7), target=(0.0, 0.0, 0.0), fov=42, width=24, height=24)
    check_never_stepped_through(node, cam, 1.4, 3.9)


@device
def test_exact_shapes_are_not_over_relaxed_into_the_solid():
    # Over-relaxed steps on exact distances: a union of boxes and spheres with gaps
    # narrower than the steps taken beside them.
    node = (sdfmesh.box((0.5, 0.5, 0.5)).translate((-0.4, 0.0, 0.0))
            | sdfmesh.sphere(0.26).translate((0.34, 0.0, 0.0))
            | sdfmesh.box((0.04, 1.2, 0.04)).translate((0.0, 0.0, 0.3)))
    cam = Camera(position=(0.2, 0.5, 2.5), target=(0.0, 0.0, 0.0), fov=40, width=32, height=32)
    check_never_stepped_through(node, cam, 1.5, 3.5, least_hits=60)


@device
def test_hard_shadows_of_a_displaced_ball_fall_where_the_dense_search_says():
    """A noisy ball above a floor, lit by one sun.  With only diffuse light, a floor pixel
    is dark exactly where its shadow ray meets the ball."""
    ball = sdfmesh.displace(sdfmesh.sphere(0.45), amplitude=0.1, frequency=3.0, octaves=4,
                            warp=0.3, seed=9).translate((0.0, 0.7, 0.0))
    floor = n.Intersection(n.Plane(normal=(0.0, 1.0, 0.0), offset=0.0),
                           sdfmesh.box((4.0, 4.0, 4.0)))
    node = n.Union(ball, floor)
    sun = np.array([0.8, 1.0, 0.0]) / np.linalg.norm([0.8, 1.0, 0.0])
    cam = Camera(position=(-0.6, 1.6, 2.0), target=(-0.5, 0.0, 0.0), fov=50, width=40,
                 height=40)
    settings = RenderSettings(lights=(Light(direction=tuple(sun)),), shadows="hard",
                              ambient=0.0, specular=0.0, diffuse=1.0, hit_tolerance=1e-3)
    o, d = (a.reshape(-1, 3) for a in cam.rays())
    for stepping in ("bounds", "lipschitz"):
        result = eager(Renderer(node, stepping=stepping)).render(cam, settings)
        depth = result.depth.ravel().astype(float)
        p = o + depth[:, None] * d
        on_floor = result.hit.ravel() & (np.abs(p[:, 1]) < 1e-3)
        towards = np.tile(sun, (on_floor.sum(), 1))
        # Truth: does the ray from the floor point toward the sun meet the ball?  Rays
        # that pass within 0.02 of it are left out (the hit tolerance decides there).
        start = p[on_floor] + 0.01 * towards
        blocked = np.isfinite(first_inside(ball, start, towards, 0.0, 2.0, 2e-3))
        clearance = np.min([ball.reference(start + t * towards)
                            for t in np.arange(0, 2.0, 2e-3)], axis=0)
        lit = result.rgb.reshape(-1, 3)[on_floor].max(axis=1) > 0
        assert blocked.sum() > 30 and (clearance > 0.02).sum() > 30
        assert not np.any(lit & blocked), f"{stepping}: lit where the ball blocks the light"
        assert np.all(lit[clearance > 0.02]), f"{stepping}: dark where the light is clear"


@device
def test_a_bumpy_surface_does_not_shadow_itself_where_the_light_is_clear():
    """The rock lit from behind the camera: every lit-facing pixel whose shadow ray (past
    its first 0.02) clears the rock by 1.5 hit tolerances is lit.  Its SDF's gradient is often below 1,
    so a shadow ray that starts a couple of tolerances off the surface is closer to it,
    in SDF terms, than the hit tolerance: it must not count as blocked there."""
    node = displaced_trees()[0][1]
    cam = Camera(position=(1.8, 1.5, 2.3), target=(0.0, 0.0, 0.0), fov=45, width=96, height=96)
    sun = np.asarray(cam.position) / np.linalg.norm(cam.position)
    settings = RenderSettings(lights=(Light(direction=tuple(sun)),), shadows="hard",
                              ambient=0.0, specular=0.0, diffuse=1.0)
    o, d = (a.reshape(-1, 3) for a in cam.rays())
    result = Renderer(node).render(cam, settings)
    hit = result.hit.ravel()
    normals = result.normals.reshape(-1, 3)[hit]
    facing = normals @ sun > 0.2
    p = (o + result.depth.ravel().astype(float)[:, None] * d)[hit][facing]
    towards = np.tile(sun, (len(p), 1))
    clearance = np.min([node.reference(p + t * towards) for t in np.arange(0.02, 2.5, 2e-3)],
                       axis=0)
    lit = result.rgb.reshape(-1, 3)[hit][facing].max(axis=1) > 0
    clear = clearance > 1.5 * result.tolerance * result.depth[result.hit].max()
    assert clear.sum() > 200
    assert np.all(lit[clear]), f"{(~lit[clear]).sum()} pixels shadow themselves"


@device
def test_the_checks_have_teeth_a_stand_in_without_its_slack_steps_through():
    """Stepping by the base's distance as if the noise added nothing (e = 0) passes
    through the bumps that stick out of the base: the checks above would see it."""
    node = sdfmesh.displace(sdfmesh.sphere(0.8), amplitude=0.25, frequency=2.5, octaves=3,
                            warp=1.0, seed=5)
    cam = Camera(position=(0.2, 0.4, 2.7), target=(0.0, 0.0, 0.0), fov=42, width=24, height=24)
    o, d = (a.reshape(-1, 3) for a in cam.rays())
    first = first_inside(node, o, d, 1.4, 3.9, 2e-3)
    renderer = Renderer(node)
    params = renderer.far.params.astype(np.float32)
    params[-1] = 0.0  # the slack e is the stand-in's last number
    renderer._far_params = renderer._input(params)
    result = renderer.render(cam, plain())
    depth, hit = result.depth.ravel().astype(float), result.hit.ravel()
    with np.errstate(invalid="ignore"):
        beyond = (hit & (depth > first * (1 + result.tolerance) + 1e-5)) | (~hit & np.isfinite(first))
    assert beyond.sum() > 10


# -- the Mandelbulb's whole-power form is the same function ------------------------------------
@device
@pytest.mark.parametrize("power", [8.0, 7.0, 7.5])
def test_the_mandelbulb_kernel_matches_its_reference_for_whole_and_fractional_powers(power, runtime):
    node = sdfmesh.mandelbulb(power=power, iterations=8)
    p = np.random.default_rng(3).uniform(-1.3, 1.3, (5000, 3))
    got = Evaluator(node, precision="double", runtime=runtime).points(p)
    assert np.abs(got - node.reference(p)).max() < 1e-9


# -- cones: a tile's rays share their first steps ------------------------------------------
@device
@pytest.mark.parametrize("scene", ["rock", "poles"])
def test_every_ray_of_a_tile_is_free_of_surface_up_to_the_tiles_cone_start(scene):
    """Where the cone of a 4 x 4 tile stops, none of the tile's rays (pixel centres and
    tile corners) has met the solid yet: a dense float64 search along each says so."""
    if scene == "rock":
        node = displaced_trees()[0][1]
        cam = Camera(position=(1.8, 1.5, 2.3), target=(0.0, 0.0, 0.0), fov=45, width=24, height=16)
        t0 = 1.2  # the rock's bounds are further than this from the camera
    else:  # thin poles in front of a wall: the cones pass beside them
        poles = n.Union(*(sdfmesh.box((0.03, 2.0, 0.03)).translate((x, 0.0, 0.6))
                          for x in (-0.5, -0.2, 0.1, 0.4)))
        node = n.Union(poles, sdfmesh.box((3.0, 3.0, 0.1)).translate((0.0, 0.0, -0.5)))
        cam = Camera(position=(0.1, 0.2, 2.5), target=(0.0, 0.0, 0.0), fov=50, width=24, height=16)
        t0 = 1.5
    w, h = cam.width, cam.height
    renderer = eager(Renderer(node))
    starts = renderer.cone_starts(cam, plain())
    assert starts.shape == (h // 4, w // 4)
    # Pixel centres and the tile corners, as rays from the camera.
    forward, right, up = cam.image_plane()
    ys, xs = np.mgrid[0:h * 2 + 1, 0:w * 2 + 1] / 2.0  # every half pixel, corners included
    ndc_x, ndc_y = 2 * xs / w - 1, 1 - 2 * ys / h
    d = forward + ndc_x[..., None] * np.asarray(right) + ndc_y[..., None] * np.asarray(up)
    d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
    o = np.tile(np.asarray(cam.position, dtype=float), (len(d), 1))
    assert np.all(node.reference(o + t0 * d) > 0)
    first = first_inside(node, o, d, t0, 5.0, 2e-3).reshape(xs.shape)
    last_y, last_x = h // 4 - 1, w // 4 - 1
    tile_y = np.minimum((ys // 4).astype(int), last_y)
    tile_x = np.minimum((xs // 4).astype(int), last_x)
    # A sample on a tile's edge belongs to both tiles: it must be free before either start.
    for dy in (0, -1):
        for dx in (0, -1):
            ty = np.clip(np.where(ys % 4 == 0, tile_y + dy, tile_y), 0, last_y)
            tx = np.clip(np.where(xs % 4 == 0, tile_x + dx, tile_x), 0, last_x)
            assert np.all(starts[ty, tx] <= first + 1e-5)
    hits = np.isfinite(first[1::2, 1::2])  # pixel centres
    assert hits.sum() > 100
    assert np.median(starts[tile_y[1::2, 1::2], tile_x[1::2, 1::2]][hits]
                     / first[1::2, 1::2][hits]) > 0.5  # the cones do skip most of the way


# -- the Mandelbulb's ball: rays end where they leave it ---------------------------------------
@pytest.mark.parametrize("power", [2.0, 3.0, 6.0, 7.5, 8.0, 12.0, 16.0])
def test_outside_the_mandelbulbs_ball_the_estimate_is_above_the_tolerance(power):
    node = sdfmesh.mandelbulb(power=power, iterations=8)
    r0 = n.mandelbulb_escape_radius(power)
    assert r0 ** power - r0 >= 2 and (r0 - 1e-9) ** power - (r0 - 1e-9) < 2
    # The proof's step: the floor g grows on [R0, 2], so past R0 it is least at R0.
    r = np.linspace(r0, 2.0, 20001)
    assert r0 == 2.0 or np.all(np.diff(n.mandelbulb_escape_floor(power, r)) > 0)
    at_r0 = float(n.mandelbulb_escape_floor(power, r0))
    rng = np.random.default_rng(int(power * 10))
    for tol in (1e-4, 1e-2, at_r0, 0.3, np.log(2.0)):
        centre, radius = node.surface_ball(tol)
        assert radius == (r0 if tol <= at_r0 else 2.0)
        d = rng.normal(size=(40000, 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        # Just outside the sphere (where the estimate is least) and on out past 2.
        rho = radius * (1 + 10 ** rng.uniform(-9, 0.5, len(d)))
        assert node.reference(centre + rho[:, None] * d).min() >= tol
    assert node.surface_ball(0.7) is None  # just past 2 the estimate is ln 2: no ball above it


@device
def test_a_frame_gets_the_ball_for_the_largest_tolerance_it_draws_at():
    """The tolerance grows with distance, up to max_distance: the ball is chosen for that,
    padded as the box is.  Scenes that know no ball get an infinite radius."""
    from sdfmesh.render import SETTINGS

    cam = Camera(position=(1.7, 1.4, 2.2), target=(0.0, 0.0, 0.0), fov=45, width=96, height=72)
    renderer = Renderer(sdfmesh.mandelbulb(power=8.0, iterations=8))
    pad = 1e-3 * renderer.radius

    def radius(**kw):
        s, _, _ = renderer._pack(cam, RenderSettings(**kw), kw.get("hit_tolerance", 1e-3))
        return float(s[SETTINGS.offset("ball_radius")])

    r0 = n.mandelbulb_escape_radius(8.0)
    assert radius(max_distance=10.0) == pytest.approx(r0 + pad, rel=1e-6)  # tolerance 0.01
    assert radius(max_distance=100.0) == pytest.approx(2.0 + pad, rel=1e-6)  # 0.1 > g(R0)
    assert radius(max_distance=10.0, hit_tolerance=0.1) == np.inf  # 1 > ln 2
    assert Renderer(sdfmesh.menger(level=2)).surface_ball is None


@device
def test_rays_that_end_at_the_mandelbulbs_ball_see_what_the_full_march_sees():
    """Shadow rays end where they leave the ball, primary and reflected rays are cut to it:
    the picture (diffuse light and hard shadows: lit or dark per pixel, and a mirror
    bounce) and the depths are the same as with rays marched to the clip box's far side;
    a ball too small to hold the bulb changes them."""
    node = sdfmesh.mandelbulb(power=8.0, iterations=8)
    cam = Camera(position=(1.7, 1.4, 2.2), target=(0.0, 0.0, 0.0), fov=45, width=96, height=72)
    sun = Light(direction=(-0.5, 1.0, 0.6))
    settings = RenderSettings(lights=(sun,), shadows="hard", ambient=0.0, specular=0.0,
                              diffuse=1.0, reflection_depth=1)
    results = {}
    for ball in ("ball", "none", "too small"):
        renderer = Renderer(node)
        if ball == "none":
            renderer.surface_ball = None
        elif ball == "too small":
            renderer.surface_ball = lambda tol: (np.zeros(3), 1.0)
        results[ball] = renderer.render(cam, settings)
    with_ball, full = results["ball"], results["none"]
    assert with_ball.hits > 2000 and (with_ball.rgb[with_ball.hit].max(axis=-1) == 0).sum() > 50
    assert np.array_equal(with_ball.status, full.status)
    assert np.array_equal(with_ball.depth, full.depth, equal_nan=True)
    assert np.array_equal(with_ball.rgb, full.rgb)
    assert not np.array_equal(results["too small"].rgb, full.rgb)
