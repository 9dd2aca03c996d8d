"""Export speed and memory: sdfmesh's direct STL, PLY and GLB writers against trimesh's.

    python benchmarks/bench_export.py                    # 12.8 M triangles, 3 runs
    python benchmarks/bench_export.py --triangles 1e6 --runs 1

The mesh is a UV sphere of about 6.4 M vertices and 12.8 M triangles, in the
arrays meshing produces (float64 vertices, int32 faces).  Each writer writes the
file the way `write_mesh` does: through `atomic_write` (temporary file, fsync,
rename) into a folder on /tmp, so "seconds" includes the disk.  "encode s" is the
same writer into /dev/null: the CPU's share alone.  Peak extra memory is
tracemalloc's peak above the arrays themselves, during a write to /dev/null.
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from sdfmesh import export

FORMATS = ["stl", "ply", "glb"]
NEW = {"stl": export.write_stl, "ply": export.write_ply, "glb": export.write_glb}


def uv_sphere(triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed-in-u grid on the unit sphere: rings of `around` vertices, two triangles a cell."""
    around = int(round((triangles * 0.8) ** 0.5 / 2)) * 2  # cells about 1.25 : 1
    rings = triangles // (2 * around) + 1
    theta = np.linspace(0.01, np.pi - 0.01, rings)[:, None]
    phi = np.linspace(0, 2 * np.pi, around, endpoint=False)[None, :]
    verts = np.stack(np.broadcast_arrays(np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                                         np.cos(theta)), -1).reshape(-1, 3)
    grid = np.arange(rings * around, dtype=np.int32).reshape(rings, around)
    a, b = grid[:-1], np.roll(grid, -1, axis=1)[:-1]
    c, d = b + around, a + around
    faces = np.stack([np.stack([a, c, b], -1), np.stack([a, d, c], -1)], 2).reshape(-1, 3)
    return verts, faces


def writers(fmt: str, verts: np.ndarray, faces: np.ndarray) -> dict:
    def new(f):
        NEW[fmt](f, verts, faces)

    def old(f):  # what write_mesh did before: a trimesh object, then its exporter
        export.to_trimesh(verts, faces).export(file_obj=f, file_type=fmt)

    return {"sdfmesh": new, "trimesh": old}


def to_disk(folder: Path, fmt: str, write) -> tuple[float, int]:
    path = folder / f"mesh.{fmt}"
    start = time.perf_counter()
    export.atomic_write(path, write)
    seconds = time.perf_counter() - start
    size = path.stat().st_size
    path.unlink()
    return seconds, size


def to_null(write) -> float:
    with open("/dev/null", "wb") as f:
        start = time.perf_counter()
        write(f)
        return time.perf_counter() - start


def peak_memory(write) -> int:
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        with open("/dev/null", "wb") as f:
            write(f)
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


def measure(folder: Path, fmt: str, write, runs: int) -> dict:
    disk = [to_disk(folder, fmt, write) for _ in range(runs)]
    return {"seconds": statistics.median(s for s, _ in disk), "bytes": disk[0][1],
            "encode": statistics.median(to_null(write) for _ in range(runs)),
            "memory": peak_memory(write)}


def table(results: dict) -> str:
    rows = ["| format | writer | seconds (median) | encode s | MB written | MB/s "
            "| peak extra MB | time new/old | memory new/old |", "|---" * 9 + "|"]
    for fmt, by_writer in results.items():
        old = by_writer["trimesh"]
        for name, r in by_writer.items():
            mb = r["bytes"] / 1e6
            ratios = (f"{r['seconds'] / old['seconds']:.2f} | {r['memory'] / old['memory']:.3f}"
                      if name != "trimesh" else "1 | 1")
            rows.append(f"| {fmt.upper()} | {name} | {r['seconds']:.2f} | {r['encode']:.2f} "
                        f"| {mb:.0f} | {mb / r['seconds']:.0f} | {r['memory'] / 1e6:.1f} "
                        f"| {ratios} |")
    return "\n".join(rows)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--triangles", type=float, default=12.8e6)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--dir", default="/tmp", help="where the files go (default /tmp)")
    args = parser.parse_args(argv)
    verts, faces = uv_sphere(int(args.triangles))
    print(f"{len(verts):,} vertices ({verts.dtype}), {len(faces):,} triangles ({faces.dtype}); "
          f"{platform.processor() or platform.machine()}, numpy {np.__version__}\n")
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_export.", dir=args.dir) as folder:
        for fmt in FORMATS:
            results[fmt] = {name: measure(Path(folder), fmt, write, args.runs)
                            for name, write in writers(fmt, verts, faces).items()}
    print(table(results))


if __name__ == "__main__":
    main()
