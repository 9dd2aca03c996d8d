"""OpenCL: which device, building programs, caching them.

The fastest device is chosen (a GPU before a CPU; among CPU drivers the newest
PoCL), unless SDFMESH_DEVICE names one ("0:0" for platform 0 device 0, or a part
of its name).  Built programs are cached in memory per process and on disk by
pyopencl and PoCL under SDFMESH_CACHE_DIR (default ~/.cache/sdfmesh), so a second
process skips the ~1 s cold build.  Set SDFMESH_DEBUG=1 to print the generated
source of every program built.  A program that fails to build is saved, with its
build log, under SDFMESH_FAILED_BUILDS (default: the temp folder), named after
the scene that produced it.
"""

from __future__ import annotations

import copy
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from .errors import DeviceError
from .interface import build_defines


def cache_dir() -> Path:
    root = os.environ.get("SDFMESH_CACHE_DIR") or Path.home() / ".cache" / "sdfmesh"
    return Path(root)


def _prepare_environment():
    # PoCL reads its cache location when it is first loaded, so set it before
    # pyopencl is imported.
    os.environ.setdefault("POCL_CACHE_DIR", str(cache_dir() / "pocl"))


def _import_cl():
    _prepare_environment()
    try:
        import pyopencl as cl
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise DeviceError(f"pyopencl is not installed ({e}); run: pip install 'pyopencl[pocl]'") from e
    return cl


@dataclass(frozen=True)
class DeviceInfo:
    platform_index: int
    device_index: int
    platform: str
    name: str
    kind: str
    version: str
    compute_units: int
    global_memory: int
    double: bool

    @property
    def label(self) -> str:
        return f"{self.name} [{self.platform}, {self.version}]"


def _kind(cl, dev) -> str:
    t = dev.type
    if t & cl.device_type.GPU:
        return "GPU"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "CPU"


def list_devices() -> list[DeviceInfo]:
    cl = _import_cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error as e:
        raise DeviceError(
            "no OpenCL platform found. Install a driver: pip install pocl-binary-distribution, "
            f"or on Debian: apt-get install pocl-opencl-icd ({e})") from e
    out = []
    for pi, plat in enumerate(platforms):
        try:
            devices = plat.get_devices()
        except cl.Error:
            continue
        for di, dev in enumerate(devices):
            out.append(DeviceInfo(pi, di, plat.name.strip(), dev.name.strip(), _kind(cl, dev),
                                  plat.version.strip(), dev.max_compute_units,
                                  dev.global_mem_size, bool(dev.double_fp_config)))
    if not out:
        raise DeviceError("OpenCL found no device. Install a driver: pip install "
                          "pocl-binary-distribution, or on Debian: apt-get install pocl-opencl-icd")
    return out


def _rank(d: DeviceInfo):
    kind = {"GPU": 2, "accelerator": 1, "CPU": 0}[d.kind]
    version = tuple(int(x) for x in re.findall(r"PoCL (\d+)\.(\d+)", d.version)[:1][0]) \
        if "PoCL" in d.version else (0, 0)
    # Release builds before release candidates of the same version.
    return (kind, version, "rc" not in d.version, d.compute_units)


def choose_device(devices: list[DeviceInfo]) -> DeviceInfo:
    wanted = os.environ.get("SDFMESH_DEVICE", "").strip()
    if wanted:
        m = re.fullmatch(r"(\d+):(\d+)", wanted)
        for d in devices:
            if (m and (d.platform_index, d.device_index) == (int(m[1]), int(m[2]))) or (
                    not m and wanted.lower() in f"{d.platform} {d.name}".lower()):
                return d
        raise DeviceError(f"SDFMESH_DEVICE={wanted!r} matches no device; see `sdfmesh devices`")
    return max(devices, key=_rank)


class Runtime:
    """One OpenCL context and queue on the chosen device."""

    def __init__(self, info: DeviceInfo):
        cl = _import_cl()
        self.cl = cl
        self.info = info
        device = cl.get_platforms()[info.platform_index].get_devices()[info.device_index]
        self.device = device
        self.context = cl.Context([device])
        self.queue = cl.CommandQueue(self.context)
        self._programs: dict[tuple[str, tuple[str, ...]], object] = {}

    def with_own_queue(self) -> Runtime:
        """The same device, context and built programs with a command queue of its own,
        for kernels that run beside this one's from another thread."""
        twin = copy.copy(self)  # shares the program cache
        twin.queue = self.cl.CommandQueue(self.context)
        return twin

    def build(self, source: str, double: bool = False, defines: dict | None = None,
              options: tuple[str, ...] = ()):
        """Build (or fetch from cache) a program; a failure names the saved source and log.

        Every program is built with the layout constants of interface.build_defines()
        (-DLANES=16, ...), SDF_DOUBLE and `defines` (more -DNAME=value constants);
        `options` adds more build options (tests ask for -cl-kernel-arg-info)."""
        if double and not self.info.double:
            raise DeviceError(f"{self.info.label} has no double precision; use precision=\"float\"")
        flags = (f"-DSDF_DOUBLE={int(double)}",
                 *(f"-D{k}={v}" for k, v in {**build_defines(), **(defines or {})}.items()),
                 "-cl-mad-enable", *options)
        key = (source, flags)
        if key in self._programs:
            return self._programs[key]
        if os.environ.get("SDFMESH_DEBUG"):
            print(_numbered(source), file=sys.stderr)
        cache = cache_dir() / "pyopencl"
        cache.mkdir(parents=True, exist_ok=True)
        try:
            program = self.cl.Program(self.context, source).build(
                options=list(flags), cache_dir=str(cache))
        except self.cl.Error as e:
            saved = _save_failed(source, str(e))
            raise DeviceError(f"an OpenCL program failed to build on {self.info.label}; "
                              f"source and build log saved to {saved}") from e
        self._programs[key] = program
        return program


# Work-items per work-group.  Each work-item already handles 16 points or rays as
# vectors, so groups need not be large; left to itself PoCL took the whole row
# count (3900 work-items) as one group, and its work-group loops then kept every
# item's private double16 values on a worker thread's stack, which overflowed
# now and then (a crash inside the kernel).
MAX_GROUP = 16


def local_size(global_size: tuple[int, ...]) -> tuple[int, ...]:
    """A small work-group shape that divides the global size exactly."""
    first = math.gcd(int(global_size[0]), MAX_GROUP) or 1
    return (first,) + (1,) * (len(global_size) - 1)


def launch(queue, kernel, global_size: tuple[int, ...]):
    """Enqueue a kernel with an explicit small work-group (see local_size)."""
    import pyopencl as cl

    global_size = tuple(int(g) for g in global_size)
    return cl.enqueue_nd_range_kernel(queue, kernel, global_size, local_size(global_size))


def _numbered(source: str) -> str:
    return "\n".join(f"{i + 1:5d}  {line}" for i, line in enumerate(source.splitlines()))


def failed_builds_dir() -> Path:
    return Path(os.environ.get("SDFMESH_FAILED_BUILDS") or tempfile.gettempdir())


def _save_failed(source: str, log: str) -> Path:
    """Save a program that failed to build, headed by the scene that produced it: the
    scene file and a hash of its tree (also in the file name), or 'no scene'."""
    from .codegen import describe_program

    described = describe_program(source)
    scene, tree = described if described else ("no scene (one of sdfmesh's own kernels)", None)
    folder = failed_builds_dir()
    folder.mkdir(parents=True, exist_ok=True)
    prefix = f"sdfmesh-build-{tree}-" if tree else "sdfmesh-build-"
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=".cl", dir=folder)
    header = (f"/* sdfmesh: this program failed to build; the build log is at the end.\n"
              f"   scene: {scene.replace('*/', '* /')}\n"
              + (f"   tree: {tree} (SHA-256 of the node tree and its numbers)\n" if tree else "")
              + "   Line numbers below count from the #line mark, as in the log. */\n#line 1\n")
    with os.fdopen(fd, "w") as f:
        f.write(header)
        f.write(source)
        f.write("\n/* build log:\n" + log.replace("*/", "* /") + "\n*/\n")
    return Path(name)


@lru_cache(maxsize=1)
def default_runtime() -> Runtime:
    return Runtime(choose_device(list_devices()))
