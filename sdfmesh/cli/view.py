"""`sdfmesh view`: serve the live view of a scene in the browser.

    sdfmesh view examples/menger.toml             # http://127.0.0.1:8000/
    sdfmesh view examples/menger.toml --port 0    # any free port
    sdfmesh view examples/rock.toml --set sdf.octaves=3 --max-resolution 128

It prints its address and opens nothing; Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import sys
import threading

from ..errors import UsageError
from . import options


def add_parser(subparsers) -> argparse.ArgumentParser:
    v = subparsers.add_parser("view", help="serve a live view of a scene in the browser: sliders, "
                                           "the sphere-traced image and the mesh side by side")
    v.add_argument("scene", help=options.SCENE_HELP)
    v.add_argument("--port", type=int, default=8000, help="TCP port (default 8000; 0: any free port)")
    v.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    options.add_set(v, when=" before serving")
    v.add_argument("--max-resolution", type=int, default=256,
                   help="the finest mesh the page may ask for (default 256): the time budget")
    options.add_max_memory(v, "memory budget of one mesh, e.g. 1.5G (default: 70%% of what is free)")
    options.add_quiet(v, "print nothing but errors")
    return v


def run(args) -> int:
    from ..grid import check_resolution
    from ..view import Limits, ViewState, make_server

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0..65535, got {args.port}")
    check_resolution(args.max_resolution, "--max-resolution")
    limits = Limits(max_resolution=args.max_resolution, max_memory=options.max_memory(args))
    # The scene is checked before the port is taken, so a bad scene fails at once.
    state = ViewState(args.scene, args.set, limits, start_worker=False)
    server = make_server(state, args.host, args.port)
    state.worker.start()
    stop = threading.Event()
    warm = threading.Thread(target=state.warm_up, kwargs={"stop": stop}, name="sdfmesh-warm-up",
                            daemon=True)
    warm.start()
    if not args.quiet:
        print(f"sdfmesh view: serving {state.scene.source} at {server.url}  (Ctrl-C stops)",
              flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        if not args.quiet:
            print("sdfmesh view: stopped", file=sys.stderr)
    finally:
        # An OpenCL call still running when the interpreter exits aborts the process:
        # the warm-up stops after its current frame, and is waited for.
        stop.set()
        warm.join()
        server.server_close()
        state.close()
    return 0
