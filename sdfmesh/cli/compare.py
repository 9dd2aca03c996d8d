"""`sdfmesh compare`: the mesh and the ray-marched SDF, side by side, with measurements."""

from __future__ import annotations

import sys

from ..errors import UsageError
from . import options

DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480


def add_parser(subparsers):
    c = subparsers.add_parser("compare", help="compare a mesh with the ray-marched SDF, side by side")
    c.add_argument("scene", help=options.SCENE_HELP)
    c.add_argument("-o", "--output", required=True, help="the side-by-side image (.png)")
    c.add_argument("--mesh", help="an existing mesh file to compare (default: mesh the scene)")
    c.add_argument("--sharp", action="store_true", help="mesh with --sharp, as `sdfmesh mesh` does")
    c.add_argument("--refine", action="store_true",
                   help="mesh with --refine too (with --sharp), as `sdfmesh mesh` does")
    c.add_argument("--tolerance", metavar="T|Nvox",
                   help="mesh and simplify within T, as `sdfmesh mesh --tolerance` does")
    options.add_resolution(c, "meshing resolution; distances are reported in its voxels")
    options.add_report(c, "write the measurements as JSON here")
    c.add_argument("--width", type=int, help=f"width of each panel (default {DEFAULT_WIDTH})")
    c.add_argument("--height", type=int, help=f"height of each panel (default {DEFAULT_HEIGHT})")
    c.add_argument("--camera", metavar="X,Y,Z", help="camera position (default: frames the scene)")
    c.add_argument("--target", metavar="X,Y,Z", help="point looked at (default: the bounds' centre)")
    c.add_argument("--up", metavar="X,Y,Z", help="the direction shown upward (default 0,1,0)")
    c.add_argument("--fov", type=float, help="vertical field of view in degrees (default 45)")
    options.add_set(c)
    options.add_quiet(c, "no summary")
    from .render import SETTING_FLAGS
    c.set_defaults(**{dest: None for dest in SETTING_FLAGS})  # lighting from the scene's [render]
    return c


def run(args) -> int:
    from ..compare import compare_scene, summary
    from ..export import check_output_path
    from ..render import make_camera, settings_from_table, view_from_table, write_png
    from ..scene import load_scene
    from .render import _settings_from_flags, _view_from_flags

    options.check_resolution(args)
    out = check_output_path(args.output, {".png": "png"})
    options.check_report(args)
    scene = load_scene(args.scene, args.set)
    view = {"width": DEFAULT_WIDTH, "height": DEFAULT_HEIGHT, **view_from_table(scene.render),
            **_view_from_flags(args)}
    camera = make_camera(scene.root, view)
    settings = _settings_from_flags(args, settings_from_table(scene.render))
    mesh_options = {"sharp": args.sharp, "refine": args.refine, "tolerance": args.tolerance}
    if args.mesh and (args.sharp or args.refine or args.tolerance):
        raise UsageError("--mesh: the file is compared as it is; --sharp, --refine and "
                         "--tolerance are for meshing the scene")
    mesh = _load_mesh(args.mesh) if args.mesh else None
    result = compare_scene(scene, resolution=args.resolution, mesh=mesh, camera=camera,
                           settings=settings, mesh_options=mesh_options)
    write_png(out, result.image)
    if args.mesh:
        result.report["mesh"]["file"] = args.mesh
    options.write_report(args, result.report)
    for warning in result.report["warnings"]:
        print(f"sdfmesh: warning: {warning}", file=sys.stderr)
    if not args.quiet:
        print(f"wrote {out}" + (f" and {args.report}" if args.report else "") + ": "
              + summary(result.report))
    return 0


def _load_mesh(path):
    from pathlib import Path

    import numpy as np
    import trimesh

    if not Path(path).is_file():
        raise UsageError(f"--mesh: no such file {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds for unreadable files
        raise UsageError(f"--mesh: cannot read {path} as a mesh ({e})") from None
    if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
        raise UsageError(f"--mesh: {path} has no triangles")
    verts, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    if Path(path).suffix.lower() == ".stl":
        # An STL repeats every corner for each of its triangles: the copies of one point
        # are one vertex (exact copies only, so that nothing is closed that was not).  Other
        # formats keep their own indexing (two parts touching at a point stay apart).
        verts, index = np.unique(verts, axis=0, return_inverse=True)
        faces = index.reshape(-1)[faces]
    return verts, faces
