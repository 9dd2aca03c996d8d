"""Every node's OpenCL kernel against its float64 reference, on PoCL (or any device)."""

import numpy as np
import pytest
from conftest import catalogue, sample_box

from sdfmesh import codegen
from sdfmesh import nodes as n
from sdfmesh.grid import plan_grid
from sdfmesh.sampling import Evaluator

pytestmark = pytest.mark.device
CATALOGUE = catalogue()


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_float_kernel_matches_reference(name, runtime, rng):
    node = CATALOGUE[name]
    p = sample_box(node, 20000, rng)
    got = Evaluator(node, runtime=runtime).points(p)
    want = node.reference(p)
    err = np.abs(got - want)
    scale = np.maximum(1.0, np.abs(want))
    if name == "mandelbulb":
        # Chaotic near the set: float32 rounding grows through the iterations, so
        # hold the bulk tight and the few chaotic points to a looser bound.
        assert np.percentile(err, 99) < 1e-5
        assert err.max() < 1e-2
    else:
        assert np.all(err <= 2e-6 * scale), err.max()


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_double_kernel_matches_reference_tightly(name, runtime, rng):
    node = CATALOGUE[name]
    p = sample_box(node, 5000, rng)
    got = Evaluator(node, precision="double", runtime=runtime).points(p)
    want = node.reference(p)
    tol = 1e-9 if name == "mandelbulb" else 1e-12
    assert np.abs(got - want).max() < tol


@pytest.mark.parametrize("name", [k for k, v in CATALOGUE.items() if v.lipschitz_is_bound()])
def test_kernel_obeys_the_lipschitz_bound(name, runtime, rng):
    node = CATALOGUE[name]
    a = sample_box(node, 8000, rng)
    d = rng.normal(size=a.shape)
    d /= np.linalg.norm(d, axis=1)[:, None]
    step = 10 ** rng.uniform(-2, -0.5, len(a))  # above float32 resolution
    b = a + d * step[:, None]
    ev = Evaluator(node, precision="double", runtime=runtime)
    ratio = np.abs(ev.points(a) - ev.points(b)) / step
    assert ratio.max() <= node.lipschitz() * (1 + 1e-9)


def test_grid_kernel_matches_points_kernel(runtime, rng):
    node = CATALOGUE["menger"]
    lo, hi = node.bounds()
    grid = plan_grid(lo, hi, 37)  # 41 samples along z: two full blocks and a partial one
    ev = Evaluator(node, runtime=runtime)
    values = ev.grid(grid)
    idx = np.stack([rng.integers(0, s, 3000) for s in grid.shape], axis=1)
    got = values[idx[:, 0], idx[:, 1], idx[:, 2]]
    want = node.reference(grid.position(idx))
    assert np.abs(got - want).max() < 2e-6


def test_tie_rule_takes_the_sign_a_hair_away(runtime):
    ev = Evaluator(n.Sphere(radius=1.0), runtime=runtime)
    # Samples at spacing 0.5 from -1.5: x = -1 and x = 1 lie exactly on the sphere.
    from sdfmesh.grid import Grid
    grid = Grid(origin=np.array([-1.5, 0.0, 0.0]), h=0.5, shape=(7, 1, 1))
    raw = ev.grid(grid)
    tied = ev.grid(grid, tie=1e-3)
    assert raw[1, 0, 0] == 0 and raw[5, 0, 0] == 0
    # The shift points in +x: inward at x = -1, outward at x = +1.
    # +-tie, give or take the jitter of 1% of it that breaks exact saddle ties
    assert tied[1, 0, 0] == pytest.approx(-1e-3, rel=0.011) and tied[5, 0, 0] == pytest.approx(1e-3, rel=0.011)
    assert tied[3, 0, 0] == pytest.approx(-1.0, abs=1e-5)  # the centre, far from any tie


def test_interior_zeros_of_a_bound_stay_inside(runtime):
    """Quilez's Menger bound is exactly 0 at some interior points on cell planes."""
    from sdfmesh.grid import Grid
    from truth import menger_member

    interior_zero = np.array([-26 / 27, -21 / 27, -1 / 3])  # found on an aligned grid
    node = n.Menger(level=2)
    assert abs(node.reference(interior_zero[None])[0]) < 1e-15
    offsets = np.array([[dx, dy, dz] for dx in (-1, 1) for dy in (-1, 1) for dz in (-1, 1)])
    assert menger_member(interior_zero + 1e-6 * offsets, 2).all()  # solid all around it
    grid = Grid(origin=interior_zero, h=1 / 27, shape=(1, 1, 1))
    value = Evaluator(node, runtime=runtime).grid(grid, tie=1e-5)
    assert value[0, 0, 0] < 0


def test_source_contains_only_the_nodes_used():
    src = codegen.generate(n.Sphere()).source
    assert "sd_sphere" in src
    for absent in ("sd_menger_unit", "sd_mandelbulb", "value_noise", "sd_sierpinski_unit", "smooth_min"):
        assert absent not in src
    src = codegen.generate(n.Displace(n.Menger(level=2))).source
    assert "sd_menger_unit" in src and "value_noise" in src and "sd_mandelbulb" not in src


def test_numbers_are_params_not_source(runtime):
    a = codegen.generate(n.Menger(level=2, size=1.0) - n.Sphere(radius=0.3))
    b = codegen.generate(n.Menger(level=4, size=3.0) - n.Sphere(radius=0.7))
    assert a.source == b.source
    assert not np.array_equal(a.params, b.params)
    # So the second evaluator reuses the first one's program.
    ea = Evaluator(n.Menger(level=2, size=1.0) - n.Sphere(radius=0.3), runtime=runtime)
    eb = Evaluator(n.Menger(level=4, size=3.0) - n.Sphere(radius=0.7), runtime=runtime)
    assert ea.program is eb.program


def test_generated_source_reads_one_line_per_node():
    from sdfmesh.scene import scene_from_table

    scene = scene_from_table({"sdf": {"type": "union", "children": [
        {"type": "sphere", "radius": 1.0},
        {"type": "translate", "offset": [1, 0, 0], "children": [{"type": "box"}]}]}})
    src = codegen.generate(scene.root).source
    body = src[src.index("vreal scene_sdf"):]
    lines = [line for line in body.splitlines() if line.strip().startswith("vreal v")]
    assert len(lines) == 3  # sphere, box, union; the translate is a point line
    assert lines[0].endswith("// sdf.children[0]")
    assert lines[1].endswith("// sdf.children[1].children[0]")
    assert lines[2].endswith("// sdf")
