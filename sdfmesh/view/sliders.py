"""The slider model: every numeric parameter of a scene's tree, with a range the node accepts."""

from __future__ import annotations

import math

from ..errors import SceneError
from ..nodes import Node, Param


def list_parameters(root: Node) -> list[dict]:
    """Every numeric parameter of the tree (vec3 components one by one), in tree order,
    with a slider range: [{"path", "node", "name", "type", "value", "min", "max", "step"}]."""
    out = []
    for node in root.walk():
        for param in node.params:
            value = node.values[param.name]
            if param.kind == "vec3":
                for i, component in enumerate(value):
                    out.append(_parameter(node, param, f"{param.name}[{i}]", component, "float"))
            else:
                out.append(_parameter(node, param, param.name, value, param.kind))
    return out


def _parameter(node: Node, param: Param, name: str, value, kind: str) -> dict:
    low, high, step = slider_range(param, value)
    low, high = (_tidy(_within_checks(node, param, name, value, end, kind)) for end in (low, high))
    return {"path": f"{node.path}.{name}", "node": node.type_name, "node_path": node.path,
            "name": name, "type": kind, "value": value, "min": low, "max": high, "step": step,
            "doc": param.doc}


def _tidy(x):
    """4.199999999999999 -> 4.2: slider ends are shown to the user."""
    return x if isinstance(x, int) else float(f"{x:.10g}")


def _within_checks(node: Node, param: Param, name: str, value, end, kind: str):
    """`end`, or a point nearer `value` that the node accepts: a Param has no limits for
    what its node checks across values (a box's edges > 0, a rotation axis not zero)."""
    for _ in range(12):
        if end == value or _accepts(node, param, name, end):
            return end
        end = value + (end - value) / 2
        if kind == "int":
            end = int(round(end))
    return value


def _accepts(node: Node, param: Param, name: str, candidate) -> bool:
    values = dict(node.values)
    if param.kind == "vec3":
        component = int(name[name.index("[") + 1:-1])
        vector = list(values[param.name])
        vector[component] = candidate
        values[param.name] = vector
    else:
        values[param.name] = candidate
    try:
        type(node)(*node.children, path=node.path, **values)
    except SceneError:
        return False
    return True


def slider_range(param: Param, value: float) -> tuple[float, float, float]:
    """(min, max, step) of a slider for `param` at `value`.

    The Param's own limits where it has them; an open lower limit is not offered
    (its slider starts one step above).  Where a side is unlimited the slider spans
    about twice the current value.  Whole numbers step by 1 and, since each level
    of a fractal multiplies its cost, reach at most twice the current value (+4).
    """
    if param.kind == "int":
        low = param.low if param.low is not None else min(0, value)
        high = max(2 * value, value + 4)
        if param.high is not None:
            high = min(param.high, high)
        return int(low), int(max(high, value)), 1
    if param.name == "degrees":  # an angle: one full turn
        low, high = min(-180.0, value), max(180.0, value)
    else:
        reach = 2 * max(abs(value), 1.0)
        low = param.low if param.low is not None else value - reach
        span = 2 * (value - low) if value > low else max(1.0, abs(low))
        high = param.high if param.high is not None else low + span
    step = nice_step((high - low) / 200)
    if param.low_open and low == param.low:
        low += step
    return float(min(low, value)), float(max(high, value)), step


def nice_step(x: float) -> float:
    """The 1, 2 or 5 times a power of ten nearest below x."""
    if x <= 0:
        return 0.01
    power = 10.0 ** math.floor(math.log10(x))
    for m in (5, 2, 1):
        if m * power <= x:
            return float(f"{m * power:.12g}")
    return power
