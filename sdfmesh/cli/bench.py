"""`sdfmesh bench`: its options, also those of `python -m sdfmesh.bench`.

The sweep's child processes run `python -m sdfmesh.bench`; the sweep itself is
sdfmesh/bench.py.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from .. import bench

    p.add_argument("--quick", action="store_true", help="two small resolutions")
    p.add_argument("--scenes", default=",".join(bench.SCENES),
                   help="comma-separated: " + ", ".join(bench.SCENES))
    p.add_argument("--resolutions", help="comma-separated, e.g. 64,128,256")
    p.add_argument("--methods", default=",".join(bench.METHODS),
                   help="comma-separated: " + ", ".join(bench.METHODS))
    p.add_argument("--repeat", type=int, default=3, help="runs per point (the median is kept)")
    p.add_argument("--out", default="benchmarks/results", help="folder for bench.md, .json, .png")
    p.add_argument("--point", nargs=4, help=argparse.SUPPRESS)  # the child processes' work
    p.add_argument("--error", nargs=3, help=argparse.SUPPRESS)
    return p


def _layout() -> dict:
    from .. import bench

    return {"description": bench.__doc__, "formatter_class": argparse.RawDescriptionHelpFormatter}


def add_parser(subparsers):
    return add_arguments(subparsers.add_parser(
        "bench", help="meshing speed against error, all methods side by side "
                      "(sdfmesh bench --help for its options)", **_layout()))


def standalone_parser() -> argparse.ArgumentParser:
    """The same options for `python -m sdfmesh.bench`."""
    return add_arguments(argparse.ArgumentParser(prog="sdfmesh bench", **_layout()))


def run(args) -> int:
    from ..bench import run

    return run(args)
