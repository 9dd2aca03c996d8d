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


# -- the host/device interfaces (sdfmesh/interface.py) ------------------------------------

def _declared_kernels():
    import sdfmesh.bricks  # noqa: F401  every module that declares kernels is imported
    import sdfmesh.simulate  # noqa: F401
    from sdfmesh import interface

    return interface.DECLARED


def _program_source(source: str) -> str:
    """A program holding the kernels of `source`, assembled as their users assemble it."""
    from sdfmesh.kernels import read_kernel

    scene = codegen.generate(n.Sphere(radius=1.0)).source
    if source in ("sample.cl", "simulate.cl"):
        return scene + "\n" + read_kernel(source)
    if source == "render.cl":  # as render.Renderer: its -D constants here as a header
        from sdfmesh import render

        root = n.Displace(n.Sphere(radius=1.0))  # with a scene_far, so that path builds too
        generated = codegen.generate(root)
        # The tracer is built in float only (render.Renderer; its masks are float16's), so
        # the double run checks its arguments in float too.
        header = "#undef SDF_DOUBLE\n#define SDF_DOUBLE 0\n" + "".join(
            f"#define {k} {v}\n" for k, v in render.build_defines().items())
        parts = render.program_sources(root, generated, codegen.generate_far(root))
        return header + "\n".join([generated.source, *parts])
    raise AssertionError(f"kernels of {source} are declared: say here how their program is put together")


@pytest.mark.parametrize("precision", ["float", "double"])
def test_every_declared_kernel_builds_with_the_declared_arguments(runtime, precision):
    """Each kernel in interface.py against its .cl file: the same arguments, in the same
    order, with the same names, types, address spaces and const-ness."""
    import pyopencl as cl

    info = cl.kernel_arg_info
    declared = _declared_kernels()
    sources = sorted({k.source for k in declared})
    assert {"sample.cl", "simulate.cl"} <= set(sources)
    for source in sources:
        program = runtime.build(_program_source(source), double=precision == "double",
                                options=("-cl-kernel-arg-info",))
        for kernel in (k for k in declared if k.source == source):
            built = cl.Kernel(program, kernel.name)
            assert built.num_args == len(kernel.args), kernel.name
            for i, arg in enumerate(kernel.args):
                where = f"{kernel.name} argument {i} ({arg.name})"
                # PoCL reports an argument named like a built-in (edge_hermite's `step`)
                # with a prefix.
                assert built.get_arg_info(i, info.NAME).removeprefix("_cl_") == arg.name, where
                # The type as written: `real` is reported by its typedef's name.
                type_name = built.get_arg_info(i, info.TYPE_NAME)
                assert type_name == arg.type + ("*" if arg.pointer else ""), where
                address = built.get_arg_info(i, info.ADDRESS_QUALIFIER)
                assert address == (cl.kernel_arg_address_qualifier.GLOBAL if arg.pointer
                                   else cl.kernel_arg_address_qualifier.PRIVATE), where
                qualifier = built.get_arg_info(i, info.TYPE_QUALIFIER)
                const = bool(qualifier & cl.kernel_arg_type_qualifier.CONST)
                assert const == (arg.const and arg.pointer), where  # a scalar's const is not reported


def test_a_kernel_is_bound_by_name_and_refuses_a_missing_or_unknown_argument():
    import numpy as np

    from sdfmesh.interface import ADVANCE_SPHERES, SAMPLE_POINTS

    values = SAMPLE_POINTS.values(np.float64, out="o", P="p", px="x", py="y", pz="z")
    assert values == ["o", "p", "x", "y", "z"]  # declared order, whatever the keyword order
    ints = ADVANCE_SPHERES.values(np.float32, **{a.name: 1.5 for a in ADVANCE_SPHERES.args})
    reals = [ints[ADVANCE_SPHERES.names.index(n)] for n in ("inv_l_far", "gx", "dt")]
    assert [type(v) for v in reals] == [np.float32] * 3
    assert type(ints[ADVANCE_SPHERES.names.index("max_substeps")]) is np.int32
    with pytest.raises(TypeError, match=r"missing \['pz'\]"):
        SAMPLE_POINTS.values(np.float32, out=1, P=2, px=3, py=4)
    with pytest.raises(TypeError, match=r"unknown \['q'\]"):
        SAMPLE_POINTS.values(np.float32, out=1, P=2, px=3, py=4, pz=5, q=6)


def test_lanes_comes_from_the_build_only():
    from sdfmesh.interface import LANES, build_defines
    from sdfmesh.kernels import read_kernel

    assert build_defines()["LANES"] == LANES
    for name in ("prelude.cl", "sample.cl", "simulate.cl", "render.cl"):
        assert "#define LANES" not in read_kernel(name), name


def test_a_layout_packs_by_name_and_gives_the_build_its_offsets():
    import numpy as np

    from sdfmesh.interface import Layout

    layout = Layout("S", (("origin", 3), ("max_dist", 1), ("color", 3)))
    assert layout.defines() == {"S_ORIGIN": 0, "S_MAX_DIST": 3, "S_COLOR": 4} and layout.size == 7
    packed = layout.pack(np.float32, color=(5, 6, 7), origin=(0, 1, 2), max_dist=3)
    assert packed.dtype == np.float32 and packed.tolist() == [0, 1, 2, 3, 5, 6, 7]
    with pytest.raises(TypeError, match=r"missing \['color'\]"):
        layout.pack(np.float32, origin=(0, 1, 2), max_dist=3)
    with pytest.raises(ValueError):
        layout.pack(np.float32, origin=(0, 1), max_dist=3, color=(1, 2, 3))  # a slot's width
