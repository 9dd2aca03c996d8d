"""One process against a Dask LocalCluster, on the Menger sponge, streamed to a PLY file.

    python benchmarks/bench_distributed.py                      # 512 and 1024
    python benchmarks/bench_distributed.py --resolutions 1024,2048 --workers 2

Both ways stream the mesh into the file brick by brick (the client never holds
it) and certify it; each row gives the wall time, the peak memory of the client
and of each worker process, triangles per second, and what one brick's result
weighs on the wire (the pickled BrickMesh, mean over the bricks).  The table
goes to stdout and to benchmarks/results/distributed.md.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def reset_peak():
    """Start a worker's high-water mark afresh (workers forked from the client inherit its
    ru_maxrss, which would hide their own peak)."""
    from sdfmesh.pipeline import MemoryWatch

    MemoryWatch()


def worker_peak() -> int:
    from sdfmesh.pipeline import high_water_mark

    return high_water_mark()


def run(resolution: int, client, folder: Path) -> dict:
    import sdfmesh

    scene = sdfmesh.load_scene(HERE.parent / "examples" / "menger.toml")
    out = folder / f"menger-{resolution}.ply"
    if client is not None:
        client.run(reset_peak)
    start = time.perf_counter()
    result = sdfmesh.mesh_scene(scene, resolution=resolution, check="own", client=client,
                                stream_to=out)
    result.write(out)
    wall = time.perf_counter() - start
    r = result.report
    row = {"resolution": resolution, "way": "one process" if client is None else
           f"LocalCluster({len(client.scheduler_info()['workers'])})", "seconds": wall,
           "client_peak": r["peak_memory_bytes"], "triangles": r["triangles"],
           "genus": r["genus"], "bricks": r["bricks"]["meshed"], "file_bytes": out.stat().st_size}
    row["workers_peak"] = sorted(client.run(worker_peak).values()) if client is not None else []
    out.unlink()
    return row


def brick_bytes(resolution: int) -> int:
    """The pickled size of a typical brick's result: what a worker sends the client."""
    import sdfmesh
    from sdfmesh import bricks
    from sdfmesh.grid import TIE_FRACTION, plan_grid
    from sdfmesh.pipeline import scene_bounds
    from sdfmesh.sampling import Evaluator

    scene = sdfmesh.load_scene(HERE.parent / "examples" / "menger.toml")
    grid = plan_grid(*scene_bounds(scene), resolution)
    plan = bricks.BrickPlan(grid, lipschitz=1.0, tie=TIE_FRACTION * grid.h)
    worker = bricks.BrickMesher(Evaluator(scene.root))
    sizes = [len(pickle.dumps(bricks.mesh_brick(worker, plan, i))) for i in
             range(0, len(plan), max(1, len(plan) // 8))]
    return int(sum(sizes) / len(sizes))


def table(rows: list[dict], per_brick: dict) -> str:
    gib = 2 ** 30
    lines = ["| resolution | way | seconds | client peak GiB | worker peaks GiB | triangles | "
             "M triangles/s | bricks | MB per brick result | file GB |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        workers = ", ".join(f"{p / gib:.2f}" for p in r["workers_peak"]) or "—"
        lines.append(f"| {r['resolution']} | {r['way']} | {r['seconds']:.1f} | "
                     f"{r['client_peak'] / gib:.2f} | {workers} | {r['triangles']:,} | "
                     f"{r['triangles'] / r['seconds'] / 1e6:.2f} | {r['bricks']} | "
                     f"{per_brick[r['resolution']] / 1e6:.1f} | {r['file_bytes'] / 1e9:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", default="512,1024")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "results" / "distributed.md"))
    args = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    resolutions = [int(r) for r in args.resolutions.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(dir=".") as folder:
        for res in resolutions:
            rows.append(run(res, None, Path(folder)))
            print(rows[-1], flush=True)
            with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster, \
                    Client(cluster) as client:
                rows.append(run(res, client, Path(folder)))
            print(rows[-1], flush=True)
    per_brick = {res: brick_bytes(res) for res in resolutions}
    text = table(rows, per_brick)
    print(text)
    Path(args.out).write_text(text + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
