"""Argument checks: one rule per kind of value, each refusal naming the argument.

Library code names the argument as the caller wrote it ("restitution", "camera.fov");
only the command line words the same refusals with its flags ("--restitution"), by
passing the flag as the name.  `error(name, message)` builds the exception: a
UsageError "name: message" by default, or SceneError for a scene field (it takes
the same two arguments).

    number(value, "friction", low=0)             # "friction: must be >= 0, got -1"
    number(value, "restitution", low=0, high=1)  # "restitution: must be in [0, 1], got 2"
    count(value, "count")                        # "count: must be a whole number >= 1, got 0"

A rule with both bounds names the interval; a caller that wants to name only the
bound that was crossed checks each bound on its own (two calls).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import UsageError


def fmt(x: float) -> str:
    """A bound as a user would write it: 1, not 1.0."""
    return str(int(x)) if float(x).is_integer() else str(x)


def show(value) -> str:
    """A value as a user wrote it, for error messages."""
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, tuple):
        return str(list(value))
    if isinstance(value, np.ndarray):
        return str(value.tolist())
    return str(value)


def usage(name: str, message: str) -> UsageError:
    return UsageError(f"{name}: {message}")


def is_number(v) -> bool:
    """An int or float (NumPy's too), not a bool."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _float(value) -> float:
    """float(value), with ints too large for a float as +-inf."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _range_text(low, high, low_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{fmt(low)}, {fmt(high)}]"
    if low is not None:
        return f"{'>' if low_open else '>='} {fmt(low)}"
    return f"<= {fmt(high)}"


def _in_range(v: float, low, high, low_open: bool) -> bool:
    if low is not None and ((v <= low) if low_open else (v < low)):
        return False
    return high is None or v <= high


def number(value, name: str, low: float | None = None, high: float | None = None,
           low_open: bool = False, finite: bool = True, error=usage, show=show) -> float:
    """A finite number (float), optionally >= low (> low with low_open) and <= high."""
    if not is_number(value):
        raise error(name, f"must be a number, got {show(value)}")
    v = _float(value)
    if finite and not math.isfinite(v):
        raise error(name, f"must be a finite number, got {show(value)}")
    if not _in_range(v, low, high, low_open):
        raise error(name, f"must be {_range_text(low, high, low_open)}, got {show(value)}")
    return v


def count(value, name: str, low: int = 1, high: int | None = None, error=usage) -> int:
    """A whole number (an int, or a float with no fraction) >= low and <= high."""
    whole = is_number(value) and math.isfinite(_float(value)) and _float(value).is_integer()
    if not whole or not _in_range(_float(value), low, high, False):
        bounds = f" >= {low}" if high is None else f" in [{low}, {high}]"
        raise error(name, f"must be a whole number{bounds}, got {show(value)}")
    return int(value)


def boolean(value, name: str, error=usage) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise error(name, f"must be true or false, got {show(value)}")
    return bool(value)


def vec3(value, name: str, error=usage) -> tuple[float, float, float]:
    """Three finite numbers, from a list, tuple or array."""
    items = np.asarray(value).ravel().tolist() if isinstance(value, np.ndarray) else value
    if (not isinstance(items, (list, tuple)) or len(items) != 3
            or not all(is_number(v) and math.isfinite(float(v)) for v in items)):
        raise error(name, f"must be three finite numbers, got {show(value)}")
    return tuple(float(v) for v in items)


def array(value, name: str, shape, error=usage) -> np.ndarray:
    """A finite float64 array reshaped to `shape` (-1 for any length, shown as N)."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(name, "must be an array of numbers") from None
    want = tuple(shape)
    try:
        a = a.reshape(want)
    except ValueError:
        shown = "(" + ", ".join("N" if s == -1 else str(s) for s in want) + ")"
        raise error(name, f"must have shape {shown}, got {a.shape}") from None
    if not np.isfinite(a).all():
        raise error(name, f"must be finite, got {a[~np.isfinite(a)].flat[0]}")
    return a
