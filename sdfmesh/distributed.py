"""Meshing on a Dask cluster: bricks are tasks, the client welds what comes back.

The unit of work is the one a single process streams (bricks.mesh_brick): a task
carries the scene (its node tree, a small dict), the grid plan and one brick
index, never samples.  Each worker process compiles the scene once for its own
OpenCL device and keeps it for every brick it is given.  A brick's result is
compact: vertices keyed by global grid edge, triangles, its certificate and its
seam half-edges, so the client welds and certifies exactly as one process does.
Dask does the scheduling: when a worker dies, its bricks are computed again
elsewhere, and the mesh is the same.

    sdfmesh mesh scene.toml -o big.stl --dask local:2            # a LocalCluster here
    sdfmesh mesh scene.toml -o big.stl --dask tcp://127.0.0.1:8786  # any running scheduler
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from .errors import SdfmeshError, UsageError


class ClusterError(SdfmeshError):
    """The cluster cannot be reached, vanished, or runs another sdfmesh."""

    exit_code = 3


@dataclass(frozen=True)
class BrickJob:
    """Everything a worker needs to mesh any brick of one plan (small, picklable)."""

    tree: dict
    precision: str
    mesher: str
    origin: tuple[float, float, float]
    h: float
    shape: tuple[int, int, int]
    cells: int
    sub: int
    lipschitz: float
    tie: float
    sharp: bool = False
    tolerance: float = 0.0
    keep_parts: bool = True  # each triangle's part, for the parts' volumes (not when streaming)

    @property
    def key(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    def plan(self):
        from .bricks import BrickPlan
        from .grid import Grid

        grid = Grid(origin=np.array(self.origin), h=self.h, shape=tuple(self.shape))
        return BrickPlan(grid, cells=self.cells, sub=self.sub, lipschitz=self.lipschitz,
                         tie=self.tie, sharp=self.sharp, tolerance=self.tolerance)


def job_for(root, plan, precision: str, mesher: str, keep_parts: bool = True) -> BrickJob:
    g = plan.grid
    return BrickJob(tree=root.to_dict(), precision=precision, mesher=mesher,
                    origin=tuple(float(v) for v in g.origin), h=float(g.h),
                    shape=tuple(int(s) for s in g.shape), cells=plan.cells, sub=plan.sub,
                    lipschitz=float(plan.lipschitz), tie=float(plan.tie), sharp=plan.sharp,
                    tolerance=float(plan.tolerance), keep_parts=keep_parts)


_WORKER_CACHE: dict[str, object] = {}  # in each worker process: job key -> BrickMesher


def run_brick(job: BrickJob, index: int):
    """A task: one brick of the job, meshed and certified on this worker, with its index
    (so that the client can tell which bricks it has, even those without surface)."""
    from .bricks import BrickMesher, mesh_brick
    from .sampling import Evaluator
    from .scene import scene_from_table

    worker = _WORKER_CACHE.get(job.key)
    if worker is None:
        root = scene_from_table({"sdf": job.tree}, source="<cluster>").root
        worker = BrickMesher(Evaluator(root, precision=job.precision), mesher=job.mesher,
                             keep_parts=job.keep_parts)
        _WORKER_CACHE.clear()  # one scene at a time: keep no stale programs
        _WORKER_CACHE[job.key] = worker
    return index, mesh_brick(worker, job.plan(), index)


def worker_version() -> str:
    import sdfmesh

    return sdfmesh.__version__


def connect(spec: str, timeout: float = 10.0):
    """A distributed.Client for `local:N` (a LocalCluster of N worker processes on
    127.0.0.1) or a scheduler address such as tcp://127.0.0.1:8786."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--dask needs Dask's distributed scheduler: pip install "
                         "'sdfmesh[distributed]'") from None
    if spec.startswith("local:"):
        try:
            workers = int(spec.split(":", 1)[1])
        except ValueError:
            workers = 0
        if workers < 1:
            raise UsageError(f"--dask: local:N needs N >= 1 workers, got {spec!r}")
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0")
        return Client(cluster, timeout=timeout)
    if "://" not in spec:
        raise UsageError(f"--dask: expected local:N or a scheduler address such as "
                         f"tcp://127.0.0.1:8786, got {spec!r}")
    try:
        return Client(spec, timeout=timeout)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {spec}: {e}") from None


def check_cluster(client) -> dict:
    """Workers and their memory limits; refuses an empty cluster or another sdfmesh."""
    import sdfmesh

    try:
        versions = client.run(worker_version)
    except Exception as e:  # the scheduler went away, or a worker cannot import sdfmesh
        raise ClusterError(f"the Dask cluster did not answer: {e}") from None
    if not versions:
        raise ClusterError("the Dask cluster has no workers")
    other = {v for v in versions.values() if v != sdfmesh.__version__}
    if other:
        raise ClusterError(f"the workers run sdfmesh {', '.join(sorted(other))}, this client "
                           f"{sdfmesh.__version__}; install the same version everywhere")
    info = client.scheduler_info()["workers"]
    return {addr: int(w.get("memory_limit") or 0) for addr, w in info.items()}


def check_worker_memory(limits: dict, need: int):
    """Each worker holds one brick (its samples, scratch and piece of mesh) at a time."""
    from .memory import format_bytes

    for addr, limit in limits.items():
        if limit and need > limit:
            raise UsageError(f"a brick needs about {format_bytes(need)} on a worker, more than "
                             f"the {format_bytes(limit)} that worker {addr} may use; use "
                             "smaller bricks or workers with more memory")


def mesh_bricks(client, job: BrickJob, bricks: int, triangles_hint: int = 0,
                progress=None, in_flight: int | None = None, sink=None):
    """Every brick as a task, at most `in_flight` at a time, welded as they complete."""
    from .stream import Assembler

    workers = max(1, len(client.scheduler_info()["workers"]))
    in_flight = in_flight or 4 * workers
    assembler = Assembler(bricks, triangles_hint, sink)
    token = f"{time.time_ns():x}"
    received: set[int] = set()
    try:
        missing = list(range(bricks))
        for attempt in range(3):  # every brick exactly once, whatever the cluster went through
            _run_all(client, job, missing, token, attempt, in_flight, received, assembler,
                     progress, bricks)
            missing = sorted(set(range(bricks)) - received)
            if not missing:
                break
        if missing:
            raise ClusterError(f"{len(missing)} bricks never came back from the cluster")
    except SdfmeshError:
        raise  # a scene problem found on a worker: as it would be here
    except Exception as e:  # lost scheduler, cancelled tasks, workers gone for good
        raise ClusterError(f"the Dask cluster failed during the run: {type(e).__name__}: {e}; "
                           "nothing was written") from None
    return assembler.finish()


def _run_all(client, job, indices, token, attempt, in_flight, received, assembler, progress,
             bricks):
    """Submit `indices` as tasks, at most in_flight at a time; add each brick once."""
    from distributed import as_completed

    def submit(i):
        return client.submit(run_brick, job, i, key=f"sdfmesh-brick-{token}-{attempt}-{i}",
                             pure=False, retries=2)

    pending = iter(indices)
    futures = as_completed([submit(i) for _, i in zip(range(in_flight), pending)])
    for future in futures:
        index, piece = future.result()
        future.release()
        if index not in received:  # a brick computed twice (a lost worker's) counts once
            received.add(index)
            assembler.add(piece, elsewhere=True)
        nxt = next(pending, None)
        if nxt is not None:
            futures.add(submit(nxt))
        if progress:
            progress(len(received), bricks)
