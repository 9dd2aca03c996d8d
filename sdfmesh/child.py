"""A helper process on a socket pair: how the live view's mesh worker and the bricks'
simplifier each get a process of their own.

The child is a fresh interpreter (`python -c ...`), not a multiprocessing child:
forking a process that runs OpenCL threads is unsafe, and "spawn" would re-run the
caller's main script.  Messages are pickled objects (multiprocessing's Connection);
None asks the child to leave.
"""

from __future__ import annotations

import socket
import subprocess
import sys


def start(module: str, function: str, **popen) -> tuple[subprocess.Popen, object]:
    """Run module.function(fd) in a fresh interpreter; (its process, this end's Connection).
    popen: more arguments for subprocess.Popen (start_new_session, ...)."""
    from multiprocessing.connection import Connection

    mine, theirs = socket.socketpair()
    try:
        code = f"from {module} import {function}; {function}({theirs.fileno()})"
        process = subprocess.Popen([sys.executable, "-c", code], pass_fds=(theirs.fileno(),),
                                   **popen)
    except BaseException:
        mine.close()
        raise
    finally:
        theirs.close()
    return process, Connection(mine.detach())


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
