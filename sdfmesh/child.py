"""A helper process on a socket pair: how the live view's mesh worker and the bricks'
simplifier each get a process of their own.

The child is a fresh interpreter (`python -c ...`), not a multiprocessing child:
forking a process that runs OpenCL threads is unsafe, and "spawn" would re-run the
caller's main script.  It imports this very sdfmesh (its folder first on sys.path,
and `-P`: not the working directory's, which may hold another checkout).  Messages
are pickled objects (multiprocessing's Connection); None asks the child to leave.
Large arrays can travel beside the messages in a file both processes map
(SharedArrays): a pickled brick crossed the socket in 20-40 ms, several copies and
many small writes, against a few ms for one copy in.
"""

from __future__ import annotations

import mmap
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # the folder that holds this sdfmesh


def start(module: str, function: str, extra_fds=(), **popen) -> tuple[subprocess.Popen, object]:
    """Run module.function(fd, *extra_fds) in a fresh interpreter; (its process, this
    end's Connection).  extra_fds: more file descriptors the child gets (the same
    numbers there).  popen: more arguments for subprocess.Popen (start_new_session, ...)."""
    from multiprocessing.connection import Connection

    mine, theirs = socket.socketpair()
    try:
        fds = (theirs.fileno(), *extra_fds)
        code = (f"import sys; sys.path.insert(0, {str(PACKAGE_ROOT)!r}); "
                f"from {module} import {function}; {function}({', '.join(map(str, fds))})")
        process = subprocess.Popen([sys.executable, "-P", "-c", code], pass_fds=fds, **popen)
    except BaseException:
        mine.close()
        raise
    finally:
        theirs.close()
    return process, Connection(mine.detach())


class SharedArrays:
    """NumPy arrays passed between two processes through one file both map.

    put() copies arrays into the file (growing it) and returns a small header, sent
    as a message; get(header) on the other side gives views of them, valid until
    the file is written again.  The two sides take turns (one request, one answer),
    so neither writes while the other reads.  The file is anonymous (memfd on
    Linux, else an unlinked temporary file) and goes with its last descriptor.
    """

    ALIGN = 64

    def __init__(self, fd: int | None = None):
        if fd is None:
            fd = (os.memfd_create("sdfmesh-arrays") if hasattr(os, "memfd_create")
                  else os.dup(tempfile.TemporaryFile().fileno()))
        self.fd = fd
        self._map = None

    def put(self, arrays, start: int = 0) -> tuple[list, int]:
        """Copy arrays in from byte `start`; (header, the byte after the last)."""
        arrays = [np.ascontiguousarray(a) for a in arrays]
        header, end = [], start
        for a in arrays:
            header.append((a.dtype.str, a.shape, end))
            end += -(-a.nbytes // self.ALIGN) * self.ALIGN
        if end == start:
            return header, end
        if end > os.fstat(self.fd).st_size:
            os.ftruncate(self.fd, end)
        mapped = self._mapping(end)
        for a, (_, _, offset) in zip(arrays, header):
            np.frombuffer(mapped, a.dtype, a.size, offset).reshape(a.shape)[...] = a
        return header, end

    def get(self, header) -> list:
        """Views of the arrays a header names (copy what must outlive the next put)."""
        end = max(0, *(offset + np.dtype(d).itemsize * int(np.prod(shape))
                       for d, shape, offset in header))
        if end == 0:  # nothing but empty arrays
            return [np.empty(shape, np.dtype(d)) for d, shape, _ in header]
        mapped = self._mapping(end)
        return [np.frombuffer(mapped, np.dtype(d), int(np.prod(shape)), offset).reshape(shape)
                for d, shape, offset in header]

    def _mapping(self, end: int):
        if self._map is None or len(self._map) < end:
            # A view of the old mapping may still be alive: let it close with the view.
            self._map = mmap.mmap(self.fd, max(end, os.fstat(self.fd).st_size, 1))
        return self._map

    def close(self):
        self._map = None
        os.close(self.fd)


def serve(fd: int, answer, farewell=None):
    """The child's loop: conn.send(answer(message)) for each message until None (or
    until the parent has gone); farewell(), if given, is sent back before leaving."""
    from multiprocessing.connection import Connection

    conn = Connection(fd)
    while True:
        try:
            message = conn.recv()
        except EOFError:  # the parent has gone
            return
        if message is None:
            if farewell is not None:
                conn.send(farewell())
            return
        conn.send(answer(message))
