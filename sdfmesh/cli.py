"""`sdfmesh mesh | info | devices | render | compare | simulate | bench | view`.

Exit codes: 0 done; 1 the mesh failed validation and was not written;
2 a mistake in the scene, the flags or the request (too large, nothing to mesh);
3 OpenCL is missing or a program failed to build; 4 an output could not be
written (nothing partial is left); 130 interrupted (nothing partial is left).
"""

from __future__ import annotations

import argparse
import json
import sys

from . import __version__
from .errors import SdfmeshError, UsageError

EXIT_INTERRUPTED = 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sdfmesh", description="Signed-distance fractals to closed meshes.")
    p.add_argument("--version", action="version", version=f"sdfmesh {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    m = sub.add_parser("mesh", help="mesh a scene into a checked, closed mesh file")
    m.add_argument("scene", help="scene file (.toml)")
    m.add_argument("-o", "--output", required=True,
                   help="mesh file; the suffix picks the format: .stl .glb .gltf .obj .ply .3mf")
    m.add_argument("--resolution", type=int, help="cells along the longest edge of the padded bounds")
    m.add_argument("--report", help="write a JSON report of the mesh here")
    m.add_argument("--precision", choices=("float", "double"), help="precision of the SDF kernels")
    m.add_argument("--max-memory", help="memory budget, e.g. 1.5G (default: 70%% of what is free)")
    m.add_argument("--force", action="store_true", help="write the mesh even if it fails validation")
    m.add_argument("--thicken", metavar="D|auto",
                   help="grow the solid by D before meshing ('auto': 1.5 voxels), e.g. to join "
                        "the Sierpinski tetrahedron's point-touching pieces into one printable part")
    m.add_argument("--method", choices=("auto", "sparse", "dense"), default="auto",
                   help="sparse (auto, the default): skip the parts of the grid that cannot hold "
                        "surface; dense: sample all of it (the same mesh)")
    m.add_argument("--mesher", choices=("flying-edges", "skimage"), default="flying-edges",
                   help="marching cubes: VTK's Flying Edges on threads (default) or "
                        "scikit-image's, the reference")
    m.add_argument("--threads", type=int, help="threads for Flying Edges (default: one per core)")
    m.add_argument("--check", choices=("full", "own", "strict"), default="full",
                   help="full (default): the marching-cubes certificate and manifold3d's "
                        "closedness check; own: the certificate alone; strict: also the general "
                        "edge-sorting check and manifold3d's full Manifold() constructor")
    m.add_argument("--dask", metavar="local:N|ADDRESS",
                   help="run the bricks on a Dask cluster: local:N starts N worker processes "
                        "here, an address such as tcp://127.0.0.1:8786 uses a running scheduler")
    m.add_argument("--sharp", action="store_true",
                   help="give the solid's edges and corners back (Hermite data: the SDF's "
                        "gradients at the crossings) instead of marching cubes' chamfers")
    m.add_argument("--tolerance", metavar="T|Nvox",
                   help="simplify the mesh within this distance (scene units, or e.g. 0.25vox "
                        "in voxels), keeping its topology: flat faces become few triangles")
    m.add_argument("--project", action="store_true",
                   help="move vertices onto the surface along the gradient (smooth shapes)")
    m.add_argument("--remove-specks", action="store_true",
                   help="drop parts under 2 voxels of volume (sampling specks at sharp tips)")
    _common(m)

    i = sub.add_parser("info", help="show a scene's tree, bounds, Lipschitz bound and device")
    i.add_argument("scene")
    i.add_argument("--source", action="store_true", help="print the generated OpenCL source")
    _common(i)

    sub.add_parser("devices", help="list the OpenCL devices sdfmesh can use")

    # `bench` has its own parser (sdfmesh/bench.py); main() hands it the rest of the line.
    sub.add_parser("bench", add_help=False,
                   help="meshing speed against error, all methods side by side "
                        "(sdfmesh bench --help for its options)")

    from . import compare_cli, render_cli, simulate_cli, view_cli
    render_cli.add_parser(sub)
    compare_cli.add_parser(sub)
    simulate_cli.add_parser(sub)
    view_cli.add_parser(sub)
    return p


def _common(p):
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scene value, e.g. --set sdf.level=2 (repeatable)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress and no summary")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:
        args = argparse.Namespace(command="bench", bench_args=argv[1:])
    else:
        args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except SdfmeshError as e:
        print(f"sdfmesh: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("sdfmesh: interrupted; no output was written", file=sys.stderr)
        return EXIT_INTERRUPTED


def cmd_mesh(args) -> int:
    from .errors import ValidationError
    from .export import atomic_write, check_output_path
    from .meshing import format_bytes, parse_bytes
    from .pipeline import mesh_scene
    from .progress import Progress
    from .scene import load_scene

    if args.resolution is not None and args.resolution < 8:
        raise UsageError(f"--resolution must be >= 8, got {args.resolution}")
    budget = parse_bytes(args.max_memory) if args.max_memory else None
    scene = load_scene(args.scene, args.set)
    out = check_output_path(args.output)  # refuse a bad path before the work, not after
    if args.report:
        check_output_path(args.report, formats={".json": "json"})
    progress = Progress(enabled=False if args.quiet else None)
    thicken = None
    if args.thicken is not None:
        thicken = "auto" if args.thicken == "auto" else _number("--thicken", args.thicken)
    client = None
    if args.dask:
        from .distributed import connect

        client = connect(args.dask)
        if not args.quiet and getattr(client, "dashboard_link", None):
            print(f"sdfmesh: Dask dashboard at {client.dashboard_link}", file=sys.stderr)
    try:
        result = mesh_scene(scene, resolution=args.resolution, precision=args.precision,
                            max_memory=budget, progress=progress, thicken=thicken,
                            remove_specks=args.remove_specks, method=args.method,
                            project=args.project, mesher=args.mesher, threads=args.threads,
                            check=args.check, client=client, sharp=args.sharp,
                            tolerance=args.tolerance,
                            stream_to=out if client is not None else None)
    finally:
        if client is not None and args.dask.startswith("local:"):
            cluster = client.cluster
            client.close()
            cluster.close()
    failed = None
    try:  # written while manifold3d finishes its check; kept only if the check passes
        result.write(out, force=args.force)
    except ValidationError as e:
        failed = e
    for warning in result.report["warnings"]:
        print(f"sdfmesh: warning: {warning}", file=sys.stderr)
    check = result.check
    result.report["written"] = failed is None
    if args.report:
        payload = json.dumps(result.report, indent=2).encode()
        atomic_write(args.report, lambda f: f.write(payload))
    if failed:
        raise failed
    if not args.quiet:
        r = result.report
        state = "closed manifold" if check.manifold else "NOT a closed manifold: " + "; ".join(check.problems)
        print(f"wrote {out}: {check.triangles:,} triangles, {state}, genus {check.genus}, "
              f"{check.components} component(s), volume {check.volume:.6g}, "
              f"{r['timings']['total']:.2f} s, peak memory {format_bytes(r['peak_memory_bytes'])}"
              + (f"; report {args.report}" if args.report else ""))
    return 0


def _number(flag: str, text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{flag}: expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise UsageError(f"{flag}: must be a finite number >= 0, got {text}")
    return value


def cmd_info(args) -> int:
    from .codegen import generate
    from .meshing import (BYTES_PER_TRIANGLE, BYTES_PER_TRIANGLE_MANIFOLD3D, estimate_peak_bytes,
                          format_bytes)
    from .pipeline import plan, scene_bounds
    from .runtime import choose_device, list_devices
    from .scene import load_scene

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


TREE_CHILDREN_SHOWN = 8  # a union of 20,000 spheres is not 40,000 lines of output


def _print_tree(node, indent):
    values = ", ".join(f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in node.values.items())
    print(f"{indent}{node.type_name}({values})  L={node.lipschitz():.4g}")
    for c in node.children[:TREE_CHILDREN_SHOWN]:
        _print_tree(c, indent + "  ")
    hidden = len(node.children) - TREE_CHILDREN_SHOWN
    if hidden > 0:
        print(f"{indent}  ... and {hidden:,} more children")


def cmd_devices(args) -> int:
    from .runtime import choose_device, list_devices

    devices = list_devices()
    chosen = choose_device(devices)
    for d in devices:
        mark = "*" if d == chosen else " "
        print(f"{mark} {d.platform_index}:{d.device_index}  {d.kind:<4} {d.name}  "
              f"[{d.platform}, {d.version}]  {d.compute_units} units, "
              f"{d.global_memory / 2 ** 30:.1f} GiB, double: {'yes' if d.double else 'no'}")
    print("* = used; choose another with SDFMESH_DEVICE=PLATFORM:DEVICE or a part of its name")
    return 0


def cmd_render(args) -> int:
    from .render_cli import run

    return run(args)


def cmd_compare(args) -> int:
    from .compare_cli import run

    return run(args)


def cmd_bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(args.bench_args)


def cmd_view(args) -> int:
    from .view_cli import run

    return run(args)


def cmd_simulate(args) -> int:
    from .simulate_cli import run

    return run(args)


COMMANDS = {"mesh": cmd_mesh, "info": cmd_info, "devices": cmd_devices, "render": cmd_render,
            "compare": cmd_compare, "simulate": cmd_simulate, "bench": cmd_bench, "view": cmd_view}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
