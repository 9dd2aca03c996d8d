"""`sdfmesh info`: a scene's tree, bounds, Lipschitz bound, grid and device, without meshing."""

from __future__ import annotations

from ..errors import SdfmeshError
from . import options

TREE_CHILDREN_SHOWN = 8  # a union of 20,000 spheres is not 40,000 lines of output


def add_parser(subparsers):
    i = subparsers.add_parser("info", help="show a scene's tree, bounds, Lipschitz bound and device")
    i.add_argument("scene")
    i.add_argument("--source", action="store_true", help="print the generated OpenCL source")
    options.add_set(i)
    options.add_quiet(i)
    return i


def run(args) -> int:
    from ..codegen import generate
    from ..memory import (BYTES_PER_TRIANGLE, BYTES_PER_TRIANGLE_MANIFOLD3D, estimate_peak_bytes,
                          format_bytes)
    from ..pipeline import plan, scene_bounds
    from ..runtime import choose_device, list_devices
    from ..scene import load_scene

    scene = load_scene(args.scene, args.set)
    if args.source:
        print(generate(scene.root).source)
        return 0
    root = scene.root
    print(f"scene     {scene.source}")
    print("tree")
    _print_tree(root, "  ")
    lo, hi = scene_bounds(scene)
    print(f"bounds    [{_vec(lo)}] .. [{_vec(hi)}]")
    kind = {"exact": "an exact distance", "bound": "a distance bound",
            "estimate": "a distance estimate, not a strict bound"}[root.distance_kind()]
    print(f"lipschitz {root.lipschitz():.6g} ({kind})")
    gen = generate(root)
    print(f"kernel    {len(gen.params)} params, node files: {', '.join(gen.files) or 'none'}")
    try:
        grid = plan(scene)
        itemsize = 8 if scene.mesh.precision == "double" else 4
        print(f"grid      resolution {scene.mesh.resolution}: {grid.shape[0]}x{grid.shape[1]}x"
              f"{grid.shape[2]} samples, voxel {grid.h:.6g}; meshing holds one brick "
              f"({format_bytes(estimate_peak_bytes(grid, itemsize))}) and the mesh (about "
              f"{BYTES_PER_TRIANGLE + BYTES_PER_TRIANGLE_MANIFOLD3D} bytes a triangle)")
    except SdfmeshError as e:
        print(f"grid      {e}")
    try:
        print(f"device    {choose_device(list_devices()).label}")
    except SdfmeshError as e:
        print(f"device    none: {e}")
    return 0


def _vec(v) -> str:
    return ", ".join(f"{x:.6g}" for x in v)


def _print_tree(node, indent):
    values = ", ".join(f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in node.values.items())
    print(f"{indent}{node.type_name}({values})  L={node.lipschitz():.4g}")
    for c in node.children[:TREE_CHILDREN_SHOWN]:
        _print_tree(c, indent + "  ")
    hidden = len(node.children) - TREE_CHILDREN_SHOWN
    if hidden > 0:
        print(f"{indent}  ... and {hidden:,} more children")
