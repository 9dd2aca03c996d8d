"""Error-bounded simplification, side by side: size, time, memory, measured distance, genus.

    python benchmarks/bench_simplify.py                      # the four scenes at 256 cells
    python benchmarks/bench_simplify.py --resolution 128 --scenes menger-sharp rock
    python benchmarks/bench_simplify.py --out benchmarks/results/simplify.md

Every method gets the same mesh and the same tolerance (0.25 voxel unless
--tolerance says otherwise):

- sdfmesh bricks+final: sdfmesh.simplify on 128-cell bricks (the mesh cut by
  triangle centroid, each brick's cut boundary locked), welded back, then one
  pass over the whole with the bricks' face_error.  The cut itself is not timed.
- sdfmesh whole: sdfmesh.simplify on the whole mesh at once.
- sdfmesh whole+curved: the same with curved=True (manifold3d's edge collapse
  after the flat pass; its distance is that library's promise, not a bound).
- manifold3d: Manifold(mesh).simplify(tolerance).
- meshoptimizer: simplify with SIMPLIFY_ERROR_ABSOLUTE at the tolerance, no
  target count.
- fast-simplification: no error parameter, so it is given the triangle count
  sdfmesh bricks+final reached (its distance at that size is what it shows).

Measured, by code independent of sdfmesh.simplify:
- distance: both ways, from dense samples on each mesh (vertices, edge
  midpoints, a few random points per triangle) to the other, exact
  point-to-triangle distance (VTK vtkImplicitPolyDataDistance), in voxels;
- genus and closedness: sdfmesh.validate.check_mesh's own edge counting;
- peak memory: the growth of the resident set while the method runs (each
  method runs in a forked child process, so C++ allocations count too).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import sys
import time

import numpy as np

SCENES = {  # name: (example file, sharp)
    "menger-sharp": ("examples/menger.toml", True),
    "menger-mc": ("examples/menger.toml", False),
    "rock": ("examples/rock.toml", False),
    "part": ("examples/part.toml", True),
}
BRICK_CELLS = 128


# -- methods ------------------------------------------------------------------

def cut_into_bricks(vertices, faces, voxel, cells=BRICK_CELLS):
    """(global vertex ids, local faces, locked) per brick: faces by centroid, the cut locked."""
    centroid = vertices[faces].astype(np.float64).mean(axis=1)
    origin = vertices.min(axis=0).astype(np.float64) - 0.5 * voxel
    index = np.floor((centroid - origin) / (cells * voxel)).astype(np.int64)
    key = (index[:, 0] * 4096 + index[:, 1]) * 4096 + index[:, 2]
    order = np.argsort(key, kind="stable")
    _, starts = np.unique(key[order], return_index=True)
    out = []
    for s, e in zip(starts, np.r_[starts[1:], len(order)]):
        piece = faces[order[s:e]]
        used, inverse = np.unique(piece, return_inverse=True)
        local = inverse.reshape(-1, 3).astype(np.int64)
        n = np.int64(len(used))
        start, end = local.ravel(), local[:, [1, 2, 0]].ravel()
        forward = np.sort(start * n + end)
        backward = end * n + start
        found = np.searchsorted(forward, backward)
        has_twin = forward[np.minimum(found, len(forward) - 1)] == backward
        locked = np.zeros(len(used), bool)
        locked[start[~has_twin]] = True
        locked[end[~has_twin]] = True
        out.append((used, local, locked))
    return out


def run_bricks_then_final(vertices, faces, tolerance, bricks):
    from sdfmesh.simplify import simplify

    t = time.perf_counter()
    welded, errors = [], []
    for used, local, locked in bricks:
        s = simplify(vertices[used], local, tolerance, locked=locked)
        welded.append(used[s.source_vertex[s.faces]])
        errors.append(s.face_error)
    welded = np.concatenate(welded)
    brick_time = time.perf_counter() - t
    final = simplify(vertices, welded, tolerance, face_error=np.concatenate(errors))
    note = (f"{len(bricks)} bricks -> {len(welded)} triangles in {brick_time:.2f} s, "
            f"final pass {time.perf_counter() - t - brick_time:.2f} s, "
            f"bound {final.info['error_bound'] / tolerance:.2f} T")
    return final.vertices, final.faces, note


def run_whole(vertices, faces, tolerance, curved=False):
    from sdfmesh.simplify import simplify

    s = simplify(vertices, faces, tolerance, curved=curved)
    note = f"bound {s.info['error_bound'] / tolerance:.2f} T, attempts {s.info['attempts']}"
    if curved:
        note += f", curved: {s.info.get('curved_pass')}"
    return s.vertices, s.faces, note


def run_manifold3d(vertices, faces, tolerance):
    import manifold3d

    mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(vertices, np.float32),
                           tri_verts=np.ascontiguousarray(faces, np.uint32))
    out = manifold3d.Manifold(mesh).simplify(tolerance).to_mesh()
    return (np.asarray(out.vert_properties)[:, :3].astype(np.float64),
            np.asarray(out.tri_verts, np.int64), "")


def run_meshoptimizer(vertices, faces, tolerance):
    import meshoptimizer

    positions = np.ascontiguousarray(vertices, np.float32)
    indices = np.ascontiguousarray(faces, np.uint32).ravel()
    destination = np.zeros_like(indices)
    count = meshoptimizer.simplify(destination, indices, positions, target_index_count=0,
                                   target_error=tolerance,
                                   options=meshoptimizer.SIMPLIFY_ERROR_ABSOLUTE)
    return vertices, destination[:count].reshape(-1, 3).astype(np.int64), ""


def run_fast_simplification(vertices, faces, tolerance, target_count):
    import fast_simplification

    points, triangles = fast_simplification.simplify(
        np.asarray(vertices, np.float64), np.asarray(faces, np.int32), target_count=target_count)
    return points, np.asarray(triangles, np.int64), f"target_count {target_count}"


# -- measures -----------------------------------------------------------------

def compact(vertices, faces):
    used, inverse = np.unique(faces, return_inverse=True)
    return np.asarray(vertices, np.float64)[used], inverse.reshape(-1, 3)


def surface_samples(vertices, faces, per_face, seed=0):
    rng = np.random.default_rng(seed)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    r = rng.random((len(faces), per_face, 2))
    flip = r.sum(axis=2) > 1
    r[flip] = 1 - r[flip]
    inside = a[:, None] + r[..., :1] * (b - a)[:, None] + r[..., 1:] * (c - a)[:, None]
    return np.concatenate([vertices, (a + b) / 2, (b + c) / 2, (c + a) / 2,
                           inside.reshape(-1, 3)])


def hausdorff(v1, f1, v2, f2, samples=1_000_000):
    """Both ways, from about `samples` points on each mesh (exact distances, VTK)."""
    from sdfmesh.geometry import exact_distance_to_mesh

    per1 = max(1, int(np.ceil(samples / max(len(f1), 1))) - 3)
    per2 = max(1, int(np.ceil(samples / max(len(f2), 1))) - 3)
    forward = exact_distance_to_mesh(surface_samples(v1, f1, min(per1, 64)), v2, f2).max()
    backward = exact_distance_to_mesh(surface_samples(v2, f2, min(per2, 64), seed=1), v1, f1).max()
    return max(forward, backward)


def topology(vertices, faces):
    from sdfmesh.validate import check_mesh

    c = check_mesh(vertices, faces, use_manifold3d=False)
    ok = c.manifold and c.watertight
    return c.genus, c.components, ok


# -- harness ------------------------------------------------------------------

def _rss_kib():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)


def _child(conn, fn, args):
    try:
        start_rss = _rss_kib()
        t = time.perf_counter()
        v, f, note = fn(*args)
        elapsed = time.perf_counter() - t
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - start_rss
        v, f = compact(v, f)
        conn.send((v, f, note, elapsed, peak * 1024, None))
    except Exception as error:  # reported in the table, not raised
        conn.send((None, None, "", 0.0, 0, f"{type(error).__name__}: {error}"))
    conn.close()


def measure(fn, args):
    """Run fn(*args) in a forked child: (vertices, faces, note, seconds, peak bytes, error)."""
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    process = ctx.Process(target=_child, args=(child, fn, args))
    process.start()
    child.close()
    result = parent.recv()
    process.join()
    return result


def mesh_of(name, resolution):
    import sdfmesh
    from sdfmesh.pipeline import mesh_scene

    path, sharp = SCENES[name]
    r = mesh_scene(sdfmesh.load_scene(path), resolution=resolution, sharp=sharp)
    return (np.asarray(r.vertices), np.asarray(r.faces, np.int64),
            float(r.report["voxel_size"]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--tolerance", type=float, default=0.25, help="in voxels")
    parser.add_argument("--methods", nargs="+", default=None)
    parser.add_argument("--out", default=None, help="also write the table (markdown) here")
    args = parser.parse_args(argv)
    import sdfmesh.simplify  # noqa: F401  (loaded once, before any child forks)

    lines = [f"Resolution {args.resolution}, tolerance {args.tolerance} voxel; "
             f"distance = measured Hausdorff (both ways, exact point-to-triangle, VTK) "
             f"in voxels; memory = peak growth of the resident set.", ""]
    header = ("| scene | method | input tris | output tris | time s | peak MiB | "
              "distance vox | genus | parts | closed manifold | notes |")
    lines += [header, "|" + "---|" * 11]
    print("\n".join(lines), flush=True)
    for scene in args.scenes:
        vertices, faces, voxel = mesh_of(scene, args.resolution)
        tolerance = args.tolerance * voxel
        genus_before, parts_before, _ = topology(vertices, faces)
        bricks = cut_into_bricks(vertices, faces, voxel)
        methods = {
            "sdfmesh bricks+final": (run_bricks_then_final, (vertices, faces, tolerance, bricks)),
            "sdfmesh whole": (run_whole, (vertices, faces, tolerance)),
            "sdfmesh whole+curved": (run_whole, (vertices, faces, tolerance, True)),
            "manifold3d": (run_manifold3d, (vertices, faces, tolerance)),
            "meshoptimizer": (run_meshoptimizer, (vertices, faces, tolerance)),
        }
        target = None
        results = []
        for method, (fn, fargs) in methods.items():
            if args.methods and method not in args.methods:
                continue
            results.append((method, measure(fn, fargs)))
            if method == "sdfmesh bricks+final" and results[-1][1][1] is not None:
                target = len(results[-1][1][1])
        if target and (not args.methods or "fast-simplification" in args.methods):
            results.append(("fast-simplification",
                            measure(run_fast_simplification,
                                    (vertices, faces, tolerance, target))))
        for method, (v, f, note, seconds, peak, error) in results:
            if error:
                row = (f"| {scene} | {method} | {len(faces)} | - | - | - | - | - | - | - | "
                       f"failed: {error} |")
            else:
                distance = hausdorff(np.asarray(vertices, np.float64), faces, v, f) / voxel
                genus, parts, closed = topology(v, f)
                row = (f"| {scene} | {method} | {len(faces)} | {len(f)} | {seconds:.2f} | "
                       f"{peak / 2**20:.0f} | {distance:.3f} | {genus_before} -> {genus} | "
                       f"{parts_before} -> {parts} | {'yes' if closed else 'NO'} | {note} |")
            lines.append(row)
            print(row, flush=True)
            if args.out:  # after every row, so that a long run leaves what it measured
                _write(args.out, argv, lines)
    return 0


def _write(path, argv, lines):
    command = " ".join(argv if argv is not None else sys.argv[1:])
    with open(path, "w") as f:
        f.write(f"# Simplification benchmark\n\n`python benchmarks/bench_simplify.py {command}`"
                f"\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
