"""`sdfmesh mesh`: a scene to a checked, closed mesh file (and a JSON report)."""

from __future__ import annotations

import sys

from ..errors import UsageError
from . import options


def add_parser(subparsers):
    m = subparsers.add_parser("mesh", help="mesh a scene into a checked, closed mesh file")
    m.add_argument("scene", help=options.SCENE_HELP)
    m.add_argument("-o", "--output", required=True,
                   help="mesh file; the suffix picks the format: .stl .glb .gltf .obj .ply .3mf")
    options.add_resolution(m, "cells along the longest edge of the padded bounds")
    options.add_report(m, "write a JSON report of the mesh here")
    m.add_argument("--precision", choices=("float", "double"), help="precision of the SDF kernels")
    options.add_max_memory(m, "memory budget, e.g. 1.5G (default: 70%% of what is free)")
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
    m.add_argument("--refine", action="store_true",
                   help="with --sharp: split the faces that stand more than 0.02 voxel off the "
                        "surface (roundings and grooves tighter than two voxels) and move the "
                        "new vertices onto it; no face turns over or passes through another")
    m.add_argument("--tolerance", metavar="T|Nvox",
                   help="simplify the mesh within this distance (scene units, or e.g. 0.25vox "
                        "in voxels), keeping its topology: flat faces become few triangles")
    m.add_argument("--project", action="store_true",
                   help="move vertices onto the surface along the gradient (smooth shapes)")
    m.add_argument("--remove-specks", action="store_true",
                   help="drop parts under 2 voxels of volume (sampling specks at sharp tips)")
    options.add_set(m)
    options.add_quiet(m)
    return m


def run(args) -> int:
    from ..errors import ValidationError
    from ..export import check_output_path
    from ..memory import format_bytes
    from ..pipeline import mesh_scene
    from ..progress import Progress
    from ..scene import load_scene

    options.check_resolution(args)
    budget = options.max_memory(args)
    scene = load_scene(args.scene, args.set)
    out = check_output_path(args.output)  # refuse a bad path before the work, not after
    options.check_report(args)
    progress = Progress(enabled=False if args.quiet else None)
    thicken = None
    if args.thicken is not None:
        thicken = "auto" if args.thicken == "auto" else _number("--thicken", args.thicken)
    client = None
    if args.dask:
        from ..distributed import connect

        client = connect(args.dask)
        if not args.quiet and getattr(client, "dashboard_link", None):
            print(f"sdfmesh: Dask dashboard at {client.dashboard_link}", file=sys.stderr)
    try:
        result = mesh_scene(scene, resolution=args.resolution, precision=args.precision,
                            max_memory=budget, progress=progress, thicken=thicken,
                            remove_specks=args.remove_specks, method=args.method,
                            project=args.project, mesher=args.mesher, threads=args.threads,
                            check=args.check, client=client, sharp=args.sharp,
                            refine=args.refine, tolerance=args.tolerance,
                            stream_to=_streamed_output(client, out, args))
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
    options.write_report(args, result.report)
    if failed:
        raise failed
    if not args.quiet:
        r = result.report
        state = "closed manifold" if check.manifold else "NOT a closed manifold: " + "; ".join(check.problems)
        smaller = _simplified_note(r)
        print(f"wrote {out}: {check.triangles:,} triangles{smaller}, {state}, genus {check.genus}, "
              f"{check.components} component(s), volume {check.volume:.6g}, "
              f"{r['timings']['total']:.2f} s, peak memory {format_bytes(r['peak_memory_bytes'])}"
              + (f"; report {args.report}" if args.report else ""))
    return 0


def _simplified_note(report: dict) -> str:
    """How far the simplified mesh is from the surface, as measured (or "")."""
    s = report.get("simplified")
    if not s or "hausdorff_to_sdf_voxels" not in s:
        return ""
    if report.get("distance_kind") == "estimate":  # |f| / L is no distance there
        return (f" (simplified from {s['triangles_before']:,}; the meshed surface lies within "
                f"{s['meshed_surface_to_mesh_voxels']:.3g} voxel of it, |f| / L up to "
                f"{s['mesh_to_sdf_voxels']:.3g} voxel: the scene's distance is an estimate)")
    return (f" (simplified from {s['triangles_before']:,}, measured within "
            f"{s['hausdorff_to_sdf_voxels']:.3g} voxel of the surface)")


def _streamed_output(client, out, args):
    """Where a cluster's mesh streams brick by brick: its file, unless the mesh is
    simplified or refined; the simplified bricks are small, and held whole they get the
    last pass over their seams and manifold3d's check, as in one process; a refined
    mesh is held whole for its refinement."""
    held_whole = args.tolerance is not None or args.refine
    return out if client is not None and not held_whole else None


def _number(flag: str, text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{flag}: expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise UsageError(f"{flag}: must be a finite number >= 0, got {text}")
    return value
