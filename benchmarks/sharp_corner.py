"""The README's picture: one corner of a Menger sponge, chamfered by marching cubes and
given back by --sharp, drawn with its triangle edges.

    python benchmarks/sharp_corner.py [--resolution 48] [--out docs/images/sharp-corner.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def draw(verts, faces, size=(520, 440)):
    import pyvista as pv

    from sdfmesh.compare import _offscreen_vtk
    from sdfmesh.geometry import polydata

    _offscreen_vtk()
    mesh = polydata(verts, faces)
    plotter = pv.Plotter(off_screen=True, window_size=size)
    plotter.set_background((0.09, 0.09, 0.11))
    plotter.add_mesh(mesh, color=(0.85, 0.72, 0.55), show_edges=True, edge_color=(0.25, 0.2, 0.15),
                     line_width=0.6, smooth_shading=False)
    plotter.camera_position = [(-1.55, 1.45, 1.75), (-0.75, 0.75, 0.75), (0, 1, 0)]
    plotter.camera.view_angle = 38
    image = plotter.screenshot(return_img=True)
    plotter.close()
    return np.asarray(image)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=48)
    ap.add_argument("--out", default="docs/images/sharp-corner.png")
    args = ap.parse_args(argv)

    from PIL import Image

    from sdfmesh import nodes
    from sdfmesh.compare import side_by_side
    from sdfmesh.exact import menger_distance
    from sdfmesh.geometry import sample_faces
    from sdfmesh.pipeline import mesh_scene

    sponge = nodes.Menger(level=2, size=2.0)
    panels, labels, caption = [], [], []
    for sharp in (False, True):
        result = mesh_scene(sponge, resolution=args.resolution, sharp=sharp)
        v = result.vertices.astype(np.float64)
        points = np.vstack([v, sample_faces(v, result.faces, 40000, seed=1)])
        error = np.abs(menger_distance(points, 2, 2.0)).max() / result.report["voxel_size"]
        panels.append(draw(result.vertices, result.faces))
        name = "--sharp" if sharp else "marching cubes (default)"
        labels.append(f"{name}: {len(result.faces):,} triangles")
        caption.append(f"{name}: largest distance to the exact sponge {error:.3f} voxels")
    caption.insert(0, f"Menger sponge level 2 at {args.resolution} cells, one corner.")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(side_by_side(panels, labels, caption)).save(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
