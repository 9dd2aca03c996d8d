"""The bricks' simplifier in a process of its own, beside the one that samples,
meshes and sharpens them.

Why a process and not the thread it was: the simplifier and the sharp features are
both long chains of NumPy calls, and two such chains in one process take turns on
the GIL.  Measured on the level-3 sponge at 512 (64 bricks, 2 cores), sharpening
and then simplifying every brick: 12.2 s one after the other, 10.7 s on two
threads, 8.0 s in two processes (the simplifier's own CPU: 7.3 s alone, 9.8 s on a
thread beside the sharpening, 7.9 s in a process).  The whole `--sharp --tolerance`
command gains less and not every time: faster in 10 of 14 interleaved pairs, median
0.95x (README, benchmarks/bench_flags.py).

The child is a fresh interpreter on a socket pair (sdfmesh/child.py says why).  It
runs simplify.simplify, a pure function of its arrays, so the answer is the same bits
as here.  Where the child cannot start, or dies, the bricks are simplified here
instead: the same result, only slower.  SDFMESH_SIMPLIFIER=thread keeps them here
from the start (to compare the two).
"""

from __future__ import annotations

import os
import subprocess
import threading

from . import child
from .errors import UsageError

CHOICES = ("process", "thread")


def simplifier_choice() -> str:
    """Where the bricks are simplified: SDFMESH_SIMPLIFIER, 'process' by default."""
    value = os.environ.get("SDFMESH_SIMPLIFIER", "process").strip().lower() or "process"
    if value not in CHOICES:
        raise UsageError(f"SDFMESH_SIMPLIFIER={value!r} is not one of {', '.join(CHOICES)}")
    return value


class SimplifierProcess:
    """simplify.simplify(vertices, faces, tolerance, locked=..., seams=...) in a child process,
    one call at a time.  Start it early: the child's imports (NumPy, SciPy,
    manifold3d) then overlap the first brick's sampling."""

    def __init__(self):
        self._lock = threading.Lock()
        self._conn = self._process = None
        self.fell_back = False  # the child could not start or died: simplified here since
        self.peak_bytes = 0  # the child's peak resident memory, known once it has ended
        self._shared = None
        try:
            self._shared = child.SharedArrays()
            self._process, self._conn = child.start("sdfmesh.simplify_worker", "serve",
                                                    extra_fds=(self._shared.fd,))
        except OSError:
            self.fell_back = True
            if self._shared is not None:  # (no child to share it with)
                self._shared.close()
                self._shared = None

    def simplify(self, vertices, faces, tolerance: float, locked, seams=None):
        with self._lock:
            if not self.fell_back:
                try:
                    answer = self._ask(vertices, faces, tolerance, locked, seams)
                except (EOFError, OSError):  # the child died (out of memory, killed)
                    self.fell_back = True
                    self._stop()
                else:
                    return answer
        from .simplify import simplify

        return simplify(vertices, faces, tolerance, locked=locked, seams=seams)

    def _ask(self, vertices, faces, tolerance, locked, seams):
        """The arrays go through the shared file, the rest as a message."""
        from .simplify import Simplified

        arrays = [vertices, faces, locked] + ([] if seams is None else [seams])
        header, end = self._shared.put(arrays)
        self._conn.send((header, end, float(tolerance)))
        ok, answer = self._conn.recv()
        if not ok:
            raise answer  # simplify's own error, as it would be raised here
        out_header, info = answer
        vertices, faces, source, error = (a.copy() for a in self._shared.get(out_header))
        return Simplified(vertices, faces, source, error, info)

    def close(self):
        """Let the child go (it reports its peak memory as it leaves)."""
        if self._process is None:
            return
        try:
            self._conn.send(None)
            if self._conn.poll(5):
                self.peak_bytes = int(self._conn.recv())
        except (EOFError, OSError):
            pass
        self._stop()

    def _stop(self):
        try:
            self._process.wait(5)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._conn.close()
        self._process = None
        if self._shared is not None:
            self._shared.close()
            self._shared = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def serve(fd: int, shared_fd: int):
    """The child's loop: one brick a message, its arrays in the shared file (the answer's
    after them); None to stop, answered by its peak memory."""
    from .memory import peak_memory_bytes
    from .simplify import simplify

    shared = child.SharedArrays(shared_fd)

    def answer(job):
        header, end, tolerance = job
        vertices, faces, locked, *seams = shared.get(header)
        try:
            out = simplify(vertices, faces, tolerance, locked=locked,
                           seams=seams[0] if seams else None)
        except Exception as e:  # noqa: BLE001  (sent back and raised there)
            return False, e
        out_header, _ = shared.put([out.vertices, out.faces, out.source_vertex, out.face_error],
                                   start=end)
        return True, (out_header, out.info)

    child.serve(fd, answer, farewell=peak_memory_bytes)
