"""The options commands share, declared once: --set, -q, --resolution, --max-memory, --report.

With their checks, and the writing of the report.
"""

from __future__ import annotations

import json

SCENE_HELP = "scene file (.toml)"


def add_set(p, example: str = "--set sdf.level=2", when: str = "") -> None:
    """--set PATH=VALUE: overrides of the scene's values, as `scene.load_scene` takes them."""
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help=f"override a scene value{when}, e.g. {example} (repeatable)")


def add_quiet(p, help: str = "no progress and no summary") -> None:
    p.add_argument("-q", "--quiet", action="store_true", help=help)


def add_resolution(p, help: str) -> None:
    p.add_argument("--resolution", type=int, help=help)


def check_resolution(args) -> None:
    """Refuse a --resolution under the grid's minimum before any work."""
    from ..grid import check_resolution as check

    if args.resolution is not None:
        check(args.resolution, "--resolution")


def add_max_memory(p, help: str) -> None:
    p.add_argument("--max-memory", help=help)


def max_memory(args) -> int | None:
    """--max-memory in bytes, or None for the default budget."""
    from ..memory import parse_bytes

    return parse_bytes(args.max_memory) if args.max_memory else None


def add_report(p, help: str) -> None:
    p.add_argument("--report", help=help)


def check_report(args) -> None:
    """Refuse a bad --report path before the work, not after."""
    from ..export import check_output_path

    if args.report:
        check_output_path(args.report, formats={".json": "json"})


def write_report(args, report: dict) -> None:
    """The report as indented JSON at --report, written atomically (nothing when not asked)."""
    from ..export import write_bytes

    if args.report:
        write_bytes(args.report, json.dumps(report, indent=2).encode())
