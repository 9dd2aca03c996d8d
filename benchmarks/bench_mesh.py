"""Meshing speed against error, one table.

    python benchmarks/bench_mesh.py            # the README's table (a few minutes)
    python benchmarks/bench_mesh.py --quick    # small resolutions only

Every case runs in its own process, so its peak memory is its own.  Times are
medians over --repeat runs (this machine is noisy: compare ratios).  Methods:

* sdfmesh      the `sdfmesh mesh` pipeline: OpenCL sampling, marching cubes,
               full validation (own counts + manifold3d), no export
* numpy+skimage the plain baseline: the node's float64 NumPy reference on the
               same dense grid, then scikit-image's marching cubes, no checks

Results go to benchmarks/results/mesh.md and mesh.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
EXAMPLES = HERE.parent / "examples"

# (label, scene file, overrides, analytic volume or None)
SCENES = {
    "sphere": ("sphere r=1", None, [], 4.0 / 3.0 * 3.141592653589793),
    "menger3": ("Menger level 3", "menger.toml", ["sdf.level=3"], 8 * (20 / 27) ** 3),
    "sierpinski4": ("Sierpinski level 4", "sierpinski.toml", ["sdf.level=4"], 8 / 3 / 2 ** 4),
    "rock": ("fBM rock (warp)", "rock.toml", [], None),
    "mandelbulb": ("Mandelbulb p=8", "mandelbulb.toml", [], None),
    "part": ("CSG part", "part.toml", [], None),
}

FULL = [("sphere", 128), ("sphere", 256), ("menger3", 256), ("menger3", 512), ("sierpinski4", 256),
        ("rock", 160), ("mandelbulb", 160), ("part", 160)]
QUICK = [("sphere", 64), ("menger3", 81), ("rock", 64)]
BASELINE_MAX_RES = 256  # the NumPy baseline at 512 needs ~10 GiB and minutes


def load(key):
    import sdfmesh
    from sdfmesh.scene import Scene

    _, file, overrides, _ = SCENES[key]
    if file is None:
        return Scene(root=sdfmesh.sphere(1.0))
    return sdfmesh.load_scene(EXAMPLES / file, overrides)


def run_sdfmesh(key, res):
    import sdfmesh

    scene = load(key)
    result = sdfmesh.mesh_scene(scene, resolution=res)
    r = result.report
    return {"time": r["timings"]["total"], "sample_time": r["timings"]["sample"],
            "evaluations": r["evaluations"], "triangles": r["triangles"], "volume": r["volume"],
            "closed": bool(r["manifold"]), "genus": r["genus"], "peak": r["peak_memory_bytes"],
            "vertex_error": r["max_vertex_error"], "device": r["device"],
            "timings": r["timings"]}


def run_baseline(key, res):
    import numpy as np
    from skimage import measure

    from sdfmesh import meshing
    from sdfmesh.pipeline import peak_memory_bytes, scene_bounds

    scene = load(key)
    lo, hi = scene_bounds(scene)
    grid = meshing.plan_grid(lo, hi, res)
    start = time.perf_counter()
    nx, ny, nz = grid.shape
    values = np.empty(grid.shape, dtype=np.float32)
    jj, kk = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
    for i in range(nx):  # slab by slab, so the points array stays small
        p = np.stack([np.full(jj.size, i), jj.ravel(), kk.ravel()], axis=1) * grid.h + grid.origin
        values[i] = scene.root.reference(p).reshape(ny, nz)
    sample_time = time.perf_counter() - start
    verts, faces, _, _ = measure.marching_cubes(values, 0.0, spacing=(grid.h,) * 3)
    verts = verts + grid.origin
    elapsed = time.perf_counter() - start
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    volume = float(np.einsum("ij,ij->", a.astype(np.float64), np.cross(b - a, c - a)) / 6)
    return {"time": elapsed, "sample_time": sample_time, "evaluations": grid.samples,
            "triangles": int(len(faces)), "volume": volume, "closed": None, "genus": None,
            "peak": peak_memory_bytes(), "vertex_error": None, "device": "NumPy (CPU)"}


def worker(spec):
    fn = {"sdfmesh": run_sdfmesh, "numpy+skimage": run_baseline}[spec["method"]]
    print(json.dumps(fn(spec["scene"], spec["res"])))


def measure_case(key, res, method, repeat):
    runs = []
    for _ in range(repeat):
        spec = json.dumps({"scene": key, "res": res, "method": method})
        proc = subprocess.run([sys.executable, __file__, "--worker", spec], capture_output=True,
                              text=True)
        if proc.returncode != 0:
            raise SystemExit(f"{method} {key} {res} failed:\n{proc.stderr}")
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    best = dict(runs[0])
    best["time"] = statistics.median(r["time"] for r in runs)
    best["sample_time"] = statistics.median(r["sample_time"] for r in runs)
    best["peak"] = max(r["peak"] for r in runs)
    best["runs"] = len(runs)
    return best


def row(key, res, method, r):
    label, _, _, exact = SCENES[key]
    vol_err = f"{100 * (r['volume'] - exact) / exact:+.3f}%" if exact else "—"
    rate = r["evaluations"] / r["sample_time"] / 1e6 if r["sample_time"] > 0 else float("nan")
    closed = {True: "yes", False: "NO", None: "not checked"}[r["closed"]]
    verr = f"{r['vertex_error']:.3f}" if r["vertex_error"] is not None else "—"
    genus = r["genus"] if r["genus"] is not None else "—"
    return (f"| {label} | {res} | {method} | {r['time']:.2f} | {r['peak'] / 2 ** 30:.2f} | "
            f"{rate:.0f} | {r['triangles']:,} | {vol_err} | {verr} | {closed} | {genus} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small resolutions only")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case (median time)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the NumPy + scikit-image runs")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(json.loads(args.worker))

    cases = QUICK if args.quick else FULL
    header = ("| scene | resolution | method | time s (median) | peak GiB | M evals/s | triangles | "
              "volume error | max vertex error (voxels) | closed | genus |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|")
    lines, records, device = [header], [], None
    print(header, flush=True)
    for key, res in cases:
        methods = ["sdfmesh"]
        if not args.no_baseline and res <= BASELINE_MAX_RES:
            methods.append("numpy+skimage")
        for method in methods:
            r = measure_case(key, res, method, 1 if res >= 512 else args.repeat)
            device = device or (r["device"] if method == "sdfmesh" else None)
            line = row(key, res, method, r)
            print(line, flush=True)
            lines.append(line)
            records.append({"scene": key, "resolution": res, "method": method, **r})
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    note = (f"\nDevice: {device}. Machine: 2 cores. Times are medians of {args.repeat} runs "
            "(1 run at resolution 512); peak memory includes manifold3d's child process.\n")
    (out / "mesh.md").write_text("\n".join(lines) + "\n" + note)
    (out / "mesh.json").write_text(json.dumps(records, indent=2))
    print(note + f"wrote {out / 'mesh.md'} and {out / 'mesh.json'}")


if __name__ == "__main__":
    main()
