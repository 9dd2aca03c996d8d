"""Scene files: declarative TOML, validated, never executed.

    [sdf]                      # the root node
    type = "difference"
    [[sdf.children]]
    type = "menger"
    level = 3
    [[sdf.children]]
    type = "sphere"
    radius = 0.4

    [mesh]                     # optional defaults for `sdfmesh mesh`
    resolution = 256

`--set PATH=VALUE` edits the parsed table before validation, so an override is
checked exactly like the file (`--set sdf.children[1].radius=-1` is refused
with that path).

A scene may nest MAX_DEPTH levels and hold MAX_NODES nodes (nodes.py), in a file
of at most MAX_FILE_BYTES.  Scenes beyond are refused before anything is built,
most of them before the TOML is even parsed: a header 3,000 levels deep is
itself 27 kB, so such a file is 40 MB, and parsing it alone took 25 s.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import SceneError, UsageError
from .grid import MIN_RESOLUTION
from .nodes import MAX_DEPTH, MAX_NODES, NODE_TYPES, Node, _show

PRECISIONS = ("float", "double")
MAX_FILE_BYTES = 64 * 2 ** 20  # a file of MAX_NODES nodes is about 14 MB


@dataclass(frozen=True)
class MeshSettings:
    resolution: int = 128
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    precision: str = "float"


@dataclass
class Scene:
    root: Node
    mesh: MeshSettings = field(default_factory=MeshSettings)
    render: dict = field(default_factory=dict)
    source: str = "<python>"


def as_scene(value, name: str = "scene") -> Scene:
    """A Scene as it is, or a node tree as a Scene with the default settings; the one rule
    for API functions that take either."""
    if isinstance(value, Scene):
        return value
    if isinstance(value, Node):
        return Scene(root=value)
    raise UsageError(f"{name}: must be a Scene or a node tree, got {type(value).__name__}")


def build_node(table: Any, path: str = "sdf") -> Node:
    """A validated node tree from a parsed TOML table."""
    if not isinstance(table, dict):
        raise SceneError(path, f"must be a table with a `type`, got {_show(table)}")
    if "type" not in table:
        raise SceneError(f"{path}.type", f"missing; one of: {', '.join(sorted(NODE_TYPES))}")
    kind = table["type"]
    if not isinstance(kind, str) or kind not in NODE_TYPES:
        raise SceneError(f"{path}.type",
                         f"unknown node type {_show(kind)}; known: {', '.join(sorted(NODE_TYPES))}")
    cls = NODE_TYPES[kind]
    raw_children = table.get("children", [])
    if cls.max_children == 0 and "children" in table:
        raise SceneError(f"{path}.children", f"{kind} takes no children")
    if not isinstance(raw_children, list):
        raise SceneError(f"{path}.children", f"must be an array of tables, got {_show(raw_children)}")
    children = [build_node(c, f"{path}.children[{i}]") for i, c in enumerate(raw_children)]
    values = {k: v for k, v in table.items() if k not in ("type", "children")}
    return cls(*children, path=path, **values)


def _mesh_settings(table: Any) -> MeshSettings:
    if not isinstance(table, dict):
        raise SceneError("mesh", f"must be a table, got {_show(table)}")
    known = {"resolution", "bounds", "precision"}
    for key in table:
        if key not in known:
            raise SceneError(f"mesh.{key}", f"unknown setting (known: {', '.join(sorted(known))})")
    res = table.get("resolution", MeshSettings.resolution)
    if isinstance(res, bool) or not isinstance(res, int):
        raise SceneError("mesh.resolution", f"must be a whole number, got {_show(res)}")
    if res < MIN_RESOLUTION:
        raise SceneError("mesh.resolution", f"must be >= {MIN_RESOLUTION}, got {res}")
    bounds = table.get("bounds")
    if bounds is not None:
        ok = (isinstance(bounds, list) and len(bounds) == 2 and all(
            isinstance(b, list) and len(b) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in b) for b in bounds))
        if not ok:
            raise SceneError("mesh.bounds", f"must be [[x0, y0, z0], [x1, y1, z1]], got {_show(bounds)}")
        if any(bounds[0][i] >= bounds[1][i] for i in range(3)):
            raise SceneError("mesh.bounds", f"each minimum must be below its maximum, got {bounds}")
        bounds = (tuple(map(float, bounds[0])), tuple(map(float, bounds[1])))
    precision = table.get("precision", "float")
    if precision not in PRECISIONS:
        raise SceneError("mesh.precision", f"must be one of {', '.join(PRECISIONS)}, got {_show(precision)}")
    return MeshSettings(resolution=res, bounds=bounds, precision=precision)


def check_tree_size(table: Any, path: str = "sdf") -> None:
    """Refuse a parsed tree deeper than MAX_DEPTH or larger than MAX_NODES, without
    recursion and before any node is built (build_node recurses once per level)."""
    stack = [(table, 1, path)]
    count = 0
    while stack:
        node, depth, where = stack.pop()
        if depth > MAX_DEPTH:
            raise SceneError(shorten_path(where), deeper_message(f"{depth:,} here"))
        count += 1
        if count > MAX_NODES:
            raise SceneError(path, f"more than {MAX_NODES:,} nodes; sdfmesh meshes at most "
                                   f"{MAX_NODES:,}")
        children = node.get("children") if isinstance(node, dict) else None
        if isinstance(children, list):
            stack.extend((c, depth + 1, f"{where}.children[{i}]") for i, c in enumerate(children))


def deeper_message(here: str = "") -> str:
    return (f"nesting deeper than {MAX_DEPTH} levels{f' ({here})' if here else ''}; merge "
            "chains of transforms (translate inside translate) into one")


def shorten_path(path: str, keep: int = 3) -> str:
    """sdf.children[0].children[0]...children[0] for a path too long to read."""
    steps = path.split(".")
    if len(steps) <= 2 * keep:
        return path
    return ".".join(steps[:keep]) + "..." + steps[-1]


def scene_from_table(data: dict, source: str = "<table>") -> Scene:
    for key in data:
        if key not in ("sdf", "mesh", "render"):
            raise SceneError(key, "unknown table (known: sdf, mesh, render)")
    if "sdf" not in data:
        raise SceneError("sdf", "missing: a scene needs an [sdf] table with the root node")
    render = data.get("render", {})
    if not isinstance(render, dict):
        raise SceneError("render", f"must be a table, got {_show(render)}")
    check_tree_size(data["sdf"])
    root = build_node(data["sdf"])
    root.origin = source  # named in saved build failures (codegen.describe_program)
    return Scene(root=root, mesh=_mesh_settings(data.get("mesh", {})), render=render,
                 source=source)


# A table header, [sdf.children] or [[sdf.children.children]]: its key (an array of numbers
# on a line of its own has commas, so it is not taken for one).
_HEADER = re.compile(r"""^[ \t]*\[\[?([\w\-. \t"']*)\]""", re.M)
# A `type =` key, the one key every node has, in a header table or an inline table.
_TYPE_KEY = re.compile(r"""(?:^|[{,])[ \t]*["']?type["']?[ \t]*=""", re.M)


def check_text_size(text: str, source: str) -> None:
    """Refuse a scene too deep or too large from its text alone, before parsing it.

    Each level of a [[...children]] header adds a key to it, so a deep scene's
    headers grow with its depth (and its file with the square of it); every node
    has a `type =` key, so counting those bounds the nodes."""
    for m in _HEADER.finditer(text):
        key = m.group(1).strip()
        depth = key.count(".") + 1
        if depth > MAX_DEPTH:
            line = text.count("\n", 0, m.start()) + 1
            raise SceneError(shorten_path(re.sub(r"\s+", "", key)),
                             deeper_message(f"{depth:,} at line {line:,} of {source}"))
    found = sum(1 for _ in itertools.islice(_TYPE_KEY.finditer(text), MAX_NODES + 1))
    if found > MAX_NODES:
        raise SceneError("sdf", f"more than {MAX_NODES:,} nodes (`type =` keys in {source}); "
                                f"sdfmesh meshes at most {MAX_NODES:,}")


def parse_toml(text: str, source: str) -> dict:
    check_text_size(text, source)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError("", f"{source}: not valid TOML: {e}") from None
    except RecursionError:  # tomllib recurses once per nested inline table or array
        raise SceneError("", f"{source}: nesting too deep to read; a scene may nest at most "
                             f"{MAX_DEPTH} levels (merge chains of transforms into one)") from None


def load_scene(path: str | Path, overrides: list[str] = ()) -> Scene:
    """Read, override and validate a scene file."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise SceneError("", f"{path}: {size / 2 ** 20:,.0f} MiB, more than the "
                                 f"{MAX_FILE_BYTES // 2 ** 20} MiB a scene file may have")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError("", f"{path}: no such scene file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError("", f"{path}: cannot read it ({e})") from None
    data = parse_toml(text, str(path))
    for item in overrides:
        apply_override(data, item)
    return scene_from_table(data, source=str(path))


_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def _parse_path(path: str) -> list[str | int]:
    steps: list[str | int] = []
    for part in path.split("."):
        m = _STEP.fullmatch(part)
        if not m:
            raise SceneError(path, "not a parameter path (expected e.g. sdf.children[1].radius)")
        steps.append(m[1])
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", m[2]))
    return steps


def parse_value(text: str) -> Any:
    """A TOML value (3, 0.5, [1, 2, 3], true, "x"); bare words are taken as strings."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return text


def apply_override(data: dict, item: str) -> None:
    """Apply one `PATH=VALUE` to the parsed scene table, in place."""
    if "=" not in item:
        raise SceneError(item, "--set needs PATH=VALUE, for example sdf.level=2")
    path, text = item.split("=", 1)
    path = path.strip()
    steps = _parse_path(path)
    node: Any = data
    walked = ""
    for step in steps[:-1]:
        walked = f"{walked}[{step}]" if isinstance(step, int) else (f"{walked}.{step}" if walked else step)
        node = _descend(node, step, walked, path)
    last = steps[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise SceneError(path, f"no entry {last} to set")
        node[last] = parse_value(text.strip())
    else:
        if not isinstance(node, dict):
            raise SceneError(path, f"{walked or 'the scene'} is not a table")
        node[last] = parse_value(text.strip())


def _descend(node, step, walked, path):
    if isinstance(step, int):
        if not isinstance(node, list) or step >= len(node):
            size = len(node) if isinstance(node, list) else 0
            raise SceneError(path, f"{walked}: there are only {size} entries")
        return node[step]
    if not isinstance(node, dict):
        raise SceneError(path, f"{walked}: not a table")
    if step not in node:
        if step in ("mesh", "render") and walked == step:  # optional top-level tables
            node[step] = {}
        else:
            raise SceneError(path, f"{walked}: no such table in the scene")
    return node[step]
