"""Hostile input through the command line (issue 14): scenes that are too deep, too wide,
too long to record or not closed are refused early and cleanly, or done."""

import json

import numpy as np
import pytest

from sdfmesh import cli, codegen
from sdfmesh import nodes as n
from sdfmesh.nodes import MAX_DEPTH, MAX_NODES
from sdfmesh.sampling import Evaluator

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parent.parent / "examples"


def run(argv, capsys):
    """(exit code, stderr) of one command."""
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def calls_to(monkeypatch, module, name) -> list:
    """Record every call of module.name (still made): "refused before X" is then a fact
    about the mechanism, not a time that depends on the machine."""
    real, calls = getattr(module, name), []

    def spy(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)
    monkeypatch.setattr(module, name, spy)
    return calls


def chain_of_headers(levels: int) -> str:
    """translate inside translate ... `levels` deep around a sphere, as [[...]] headers:
    the header of level k names k tables, so 3,000 levels make a 40 MB file."""
    parts = []
    for k in range(levels - 1):
        key = "sdf" + ".children" * k
        parts.append(f"{'[' + key + ']' if k == 0 else '[[' + key + ']]'}\n"
                     'type = "translate"\noffset = [0.0, 0.0, 0.001]\n')
    parts.append(f"[[sdf{'.children' * (levels - 1)}]]\ntype = \"sphere\"\nradius = 0.5\n")
    return "\n".join(parts)


def chain_inline(levels: int) -> str:
    node = '{type = "sphere", radius = 0.5}'
    for _ in range(levels - 1):
        node = '{type = "translate", offset = [0, 0, 0.001], children = [' + node + "]}"
    return f"sdf = {node}\n"


# -- deep nesting ----------------------------------------------------------------------

@pytest.mark.parametrize("form", ["headers", "inline"])
@pytest.mark.parametrize("command", ["mesh", "info"])
def test_a_scene_3000_levels_deep_is_refused_at_once(form, command, tmp_path, capsys,
                                                     monkeypatch):
    from sdfmesh import scene

    path = tmp_path / "deep.toml"
    path.write_text(chain_of_headers(3000) if form == "headers" else chain_inline(3000))
    argv = [command, path] + (["-o", tmp_path / "out.stl"] if command == "mesh" else [])
    parsed = calls_to(monkeypatch, scene.tomllib, "loads")
    built = calls_to(monkeypatch, scene, "scene_from_table")
    code, err = run(argv, capsys)
    assert code == 2, err
    assert "nesting" in err and f"{MAX_DEPTH} levels" in err and "Traceback" not in err
    if form == "headers":  # the path, shortened, and where in the file
        assert "sdf.children.children...children: " in err and "line " in err
    # Before: 18 s building nodes, then a RecursionError.  Now no node is built, and the
    # headers form (a 40 MB file) is refused before it is even parsed.
    assert not built and (form == "inline" or not parsed)
    assert not (tmp_path / "out.stl").exists()


def test_a_scene_just_past_the_limit_is_refused_with_its_path(tmp_path, capsys):
    path = tmp_path / "deep.toml"
    path.write_text(chain_inline(150))  # parsed by tomllib, refused before any node is built
    code, err = run(["info", path], capsys)
    assert code == 2
    assert (f"sdf.children[0].children[0]...children[0]: nesting deeper than {MAX_DEPTH} levels "
            f"({MAX_DEPTH + 1} here)") in err


@pytest.mark.device
def test_a_scene_at_the_depth_limit_meshes(tmp_path, capsys):
    path, out, report = tmp_path / "deep.toml", tmp_path / "deep.stl", tmp_path / "r.json"
    path.write_text(chain_of_headers(MAX_DEPTH))
    code, err = run(["mesh", path, "-o", out, "--resolution", 16, "--report", report], capsys)
    assert code == 0, err
    r = json.loads(report.read_text())
    assert r["manifold"] and r["components"] == 1
    assert r["bounds"][1][2] == pytest.approx(0.5 + 0.001 * (MAX_DEPTH - 1), abs=0.05)
    assert run(["info", path], capsys)[0] == 0


def test_the_dsl_refuses_a_deep_chain_and_keeps_a_chain_of_unions_flat():
    shape = n.Sphere(radius=0.5)
    for _ in range(MAX_DEPTH - 1):
        shape = shape.translate((0, 0, 0.001))
    with pytest.raises(n.SceneError, match=f"translate: nesting deeper than {MAX_DEPTH} levels"):
        shape.translate((0, 0, 0.001))
    many = n.Sphere(radius=0.1)
    for i in range(1, 300):
        many = many | n.Sphere(radius=0.1).translate((0.01 * i, 0, 0))
    assert type(many) is n.Union and len(many.children) == 300 and many.depth == 3


# -- wide unions -----------------------------------------------------------------------

def nested_clusters(path, cells=(7, 6, 6), per=80, seed=14):
    """A union of 20,160 spheres: in each lattice cell a large sphere and 79 smaller ones
    wholly inside it, all shuffled.  The union is exactly the 252 large spheres (inside a
    containing sphere, the smaller one's distance is never lower), which do not touch."""
    rng = np.random.default_rng(seed)
    k = np.array(cells)
    spacing = 2.0 / k.max()
    centres = (np.array([(i, j, m) for i in range(k[0]) for j in range(k[1])
                         for m in range(k[2])]) - (k - 1) / 2) * spacing
    big = spacing * rng.uniform(0.3, 0.4, len(centres))
    spheres = []
    for c, big_r in zip(centres, big):
        spheres.append((c, big_r))
        r = big_r * rng.uniform(0.1, 0.9, per - 1)
        d = rng.normal(size=(per - 1, 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        spheres += [(c + di * (big_r - ri) * rng.uniform(0, 0.99), ri) for di, ri in zip(d, r)]
    lines = ['[sdf]\ntype = "union"\n']
    for i in rng.permutation(len(spheres)):
        c, r = spheres[i]
        x, y, z, r = (float(v) for v in (*c, r))  # plain floats: NumPy's repr is not TOML
        lines.append(f'[[sdf.children]]\ntype = "translate"\noffset = [{x!r}, {y!r}, '
                     f'{z!r}]\n[[sdf.children.children]]\ntype = "sphere"\nradius = {r!r}\n')
    path.write_text("\n".join(lines))
    return len(spheres), len(big), 4 / 3 * np.pi * np.sum(big ** 3)


@pytest.mark.device
def test_a_union_of_20000_spheres_meshes_closed_with_the_right_volume(tmp_path, capsys):
    path, out, report = tmp_path / "scatter.toml", tmp_path / "scatter.stl", tmp_path / "r.json"
    spheres, parts, volume = nested_clusters(path)
    assert spheres > 20_000
    code, err = run(["mesh", path, "-o", out, "--resolution", 64, "--report", report], capsys)
    assert code == 0, err  # before: exit 3, the OpenCL program (1.7 MB) failed to build
    r = json.loads(report.read_text())
    assert r["manifold"] and r["components"] == parts
    # Marching cubes at about 3 voxels per radius cuts a few per cent off each sphere.
    assert -0.08 < r["volume"] / volume - 1 < 0


def test_more_nodes_than_the_limit_are_refused_before_parsing(tmp_path, capsys, monkeypatch):
    from sdfmesh import scene

    parsed = calls_to(monkeypatch, scene.tomllib, "loads")
    path = tmp_path / "wide.toml"
    sphere = ('[[sdf.children]]\ntype = "translate"\noffset = [0.0, 0.0, 0.0]\n'
              '[[sdf.children.children]]\ntype = "sphere"\nradius = 0.1\n')
    path.write_text('[sdf]\ntype = "union"\n' + sphere * (MAX_NODES // 2 + 1))
    code, err = run(["mesh", path, "-o", tmp_path / "o.stl"], capsys)
    assert code == 2 and f"more than {MAX_NODES:,} nodes" in err and "Traceback" not in err
    assert not parsed  # tomllib alone takes about 3 s over this file


def test_more_distinct_structure_than_a_kernel_holds_is_refused_before_building(tmp_path, capsys):
    # 45 children, each a chain of k translates: no two share a structure, so no loop.
    children = []
    for k in range(45):
        node = {"type": "sphere", "radius": 0.1}
        for _ in range(k):
            node = {"type": "translate", "offset": [0.001, 0, 0], "children": [node]}
        children.append(node)
    from sdfmesh.scene import scene_from_table

    root = scene_from_table({"sdf": {"type": "union", "children": children}}).root
    with pytest.raises(n.SceneError, match=f"sdfmesh builds at most {codegen.MAX_LINES:,}"):
        codegen.generate(root)
    path = tmp_path / "distinct.toml"
    path.write_text(f"sdf = {toml_inline({'type': 'union', 'children': children})}\n")
    code, err = run(["info", path], capsys)
    assert code == 2 and "lines; sdfmesh builds at most" in err


def toml_inline(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_inline(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(toml_inline(v) for v in value) + "]"
    return json.dumps(value)  # strings and numbers are written alike in both


# -- long simulations ------------------------------------------------------------------

def test_a_trajectory_too_long_for_memory_is_refused_with_what_fits(tmp_path, capsys,
                                                                   monkeypatch):
    from sdfmesh import simulate

    from sdfmesh import scene

    monkeypatch.setattr(simulate, "default_memory_budget", lambda: 2 ** 30)  # not what is free now
    loaded = calls_to(monkeypatch, scene, "load_scene")
    out = tmp_path / "t.npz"
    code, err = run(["simulate", EXAMPLES / "menger.toml", "--seconds", "1e9",
                              "--trajectory", out], capsys)
    assert code == 2 and "Traceback" not in err  # before: a MemoryError traceback, exit 1
    assert "--seconds 1e+09: recording 24,000,000,001 frames of 200 spheres" in err
    assert "more than the memory budget of 1.0 GiB" in err and "frames fit: --seconds" in err
    assert not loaded and not out.exists()  # refused from the flags alone, before any work
    # What it says fits, does (at --fps 24, a frame every 10 steps of 1/240 s), and a
    # recording a frame longer would not.
    longest = float(err.split("frames fit: --seconds ")[1].split()[0])
    fits = int(err.split("; ")[1].split(" frames fit")[0].replace(",", ""))
    assert simulate.check_trajectory_fits(longest, 1 / 240, 10, 200) <= fits
    with pytest.raises(simulate.UsageError, match="memory budget"):
        simulate.check_trajectory_fits(longest + 2 / 24, 1 / 240, 10, 200)


# -- comparing against an open mesh -----------------------------------------------------

@pytest.mark.device
def test_compare_says_when_the_mesh_is_not_closed(tmp_path, capsys):
    import trimesh
    from PIL import Image

    mesh = tmp_path / "open.stl"
    trimesh.Trimesh(vertices=[[0, 0, 0.9], [0.5, 0, 0.9], [0, 0.5, 0.9]], faces=[[0, 1, 2]],
                    process=False).export(mesh)
    out, report = tmp_path / "c.png", tmp_path / "c.json"
    common = [EXAMPLES / "menger.toml", "--set", "sdf.level=1", "--resolution", 24,
              "--width", 96, "--height", 72]
    code, err = run(["compare", *common, "--mesh", mesh, "-o", out, "--report", report], capsys)
    assert code == 0  # a foreign mesh is still compared
    r = json.loads(report.read_text())
    assert r["mesh"]["closed"] is False and r["mesh"]["boundary_edges"] == 3
    assert any("NOT closed" in w and "Hausdorff" in w for w in r["warnings"])
    assert "warning: The mesh is NOT closed" in err
    red = _caption_warning_pixels(Image.open(out), panel_height=72)
    code, _ = run(["compare", *common, "-o", out, "--report", report], capsys)  # its own mesh
    assert code == 0 and json.loads(report.read_text())["warnings"] == []
    assert red > 50 and _caption_warning_pixels(Image.open(out), panel_height=72) == 0


@pytest.mark.device
def test_compare_reads_an_exported_stl_as_the_closed_mesh_it_is(tmp_path, capsys):
    """An STL keeps no shared vertices: each triangle has its own three corners.  Read
    back, the copies of a corner are one vertex again, so sdfmesh's own STL is closed."""
    out, report = tmp_path / "c.png", tmp_path / "c.json"
    common = [EXAMPLES / "menger.toml", "--set", "sdf.level=1", "--resolution", 24]
    assert run(["mesh", *common, "-o", tmp_path / "m.stl", "-q"], capsys)[0] == 0
    code, err = run(["compare", *common, "--mesh", tmp_path / "m.stl", "--width", 96,
                     "--height", 72, "-o", out, "--report", report], capsys)
    assert code == 0 and "NOT closed" not in err
    r = json.loads(report.read_text())
    assert r["mesh"]["closed"] is True and r["mesh"]["boundary_edges"] == 0
    assert r["mesh"]["genus"] == 5 and r["warnings"] == []


def _caption_warning_pixels(image, panel_height) -> int:
    """Red text pixels in the caption under the panels (the depth panel has reds of its own)."""
    rgb = np.asarray(image.convert("RGB")).astype(int)[22 + panel_height:]
    return int(np.sum((rgb[..., 0] > 200) & (rgb[..., 1] < 120) & (rgb[..., 2] < 120)))


# -- wide nodes in the kernel: the loops and their skipping against the reference ----------

def wide_catalogue():
    rng = np.random.default_rng(1414)

    def spheres(count, spread=1.0, r=(0.02, 0.2)):
        return [n.Sphere(radius=float(rng.uniform(*r)))
                .translate(tuple(rng.uniform(-spread, spread, 3))) for _ in range(count)]

    boxes = [n.Box(size=tuple(rng.uniform(0.05, 0.3, 3))).rotate(tuple(rng.normal(size=3)),
                                                                  float(rng.uniform(0, 180)))
             .translate(tuple(rng.uniform(-1, 1, 3))) for _ in range(40)]
    sponges = [n.Menger(level=1, size=0.3).translate(tuple(rng.uniform(-1, 1, 3)))
               for _ in range(10)]  # not exact: their boxes are never trusted
    clusters = [n.Union(*spheres(10, 0.2)).translate(tuple(rng.uniform(-1, 1, 3)))
                for _ in range(12)]  # a loop inside a loop
    return {
        "union": n.Union(n.Torus(), n.Plane(offset=-0.5), *spheres(3000), *boxes, *sponges,
                         *clusters),
        "intersection": n.Intersection(*[n.Box(size=(1.5, 1.5, 1.5)).rotate((0, 1, 0), 10.0 * i)
                                         for i in range(9)]),
        "difference": n.Difference(n.Box(size=(1.8, 1.8, 1.8)), *spheres(30, 0.9, (0.1, 0.3))),
        "smooth_union": n.SmoothUnion(*spheres(12, 0.5, (0.1, 0.3)), n.Box(), *spheres(9, 0.5),
                                      k=0.2),
    }


WIDE = wide_catalogue()


def wide_points(node, rng, count=20000):
    lo, hi = (np.clip(b, -1.5, 1.5) for b in node.bounds())
    return rng.uniform(lo - 0.2, hi + 0.2, (count, 3))


@pytest.mark.device
@pytest.mark.parametrize("name", list(WIDE))
def test_wide_nodes_loop_in_the_kernel_and_match_the_reference(name, runtime):
    node, rng = WIDE[name], np.random.default_rng(7)
    source = codegen.generate(node).source
    assert "for (int i1 = " in source and len(source.splitlines()) < 400
    p = wide_points(node, rng)
    want = node.reference(p)
    got = Evaluator(node, runtime=runtime).points(p)
    assert np.all(np.abs(got - want) <= 2e-6 * np.maximum(1.0, np.abs(want)))
    got = Evaluator(node, precision="double", runtime=runtime).points(p[:5000])
    assert np.abs(got - want[:5000]).max() < 1e-12


@pytest.mark.device
def test_a_wide_union_keeps_its_lipschitz_bound_in_the_kernel(runtime):
    node, rng = WIDE["union"], np.random.default_rng(8)
    a = wide_points(node, rng, 8000)
    d = rng.normal(size=a.shape)
    d /= np.linalg.norm(d, axis=1)[:, None]
    step = 10 ** rng.uniform(-2, -0.5, len(a))
    ev = Evaluator(node, precision="double", runtime=runtime)
    ratio = np.abs(ev.points(a) - ev.points(a + d * step[:, None])) / step
    assert ratio.max() <= node.lipschitz() * (1 + 1e-9)


def test_a_loop_has_its_structure_in_the_source_and_its_numbers_in_the_params():
    rng = np.random.default_rng(3)

    def scatter(count):
        return n.Union(*[n.Sphere(radius=float(rng.uniform(0.1, 0.2))).translate(
            tuple(rng.uniform(-1, 1, 3))) for _ in range(count)])

    a, b = codegen.generate(scatter(500)), codegen.generate(scatter(500))
    assert a.source == b.source and not np.array_equal(a.params, b.params)
    assert codegen.generate(scatter(501)).source != a.source  # the count is structure
    assert len(a.source) < len(codegen.generate(n.Sphere()).source) + 3000
