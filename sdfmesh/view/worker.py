"""The mesh worker: meshing, export and comparison in a process of their own, one job at a time."""

from __future__ import annotations

import json
import tempfile
import threading
import traceback
from pathlib import Path

from .. import child
from ..errors import SdfmeshError, ValidationError
from ..scene import scene_from_table
from .requests import RequestError, error_status


class MeshWorker:
    """Meshing, export and comparison in a separate process.

    Meshing holds the GIL for long stretches (marching cubes) and fills the OpenCL
    queue; in a process of its own it cannot delay a frame, and a job that runs
    past `seconds` is stopped by ending the process (and its process group: the
    validator starts a child of its own).  One job at a time: a second one is
    refused (409) rather than queued behind a slow one.

    The worker is a fresh interpreter on a socket pair (sdfmesh/child.py says why).
    """

    def __init__(self, seconds: float):
        self.seconds = seconds
        self._busy = threading.Lock()
        self._start_lock = threading.Lock()
        self._process = None
        self._conn = None

    def start(self):
        with self._start_lock:
            if self._process is not None and self._process.poll() is None:
                return
            self._process, self._conn = child.start("sdfmesh.view.worker", "worker_main",
                                                    start_new_session=True)

    def run(self, job: dict) -> dict:
        if not self._busy.acquire(blocking=False):
            raise RequestError(409, "busy: a mesh is being made; try again when it is done")
        try:
            self.start()
            try:
                self._conn.send(job)
                if not self._conn.poll(self.seconds):
                    self._stop()
                    raise RequestError(504, f"the mesh took longer than {self.seconds:g} s and "
                                            "was stopped; use a lower resolution")
                answer = self._conn.recv()
            except (EOFError, OSError):
                self._stop()
                raise RequestError(500, "the mesh worker ended unexpectedly (out of memory?); "
                                        "it restarts with the next request") from None
        finally:
            self._busy.release()
        if not answer["ok"]:
            raise RequestError(answer["status"], answer["error"])
        return answer

    def _stop(self):
        import os
        import signal

        with self._start_lock:
            if self._process is None:
                return
            try:
                os.killpg(self._process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._process.wait(5)
            self._conn.close()
            self._process = None

    def close(self):
        import subprocess

        if self._process is None:
            return
        try:
            self._conn.send(None)  # ask it to leave
            self._process.wait(2)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self._stop()


def worker_main(fd: int):
    """The worker's loop: one job per message, None to stop.  Keeps the last mesh, so
    that Export and Compare after Mesh do not mesh again."""
    last: dict = {}

    def answer(job):
        try:
            return {"ok": True, **run_job(job, last)}
        except SdfmeshError as e:
            return {"ok": False, "status": error_status(e), "error": str(e)}
        except Exception as e:  # report it to the page; the worker stays up
            traceback.print_exc()
            return {"ok": False, "status": 500, "error": f"internal error: {type(e).__name__}: {e}"}

    child.serve(fd, answer)



def run_job(job: dict, last: dict) -> dict:
    result = mesh_for(job, last)
    if job["kind"] == "mesh":
        import io

        from ..export import write_glb

        buffer = io.BytesIO()
        write_glb(buffer, result.vertices, result.faces)
        return {"glb": buffer.getvalue(), "summary": mesh_summary(result)}
    if job["kind"] == "export":
        return {"file": export_bytes(result, job["format"]), "summary": mesh_summary(result)}
    if job["kind"] == "compare":
        return {"comparison": compare_mesh(job, result)}
    raise ValueError(f"unknown job {job['kind']!r}")


def mesh_for(job: dict, last: dict):
    from ..pipeline import mesh_scene

    key = json.dumps([job["table"], job["resolution"]], sort_keys=True)
    if last.get("key") != key:
        last.clear()
        scene = scene_from_table(job["table"], source=job["source"])
        result = mesh_scene(scene, resolution=job["resolution"], max_memory=job["max_memory"])
        last.update(key=key, result=result)
    return last["result"]


def mesh_summary(result) -> dict:
    r, check = result.report, result.check
    return {"triangles": check.triangles, "vertices": check.vertices, "manifold": check.manifold,
            "watertight": check.watertight, "genus": check.genus, "components": check.components,
            "volume": check.volume, "problems": list(check.problems),
            "resolution": r["resolution"], "voxel_size": r["voxel_size"],
            "seconds": r["timings"]["total"], "warnings": list(r["warnings"])}


def export_bytes(result, file_type: str) -> bytes:
    """The mesh as a file of `file_type`, written by MeshResult.write (the validated,
    atomic export of `sdfmesh mesh`); a mesh that fails validation raises ValidationError."""
    if not result.check.manifold:
        raise ValidationError("the mesh is not a closed manifold (" + "; ".join(result.check.problems)
                              + "); it was not exported")
    with tempfile.TemporaryDirectory(prefix="sdfmesh-view-") as folder:
        path = result.write(Path(folder) / f"mesh.{file_type}")
        return path.read_bytes()


def compare_mesh(job: dict, result) -> dict:
    from ..compare import compare_scene

    scene = scene_from_table(job["table"], source=job["source"])
    comparison = compare_scene(scene, job["resolution"], mesh=(result.vertices, result.faces),
                               camera=job["camera"], settings=job["settings"])
    image, geometry = comparison.report["image"], comparison.report["geometry"]
    return {"silhouette_iou": image["silhouette_iou"],
            "hausdorff": geometry["hausdorff"], "hausdorff_voxels": geometry["hausdorff_voxels"],
            "rms_voxels": geometry["rms_voxels"], "voxel_size": comparison.report["voxel_size"],
            "image_size": [job["camera"].width, job["camera"].height]}
