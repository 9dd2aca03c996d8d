"""Host/device interfaces: each kernel's arguments and the layout constants, declared once.

A kernel's arguments are written here as in its .cl file, a typed argument list in
pyopencl's style ("__global real *out, const int ny, ..."), and bound by name:

    SAMPLE_POINTS.bind(kernel, real, out=out_buf, P=params, px=x, py=y, pz=z)

binds them in the declared order, makes each scalar the declared type (`real` is the
program's precision) and refuses a missing or unknown name.  The constants both
sides use (LANES) go to every build as -D options (runtime.Runtime.build), so the
OpenCL sources never restate them; one program's own layouts and codes (the
tracer's render.SETTINGS, render.INTEGERS, STATUS_*) go to its build alike.
tests/test_kernels.py builds every declared kernel and checks its arguments, names
and types, against the declaration.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

# Points (rays, spheres) per work-item: every SDF runs on a 16-wide vector (vreal,
# kernels/prelude.cl), so host arrays are padded to a multiple of LANES.
LANES = 16


def build_defines() -> dict[str, int]:
    """The layout constants every program is built with (-DNAME=value)."""
    return {"LANES": LANES}


_SCALARS = {"int": np.int32, "uint": np.uint32, "float": np.float32}


@dataclass(frozen=True)
class Arg:
    """One kernel argument: its name, its C type without qualifiers, and whether it is
    a __global pointer."""

    name: str
    type: str
    pointer: bool
    const: bool

    def value(self, value, real):
        if self.pointer:
            return value
        return (real if self.type == "real" else _SCALARS[self.type])(value)


@dataclass(frozen=True)
class KernelInterface:
    """A kernel of `source` (a file under kernels/) and its arguments in order."""

    source: str
    name: str
    args: tuple[Arg, ...]

    @classmethod
    def declare(cls, source: str, name: str, arg_list: str) -> KernelInterface:
        kernel = cls(source, name, tuple(_parse(a) for a in arg_list.split(",") if a.strip()))
        names = [a.name for a in kernel.args]
        if len(set(names)) != len(names):
            raise ValueError(f"{name}: an argument name is declared twice")
        DECLARED.append(kernel)
        return kernel

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.args)

    def values(self, real, **values) -> list:
        """The arguments in declared order, scalars made their declared type."""
        unknown = set(values) - set(self.names)
        missing = [n for n in self.names if n not in values]
        if unknown or missing:
            raise TypeError(f"{self.name}: missing {missing}, unknown {sorted(unknown)}")
        return [a.value(values[a.name], real) for a in self.args]

    def bind(self, kernel, real, **values):
        """kernel.set_args with the arguments named; `real` is np.float32 or np.float64."""
        kernel.set_args(*self.values(real, **values))
        return kernel


DECLARED: list[KernelInterface] = []


@dataclass(frozen=True)
class Layout:
    """Named slots of a flat array that host and kernel share, (name, width) in order.
    The kernel reads slot `name` at PREFIX_NAME, an offset passed to the build
    (defines()); the host fills the array by name (pack())."""

    prefix: str
    fields: tuple[tuple[str, int], ...]

    def offset(self, name: str) -> int:
        at = 0
        for field, width in self.fields:
            if field == name:
                return at
            at += width
        raise KeyError(f"{self.prefix}: no slot {name!r}")

    @property
    def size(self) -> int:
        return sum(width for _, width in self.fields)

    def defines(self) -> dict[str, int]:
        return {f"{self.prefix}_{name.upper()}": self.offset(name) for name, _ in self.fields}

    def pack(self, dtype, **values) -> np.ndarray:
        """The array with every slot filled from `values` (a number, or `width` numbers)."""
        names = [name for name, _ in self.fields]
        unknown, missing = set(values) - set(names), [n for n in names if n not in values]
        if unknown or missing:
            raise TypeError(f"{self.prefix}: missing {missing}, unknown {sorted(unknown)}")
        return np.concatenate([np.asarray(values[name], dtype=dtype).reshape(width)
                               for name, width in self.fields])

_ARG = re.compile(r"\s*(?P<global>__global\s+)?(?P<const>const\s+)?(?P<type>\w+)\s*"
                  r"(?P<pointer>\*)?\s*(?P<name>\w+)\s*")


def _parse(text: str) -> Arg:
    m = _ARG.fullmatch(text)
    if not m or bool(m["global"]) != bool(m["pointer"]):
        raise ValueError(f"cannot read the kernel argument {text.strip()!r}")
    if not m["pointer"] and m["type"] not in (*_SCALARS, "real"):
        raise ValueError(f"{text.strip()!r}: scalars must be real, int, uint or float")
    return Arg(m["name"], m["type"], bool(m["pointer"]), bool(m["const"]))


# -- kernels/sample.cl: sampling (sampling.py, bricks.py, sharp.py) ---------------------
SAMPLE_GRID = KernelInterface.declare("sample.cl", "sample_grid", """
    __global real *out, __global const real *P, const int ny, const int nz, const int i_start,
    const real ox, const real oy, const real oz, const real h, const real tie,
    const real shift_x, const real shift_y, const real shift_z""")

SAMPLE_POINTS = KernelInterface.declare("sample.cl", "sample_points", """
    __global real *out, __global const real *P,
    __global const real *px, __global const real *py, __global const real *pz""")

SAMPLE_BRICK = KernelInterface.declare("sample.cl", "sample_brick", """
    __global real *out, __global const real *P, const int i0, const int j0, const int k0,
    const int ni, const int nj, const int nk, const int sub, const int si, const int sj,
    const int sk, __global const uchar *near, __global const real *centre_value,
    const real ox, const real oy, const real oz, const real h, const real tie,
    const real shift_x, const real shift_y, const real shift_z, __global int *bad""")

EDGE_HERMITE = KernelInterface.declare("sample.cl", "edge_hermite", """
    __global real *t_out, __global real *gx_out, __global real *gy_out, __global real *gz_out,
    __global real *kink_out, __global const real *P,
    __global const real *x0, __global const real *y0, __global const real *z0,
    __global const real *dx, __global const real *dy, __global const real *dz,
    __global const real *fa, __global const real *fb, const real step, const int steps,
    __global int *evaluations""")

SHARP_TRIANGLES = KernelInterface.declare("sample.cl", "sharp_triangles", """
    __global int *cell, __global uchar *bent, __global const int *faces,
    __global const float *position, __global const float *normals, const int cj, const int ck,
    const float cos_flat, const int n""")

# -- kernels/simulate.cl: spheres against the scene (simulate.py) -----------------------
# The sphere rows each kernel reads or writes are named as the kernels name them, so
# the stepper keeps one device buffer per name (simulate._Packed).
ADVANCE_SPHERES = KernelInterface.declare("simulate.cl", "advance_spheres", """
    __global real *px, __global real *py, __global real *pz,
    __global real *vx, __global real *vy, __global real *vz,
    __global const real *radius, __global const real *P,
    __global const real *F, const real inv_l_far, const real near,
    const real gx, const real gy, const real gz, const real dt,
    const real restitution, const real resting_speed, const real friction,
    const real tolerance, const real inv_lipschitz, const real normal_eps,
    const int max_substeps, __global real *time_left""")

SCENE_CONTACTS = KernelInterface.declare("simulate.cl", "scene_contacts", """
    __global const real *px, __global const real *py, __global const real *pz,
    __global const real *radius, __global const real *P, __global const real *F,
    const real tolerance, const real normal_eps,
    __global real *nx, __global real *ny, __global real *nz""")

# -- kernels/render.cl: the sphere tracer (render.py; its S/I layouts are render.SETTINGS
# and render.INTEGERS) -----------------------------------------------------------------
RENDER = KernelInterface.declare("render.cl", "render", """
    __global uchar *rgb, __global float *depth, __global float *normals,
    __global uchar *status, __global const real *P, __global const real *S,
    __global const int *I, __global const real *lights,
    __global const real *F, __global const float *t_free""")

CONE_MARCH = KernelInterface.declare("render.cl", "cone_march", """
    __global float *t_free, __global const real *P, __global const real *F,
    __global const real *S, __global const int *I""")
