"""`sdfmesh bench`: meshing speed against error, every method side by side in one run.

Each point runs in its own process (so its peak memory is its own) and is timed
over --repeat runs (the median; this machine is noisy: compare ratios).  The
error of every mesh is measured the same way afterwards, outside the timing:
a two-sided Hausdorff estimate (|f| / L at vertices and face samples; face
samples projected onto f = 0, to the mesh) in voxels, and the volume error
where the scene has a closed form.

Methods (every sdfmesh method includes writing a GLB, as `sdfmesh mesh -o x.glb` does):
  sdfmesh          the default: streamed bricks near the surface, Flying Edges on
                   threads, the marching-cubes certificate and manifold3d's merge()
  sdfmesh+own      the same, the certificate alone (no manifold3d)
  sdfmesh+project  the default, then vertices projected onto the surface
  sdfmesh+sharp    the default with --sharp: edges and corners from Hermite data
  sdfmesh+sharp+refine  --sharp --refine: then split where the faces stand off the surface
  sdfmesh+sharp+tol  --sharp --tolerance 0.25vox: then simplified within a quarter voxel
  dense            every brick sampled, no pruning (the same triangles)
  skimage+strict   the previous pipeline's parts: scikit-image's marching cubes, the
                   general sort-based check and manifold3d's full Manifold()
  numpy+skimage    the plain baseline: the float64 NumPy reference on the same
                   grid, scikit-image's marching cubes, no checks
  fogleman-sdf     fogleman/sdf's mesher (the `sdf` package, e.g. `pip install sdfcad`)
                   on the same bounds and step, given the same float64 NumPy
                   reference as its distance function; only when it is installed
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

SCENES = {  # label, example file, overrides
    "sphere": ("sphere r=1", None, []),
    "menger3": ("Menger level 3", "menger.toml", ["sdf.level=3"]),
    "sierpinski4": ("Sierpinski level 4", "sierpinski.toml", ["sdf.level=4"]),
    "rock": ("fBM rock (warp)", "rock.toml", []),
    "mandelbulb": ("Mandelbulb p=8", "mandelbulb.toml", []),
    "part": ("CSG part", "part.toml", []),
}
METHODS = ("sdfmesh", "sdfmesh+own", "sdfmesh+project", "sdfmesh+sharp", "sdfmesh+sharp+refine",
           "sdfmesh+sharp+tol", "dense", "skimage+strict", "numpy+skimage", "fogleman-sdf")
OPTIONS = {  # mesh_scene's options for each sdfmesh method
    "sdfmesh": {},
    "sdfmesh+own": {"check": "own"},
    "sdfmesh+project": {"project": True},
    "sdfmesh+sharp": {"sharp": True},
    "sdfmesh+sharp+refine": {"sharp": True, "refine": True},
    "sdfmesh+sharp+tol": {"sharp": True, "tolerance": "0.25vox"},
    "dense": {"method": "dense"},
    "skimage+strict": {"mesher": "skimage", "check": "strict"},
}
STAGES = ("sample", "mesh", "sharp", "certify", "weld", "refine", "simplify", "validate", "export")
BASELINES = ("numpy+skimage", "fogleman-sdf")  # driven by the slow NumPy reference
RESOLUTIONS = (64, 128, 256)
QUICK_RESOLUTIONS = (48, 96)
# The NumPy reference is 10-1000x slower than the kernels: the baseline runs up to
# resolution 256 where that takes seconds (sphere, Menger, Sierpinski), 128 where
# it takes minutes (noise with warp, the Mandelbulb).
BASELINE_MAX_RESOLUTION = {"rock": 128, "mandelbulb": 128}
BASELINE_DEFAULT_MAX = 256
ERROR_SAMPLES = 40_000


def examples_dir() -> Path:
    """The example scenes: inside the installed package, or a source checkout's folder."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "examples", here.parent / "examples"):
        if candidate.is_dir():
            return candidate
    from .errors import UsageError

    raise UsageError(f"the example scenes are missing: looked in {here / 'examples'} and "
                     f"{here.parent / 'examples'}; reinstall sdfmesh")


def load(key):
    import sdfmesh
    from sdfmesh.scene import Scene

    _, file, overrides = SCENES[key]
    if file is None:
        return Scene(root=sdfmesh.sphere(1.0))
    return sdfmesh.load_scene(examples_dir() / file, overrides)


# -- one point, in a child process ----------------------------------------------------------

def run_point(key: str, res: int, method: str, mesh_out: str | None) -> dict:
    import numpy as np

    scene = load(key)
    if method == "numpy+skimage":
        verts, faces, info = _baseline(scene, res)
    elif method == "fogleman-sdf":
        verts, faces, info = _fogleman(scene, res)
    else:
        import tempfile

        import sdfmesh

        result = sdfmesh.mesh_scene(scene, resolution=res, **OPTIONS[method])
        with tempfile.TemporaryDirectory() as folder:  # the whole job: a checked GLB on disk
            result.write(Path(folder) / "mesh.glb", force=True)
        r = result.report
        verts, faces = result.vertices, result.faces
        info = {"time": r["timings"]["total"], "sample_time": r["timings"]["sample"],
                "evaluations": r["evaluations"], "closed": bool(r["manifold"]), "genus": r["genus"],
                "peak": r["peak_memory_bytes"], "device": r["device"], "timings": r["timings"],
                "checks": r["checks"]}
    info["triangles"] = int(len(faces))
    if mesh_out:
        np.savez(mesh_out, verts=verts, faces=faces)
    return info


def _baseline(scene, res):
    import numpy as np
    from skimage import measure

    from .grid import plan_grid
    from .pipeline import peak_memory_bytes, scene_bounds

    lo, hi = scene_bounds(scene)
    grid = plan_grid(lo, hi, res)
    start = time.perf_counter()
    nx, ny, nz = grid.shape
    values = np.empty(grid.shape, dtype=np.float32)
    jj, kk = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
    for i in range(nx):  # slab by slab, so the points array stays small
        p = np.stack([np.full(jj.size, i), jj.ravel(), kk.ravel()], axis=1) * grid.h + grid.origin
        values[i] = scene.root.reference(p).reshape(ny, nz)
    sample_time = time.perf_counter() - start
    verts, faces, _, _ = measure.marching_cubes(values, 0.0, spacing=(grid.h,) * 3)
    elapsed = time.perf_counter() - start
    return verts.astype(np.float64) + grid.origin, faces, {
        "time": elapsed, "sample_time": sample_time, "evaluations": grid.samples, "closed": None,
        "genus": None, "peak": peak_memory_bytes(), "device": "NumPy (CPU)"}


def fogleman_available() -> bool:
    try:
        import sdf  # noqa: F401  (fogleman/sdf, or its fork sdfcad)
    except ImportError:
        return False
    return hasattr(sdf, "sdf3") and hasattr(sdf, "mesh")


def _fogleman(scene, res):
    """fogleman/sdf meshing the same bounds at the same step, with our reference as its SDF."""
    import numpy as np
    import sdf as fsdf
    import trimesh

    from .grid import plan_grid
    from .pipeline import peak_memory_bytes, scene_bounds

    lo, hi = scene_bounds(scene)
    grid = plan_grid(lo, hi, res)
    far = grid.origin + grid.h * (np.asarray(grid.shape) - 1)
    evaluations = [0]

    def distance(p):
        evaluations[0] += len(p)
        return scene.root.reference(np.asarray(p, dtype=np.float64))

    shape = fsdf.sdf3(lambda: distance)()
    start = time.perf_counter()
    points = fsdf.mesh.generate(shape, step=grid.h, bounds=(tuple(grid.origin), tuple(far)),
                                workers=2, verbose=False)
    elapsed = time.perf_counter() - start
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    mesh = trimesh.Trimesh(vertices=points, faces=np.arange(len(points)).reshape(-1, 3))  # welds
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), {
        "time": elapsed, "sample_time": elapsed, "evaluations": evaluations[0], "closed": None,
        "genus": None, "peak": peak_memory_bytes(), "device": "NumPy (CPU)"}


def measure_error(key: str, res: int, mesh_file: str) -> dict:
    """Hausdorff (two-sided, in voxels) and volume error, measured outside the timing."""
    import numpy as np

    from .compare import geometry_metrics
    from .geometry import sample_faces
    from .pipeline import plan

    scene = load(key)
    data = np.load(mesh_file)
    verts, faces = data["verts"], data["faces"]
    h = plan(scene, res).h
    surface = sample_faces(verts, faces, ERROR_SAMPLES, seed=1)
    g = geometry_metrics(scene.root, verts, faces, h, surface_points=surface)
    return {"hausdorff_voxels": g["hausdorff_voxels"], "rms_voxels": g["rms_voxels"],
            "volume_error": g["volume_error"], "voxel": h}


# -- the sweep ----------------------------------------------------------------------------

def _child(args: list[str]) -> dict:
    proc = subprocess.run([sys.executable, "-m", "sdfmesh.bench", *args], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def sweep(scenes, resolutions, methods, repeat, workdir: Path, log=print) -> list[dict]:
    """Every (scene, resolution) point, its methods' runs interleaved (run 1 of each
    method, then run 2 of each, ...), so that a machine that slows down for a while
    slows every method alike and the ratios hold."""
    records = []
    for key in scenes:
        for res in resolutions:
            point = [m for m in methods if _applies(key, res, m)]
            runs = {m: [] for m in point}
            failed = {}
            for i in range(repeat):
                for method in point:
                    if method in failed:
                        continue
                    try:
                        runs[method].append(_child(["--point", key, str(res), method,
                                                    _mesh_file(workdir, key, res, method)
                                                    if i == 0 else ""]))
                    except RuntimeError as e:
                        failed[method] = str(e)
            for method in point:
                record = (_record(key, res, method, runs[method], workdir) if method not in failed
                          else {"scene": key, "resolution": res, "method": method,
                                "error": failed[method]})
                records.append(record)
                log(row(record))
    return records


def _applies(key, res, method) -> bool:
    if method in BASELINES and res > BASELINE_MAX_RESOLUTION.get(key, BASELINE_DEFAULT_MAX):
        return False
    return method != "fogleman-sdf" or fogleman_available()


def _mesh_file(workdir: Path, key, res, method) -> str:
    return str(workdir / f"{key}-{res}-{method.replace('+', '_')}.npz")


def _record(key, res, method, runs, workdir: Path) -> dict:
    """The median of a method's runs, and its error measured once, outside the timing."""
    mesh_file = _mesh_file(workdir, key, res, method)
    record = {"scene": key, "resolution": res, "method": method, "runs": len(runs), **runs[0],
              "time": statistics.median(r["time"] for r in runs),
              "times": [r["time"] for r in runs],
              "sample_time": statistics.median(r["sample_time"] for r in runs),
              "peak": max(r["peak"] for r in runs)}
    try:
        record.update(_child(["--error", key, str(res), mesh_file]))
    except RuntimeError as e:
        return {"scene": key, "resolution": res, "method": method, "error": f"measuring: {e}"}
    Path(mesh_file).unlink(missing_ok=True)
    return record


def time_ratios(records, against: str = "sdfmesh") -> str:
    """Each method's time as a multiple of the default's at the same point, run by run
    (the runs were interleaved) and their median: on a noisy machine the ratio holds
    better than either time."""
    lines = []
    base = {(r["scene"], r["resolution"]): r for r in records
            if r.get("method") == against and "error" not in r}
    for r in records:
        b = base.get((r.get("scene"), r.get("resolution")))
        if b is None or r is b or "error" in r or not r.get("times"):
            continue
        each = [t / u for t, u in zip(r["times"], b["times"])]
        lines.append(f"- {SCENES[r['scene']][0]}, {r['resolution']}: {r['method']} "
                     f"{statistics.median(each):.2f}x {against} "
                     f"(runs: {', '.join(f'{x:.2f}' for x in each)})")
    if not lines:
        return ""
    return f"Time against {against} at the same point (interleaved runs):\n\n" + "\n".join(
        lines) + "\n"


HEADER = ("| scene | resolution | method | time s (median) | peak GiB | M evals/s | triangles | "
          "Hausdorff (voxels) | volume error | closed | genus |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")


def row(r: dict) -> str:
    label = SCENES[r["scene"]][0]
    if "error" in r:
        return f"| {label} | {r['resolution']} | {r['method']} | failed: {r['error']} |||||||"
    rate = r["evaluations"] / r["sample_time"] / 1e6 if r["sample_time"] > 0 else float("nan")
    vol = f"{100 * r['volume_error']:+.3f}%" if r.get("volume_error") is not None else "—"
    closed = {True: "yes", False: "NO", None: "not checked"}[r["closed"]]
    genus = r["genus"] if r["genus"] is not None else "—"
    return (f"| {label} | {r['resolution']} | {r['method']} | {r['time']:.2f} | "
            f"{r['peak'] / 2 ** 30:.2f} | {rate:.0f} | {r['triangles']:,} | "
            f"{r['hausdorff_voxels']:.3f} | {vol} | {closed} | {genus} |")


STAGE_HEADER = ("| scene | resolution | method | total s | " + " | ".join(STAGES)
                + " | checks |\n|---|---|---|---|" + "---|" * len(STAGES) + "---|")


def stage_row(r: dict) -> str | None:
    """Where the time went, stage by stage (sdfmesh methods only)."""
    if "error" in r or "timings" not in r:
        return None
    t = r["timings"]
    cells = " | ".join(f"{t[s]:.2f}" if s in t else "—" for s in STAGES)
    return (f"| {SCENES[r['scene']][0]} | {r['resolution']} | {r['method']} | {t['total']:.2f} | "
            f"{cells} | {', '.join(r.get('checks', []))} |")


def plot(records: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in records if "error" not in r]
    scenes = sorted({r["scene"] for r in good}, key=list(SCENES).index)
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.8))
    markers = dict(zip(METHODS, "os^PXxdv*"))
    colours = dict(zip(SCENES, ("C0", "C1", "C2", "C3", "C4", "C5")))
    panels = (("time", "hausdorff_voxels", "wall time (s), resolution grows along each line",
               "Hausdorff error (voxels)"),
              ("time", "volume_error", "wall time (s)", "|volume error|"),
              ("triangles", "hausdorff_voxels", "triangles (mesh size)", "Hausdorff error (voxels)"))
    for ax, (x_key, metric, x_label, label) in zip(axes, panels):
        for key in scenes:
            for method in METHODS:
                pts = sorted((r[x_key], max(abs(r[metric]), 1e-6)) for r in good
                             if r["scene"] == key and r["method"] == method
                             and r.get(metric) is not None)
                if pts:
                    ax.plot(*zip(*pts), marker=markers[method], color=colours[key],
                            linestyle="-" if method not in BASELINES else ":",
                            label=f"{SCENES[key][0]}, {method}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(x_label)
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle("sdfmesh: time against error, and size against error")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    """`python -m sdfmesh.bench`, with the options of `sdfmesh bench` (sdfmesh/cli/bench.py)."""
    from .cli.bench import standalone_parser

    return run(standalone_parser().parse_args(argv))


def run(args) -> int:
    """The sweep, or one child process's point or error measurement."""
    import tempfile

    if args.point:
        key, res, method, mesh_out = args.point
        print(json.dumps(run_point(key, int(res), method, mesh_out or None)))
        return 0
    if args.error:
        key, res, mesh_file = args.error
        print(json.dumps(measure_error(key, int(res), mesh_file)))
        return 0
    from .errors import UsageError

    scenes = [s for s in args.scenes.split(",") if s]
    methods = [m for m in args.methods.split(",") if m]
    for s in scenes:
        if s not in SCENES:
            raise UsageError(f"--scenes: unknown scene {s!r}; known: {', '.join(SCENES)}")
    for m in methods:
        if m not in METHODS:
            raise UsageError(f"--methods: unknown method {m!r}; known: {', '.join(METHODS)}")
    if args.repeat < 1:
        raise UsageError(f"--repeat: must be >= 1, got {args.repeat}")
    try:
        resolutions = ([int(r) for r in args.resolutions.split(",")] if args.resolutions
                       else list(QUICK_RESOLUTIONS if args.quick else RESOLUTIONS))
    except ValueError:
        raise UsageError(f"--resolutions: expected numbers like 64,128, got {args.resolutions!r}") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(HEADER, flush=True)
    with tempfile.TemporaryDirectory() as work:
        records = sweep(scenes, resolutions, methods, args.repeat, Path(work),
                        log=lambda line: print(line, flush=True))
    device = next((r["device"] for r in records
                   if r.get("method") not in BASELINES and "device" in r), "unknown")
    note = (f"\nDevice: {device}; {args.repeat} runs per point (median time); peak memory "
            "includes manifold3d's child process. Errors measured after the timing.\n")
    stages = [line for line in map(stage_row, records) if line]
    table = HEADER + "\n" + "\n".join(row(r) for r in records) + "\n" + note
    ratios = time_ratios(records)
    if ratios:
        table += "\n" + ratios
        print(ratios)
    if stages:
        table += "\nStages (seconds; sample, mesh and certify are summed over bricks):\n\n" + (
            STAGE_HEADER + "\n" + "\n".join(stages) + "\n")
        print("\n" + STAGE_HEADER + "\n" + "\n".join(stages))
    (out / "bench.md").write_text(table)
    (out / "bench.json").write_text(json.dumps(records, indent=2))
    picture = plot(records, out / "bench.png")
    print(note + f"wrote {out / 'bench.md'}, {out / 'bench.json'} and the plot {picture}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
