"""Meshing a scatter of spheres: one union of 1,000 and of 20,000 translated spheres.

    python benchmarks/bench_scatter.py                       # 1k and 20k spheres at 128 and 256
    python benchmarks/bench_scatter.py --counts 1000 --resolutions 96

The spheres sit on a jittered lattice filling [-1, 1]^3, one per cell, with radii of
25-35% of the cell and at least a fifth of a cell apart, so none overlap: the solid's
volume is the sum of theirs and its components are the spheres, and the table holds the
mesh against both (a sphere under about 2 voxels across may vanish).  The union's
children share one structure, so the kernel evaluates them in one loop over a table of
their numbers (sdfmesh/codegen.py); unrolled, 20,000 of them made a 1.7 MB program that
PoCL failed to build (and so did 1,000).  Prints a Markdown table; seconds are
mesh_scene's wall time, OpenCL build included.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sdfmesh
from sdfmesh import nodes as n
from sdfmesh.runtime import default_runtime


def scatter(count: int, seed: int = 0):
    """(union of `count` spheres, their total volume)."""
    rng = np.random.default_rng(seed)
    k = int(np.ceil(count ** (1 / 3)))
    cells = np.array([(i, j, m) for i in range(k) for j in range(k) for m in range(k)])
    cells = cells[rng.choice(len(cells), count, replace=False)]
    spacing = 2.0 / k
    radius = spacing * rng.uniform(0.25, 0.35, count)
    room = 0.4 * spacing - radius  # inside its cell, a fifth of a cell from its neighbours
    centre = -1 + spacing * (cells + 0.5) + rng.uniform(-1, 1, (count, 3)) * room[:, None]
    union = n.Union(*[n.Sphere(radius=float(r)).translate(tuple(map(float, c)))
                      for c, r in zip(centre, radius)])
    return union, float(4 / 3 * np.pi * np.sum(radius ** 3))


def measure(count: int, resolution: int) -> dict:
    union, volume = scatter(count)
    start = time.perf_counter()
    result = sdfmesh.mesh_scene(union, resolution=resolution)
    check = result.check
    seconds = time.perf_counter() - start
    return {"spheres": count, "resolution": resolution, "seconds": seconds,
            "triangles": check.triangles, "closed": check.manifold,
            "components": check.components, "volume_error": check.volume / volume - 1,
            "voxels_per_radius": float(np.mean([c.children[0].radius for c in union.children]))
            / result.grid.h}


def table(rows, device: str) -> str:
    lines = [f"Meshing a union of spheres on {device}.", "",
             "| spheres | resolution | seconds | triangles | closed | components | "
             "voxels per radius | volume error |",
             "|--------:|-----------:|--------:|----------:|:------:|-----------:|"
             "------------------:|-------------:|"]
    for r in rows:
        lines.append(f"| {r['spheres']:,} | {r['resolution']} | {r['seconds']:.2f} | "
                     f"{r['triangles']:,} | {'yes' if r['closed'] else 'NO'} | "
                     f"{r['components']:,} | {r['voxels_per_radius']:.1f} | "
                     f"{100 * r['volume_error']:+.2f}% |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--counts", type=int, nargs="+", default=[1000, 20000])
    p.add_argument("--resolutions", type=int, nargs="+", default=[128, 256])
    args = p.parse_args(argv)
    device = default_runtime().info.label
    sdfmesh.mesh_scene(n.Sphere(), resolution=16)  # warm: the common kernels' builds
    rows = [measure(c, r) for c in args.counts for r in args.resolutions]
    print(table(rows, device))


if __name__ == "__main__":
    main()
