"""A scene compiled for one device and precision: its source, program, parameters and kernels.

Generate, assemble, build, upload the params buffer, fetch kernels: the steps every
user of a scene's SDF on the device takes (sampling.Evaluator, simulate.Simulator;
render.Renderer can take them too), written once.

    compiled = CompiledScene(root, [read_kernel("sample.cl")], precision="double")
    SAMPLE_POINTS.bind(compiled.kernel("sample_points"), compiled.real, P=compiled.params, ...)
    compiled.bind(SAMPLE_POINTS, out=..., px=..., py=..., pz=...)   # the same, P filled in

The program holds the scene's structure only; its numbers are the params buffer, so a
changed radius rebuilds nothing (runtime.Runtime.build caches by source and options).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from . import checks
from .codegen import GeneratedSdf, generate
from .interface import KernelInterface
from .nodes import Node
from .runtime import Runtime, default_runtime

PRECISIONS = ("float", "double")


class CompiledScene:
    """`root`'s scene_sdf() with `extra_sources` pasted after it (the kernels that call it),
    built for `precision` ("float" or "double") on `runtime` (the default device).

    generated: codegen.generate(root) when the caller has it already (skips a second
    codegen); defines: more -D constants for this program (interface.build_defines()
    are always there)."""

    def __init__(self, root: Node, extra_sources: Sequence[str] = (), precision: str = "float",
                 runtime: Runtime | None = None, generated: GeneratedSdf | None = None,
                 defines: dict[str, object] | None = None):
        if precision not in PRECISIONS:
            raise checks.usage("precision", f"must be one of {', '.join(PRECISIONS)}, "
                                            f"got {checks.show(precision)}")
        self.root = root
        self.precision = precision
        self.double = precision == "double"
        self.real = np.float64 if self.double else np.float32  # the kernels' `real`
        self.runtime = runtime or default_runtime()
        self.generated = generated or generate(root)
        self.source = "\n".join([self.generated.source, *extra_sources])
        self.program = self.runtime.build(self.source, double=self.double, defines=defines)
        self.params = self.input(self.generated.params.astype(self.real))
        self.lipschitz = float(root.lipschitz())
        self._kernels: dict[str, object] = {}

    def kernel(self, name: str):
        """The program's kernel `name`, fetched once: pyopencl makes a new kernel object
        (and its arguments anew) on every attribute access."""
        if name not in self._kernels:
            self._kernels[name] = self.runtime.cl.Kernel(self.program, name)
        return self._kernels[name]

    def bind(self, interface: KernelInterface, **values):
        """interface's kernel with its arguments set by name; P is the params buffer
        unless given."""
        if "P" in interface.names:
            values.setdefault("P", self.params)
        return interface.bind(self.kernel(interface.name), self.real, **values)

    def input(self, array: np.ndarray):
        """A read-only device copy of `array`."""
        cl = self.runtime.cl
        return cl.Buffer(self.runtime.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                         hostbuf=np.ascontiguousarray(array))

    def buffer(self, nbytes: int, flags=None):
        """A device buffer of `nbytes` (read-write unless `flags` says otherwise)."""
        cl = self.runtime.cl
        return cl.Buffer(self.runtime.context, cl.mem_flags.READ_WRITE if flags is None else flags,
                         int(nbytes))
