"""The whole `sdfmesh mesh` command with and without flags, runs interleaved.

Issue 13's time target is about the command a user types: process start, meshing,
checks and the file on disk.  Each variant runs as its own process, run 1 of every
variant, then run 2 of every variant, ..., so that a slow spell on a shared machine
slows all of them alike; the table gives wall-clock medians and each variant's
ratio to the first one, run by run.

    python benchmarks/bench_flags.py                       # the sponge at 512, 3 runs
    python benchmarks/bench_flags.py --runs 5 --resolution 256
    python benchmarks/bench_flags.py --variants "default,--sharp --tolerance 0.25vox,--sharp --tolerance 0.25vox (simplifier thread)"
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

VARIANTS = {
    "default": [],
    "--sharp": ["--sharp"],
    "--sharp --tolerance 0.25vox": ["--sharp", "--tolerance", "0.25vox"],
    # the same command with the bricks simplified on a thread of this process, as before
    # sdfmesh/simplify_worker.py (not run unless asked for with --variants)
    "--sharp --tolerance 0.25vox (simplifier thread)": ["--sharp", "--tolerance", "0.25vox"],
}
ENVIRONMENT = {"--sharp --tolerance 0.25vox (simplifier thread)": {"SDFMESH_SIMPLIFIER": "thread"}}
DEFAULT_VARIANTS = list(VARIANTS)[:3]


def run_once(scene: Path, resolution: int, flags: list[str], folder: Path,
             environment: dict | None = None) -> dict:
    out, report = folder / "mesh.glb", folder / "report.json"
    command = [sys.executable, "-m", "sdfmesh.cli", "mesh", str(scene), "--resolution",
               str(resolution), "-o", str(out), "--report", str(report), "-q", *flags]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True,
                          env={**os.environ, **(environment or {})})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the command and its own children
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({proc.returncode}): {proc.stderr.strip()}")
    r = json.loads(report.read_text())
    simplified = r.get("simplified") or {}
    return {"wall": wall, "cpu": cpu, "triangles": r["triangles"], "genus": r["genus"],
            "peak": r["peak_memory_bytes"], "bytes": out.stat().st_size,
            "after": simplified.get("hausdorff_to_sdf_voxels")}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=str(ROOT / "examples" / "menger.toml"))
    parser.add_argument("--resolution", type=int, default=512)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                        help="comma-separated names from: " + ", ".join(VARIANTS))
    args = parser.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",")]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    results = {n: [] for n in names}
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as folder:
        for i in range(args.runs):
            for name in names:
                r = run_once(Path(args.scene), args.resolution, VARIANTS[name], Path(folder),
                             ENVIRONMENT.get(name))
                results[name].append(r)
                print(f"run {i + 1}/{args.runs} {name}: {r['wall']:.2f} s", flush=True)
    base = results[names[0]]
    print(f"\n`sdfmesh mesh {Path(args.scene).name} --resolution {args.resolution}`, whole "
          f"commands, {args.runs} interleaved runs each; 1-minute load average "
          f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after (2 cores here).\n")
    print(f"| flags | wall s (median) | runs | x {names[0]} (median of run pairs) | CPU s "
          f"(median) | CPU x {names[0]} | triangles | genus | file MB | peak GiB | "
          "Hausdorff after (voxels) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        rs = results[name]
        walls = [r["wall"] for r in rs]
        ratio = statistics.median(r["wall"] / b["wall"] for r, b in zip(rs, base))
        cpu = statistics.median(r["cpu"] for r in rs)
        cpu_ratio = statistics.median(r["cpu"] / b["cpu"] for r, b in zip(rs, base))
        after = rs[0]["after"]
        print(f"| {name or 'default'} | {statistics.median(walls):.2f} | "
              f"{', '.join(f'{w:.1f}' for w in walls)} | {ratio:.2f} | {cpu:.1f} | "
              f"{cpu_ratio:.2f} | {rs[0]['triangles']:,} | "
              f"{rs[0]['genus']} | {rs[0]['bytes'] / 1e6:.1f} | "
              f"{max(r['peak'] for r in rs) / 2 ** 30:.2f} | "
              f"{'—' if after is None else f'{after:.3f}'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
