"""Request checks: the limits, each field the page sends, and the HTTP status of each refusal."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from .. import checks
from ..camera import Camera
from ..errors import SceneError, SdfmeshError, ValidationError
from ..export import FORMATS
from ..memory import MemoryBudgetExceeded, default_memory_budget


@dataclass(frozen=True)
class Limits:
    """What one request may cost.  Over a limit the request is refused with the reason."""

    max_pixels: int = 1600 * 1200       # one rendered image
    max_side: int = 4096
    max_resolution: int = 256           # mesh cells along the longest edge: the time budget
    max_memory: int | None = None       # bytes for one mesh; None: 70% of what is free now
    mesh_seconds: float = 300.0         # a mesh job running longer is stopped

    def memory(self) -> int:
        return self.max_memory or default_memory_budget()


class RequestError(Exception):
    """A request refused with an HTTP status and a one-line reason."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


class OverBudget(RequestError):
    def __init__(self, message: str):
        super().__init__(413, message)



def parse_json(body: bytes) -> dict:
    def no_constant(name):  # NaN and Infinity are not JSON, whatever Python accepts
        raise ValueError(f"{name} is not a number")

    try:
        data = json.loads(body.decode("utf-8") or "{}", parse_constant=no_constant)
    except (UnicodeDecodeError, ValueError) as e:
        raise RequestError(400, f"the request body is not valid JSON ({e})") from None
    except RecursionError:  # JSON nested deeper than Python's stack: no scene is that deep
        raise RequestError(400, "the request body is nested too deeply") from None
    if not isinstance(data, dict):
        raise RequestError(400, "the request body must be a JSON object")
    return data


def check_fields(data: dict, known: set[str]) -> None:
    for key in data:
        if key not in known:
            raise RequestError(400, f"{key}: unknown field (known: {', '.join(sorted(known))})")


def finite_number(value, path: str) -> float | int:
    """A JSON number as sent (an int stays an int), at most 2^53 in size."""
    v = checks.number(value, path, finite=False, error=SceneError, show=json.dumps)
    if not math.isfinite(v) or isinstance(value, int) and abs(value) > 2 ** 53:
        raise SceneError(path, f"must be a finite number of sensible size, got {value}")
    return value


def toml_number(value: int | float) -> str:
    return str(value) if isinstance(value, int) else repr(float(value))


def parse_camera(data, width: int, height: int) -> Camera:
    """The page's camera (position, target, up, fov); Camera names a bad field."""
    if not isinstance(data, dict):
        raise SceneError("camera", "must be an object with position, target, up and fov")
    check_fields(data, {"position", "target", "up", "fov"})
    missing = [k for k in ("position", "target") if k not in data]
    if missing:
        raise SceneError(f"camera.{missing[0]}", "missing")
    return Camera(position=data["position"], target=data["target"], up=data.get("up", (0, 1, 0)),
                  fov=data.get("fov", 45.0), width=width, height=height)



def export_format(value) -> str:
    names = [f.lstrip(".") for f in FORMATS]
    if not isinstance(value, str) or value.lower() not in names:
        raise SceneError("format", f"must be one of {', '.join(names)}, got {json.dumps(value)}")
    return value.lower()



def error_status(e: SdfmeshError) -> int:
    """400 for a mistake; 413 for a job over the memory budget (memory.MemoryBudgetExceeded:
    mesh_scene's check, with its triangle estimate, or an image's); 422 for a failed mesh."""
    if isinstance(e, ValidationError):
        return 422
    if isinstance(e, MemoryBudgetExceeded):
        return 413
    return 400
