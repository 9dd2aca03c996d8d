"""The command line: `sdfmesh mesh | info | devices | render | compare | simulate | bench | view`.

One module a command (`add_parser` and `run`), the shared options in options.py.

Exit codes: 0 done; 1 the mesh failed validation and was not written;
2 a mistake in the scene, the flags or the request (too large, nothing to mesh);
3 OpenCL is missing or a program failed to build; 4 an output could not be
written (nothing partial is left); 130 interrupted (nothing partial is left).
"""

from __future__ import annotations

import argparse
import sys

from .. import __version__
from ..errors import SdfmeshError
from . import bench, compare, devices, info, mesh, render, simulate, view

EXIT_INTERRUPTED = 130
# In the order of `sdfmesh --help`.
MODULES = {"mesh": mesh, "info": info, "devices": devices, "bench": bench, "render": render,
           "compare": compare, "simulate": simulate, "view": view}
COMMANDS = {name: module.run for name, module in MODULES.items()}


def _parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    p = argparse.ArgumentParser(prog="sdfmesh", description="Signed-distance fractals to closed meshes.")
    p.add_argument("--version", action="version", version=f"sdfmesh {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    return p, {name: module.add_parser(sub) for name, module in MODULES.items()}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, commands = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # what parse_args says, but bench's in its own words, as when it had its own parser
        (commands["bench"] if args.command == "bench" else parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    try:
        return COMMANDS[args.command](args)
    except SdfmeshError as e:
        print(f"sdfmesh: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("sdfmesh: interrupted; no output was written", file=sys.stderr)
        return EXIT_INTERRUPTED
