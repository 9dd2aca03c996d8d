"""kernels/nodes/inline_math.cl, the tracer's and the Mandelbulb's inline stand-ins for
OpenCL builtins (PoCL calls builtins out of line), against NumPy: the same square roots,
any() on every lane, and logarithms and powers within a few float32 ulps."""

import numpy as np
import pytest

from sdfmesh.kernels import read_kernel

pytestmark = pytest.mark.device

CHECK = """
__kernel void check(__global const float *x, __global const float *y, __global float *out,
                    __global int *lanes) {
    size_t i = get_global_id(0);
    vreal v = vload16(i, x), w = vload16(i, y);
    vstore16(vsqrt(v), 4 * i, out);
    vstore16(vlog(v), 4 * i + 1, out);
    vstore16(vpow(w, 1 / 2.4f), 4 * i + 2, out);
    vstore16(vpow(w, 32.0f), 4 * i + 3, out);
    lanes[i] = vany(v > 1) | (vany(v > 1e30f) << 1);
}
"""


@pytest.fixture(scope="module")
def check(runtime):
    source = "\n".join([read_kernel("prelude.cl"), read_kernel("nodes/inline_math.cl"), CHECK])
    cl = runtime.cl
    kernel = cl.Kernel(runtime.build(source), "check")

    def run(x, y):
        n = len(x) // 16
        bufs = [cl.Buffer(runtime.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                          hostbuf=np.ascontiguousarray(a, np.float32)) for a in (x, y)]
        out = np.empty((n, 4, 16), np.float32)
        lanes = np.empty(n, np.int32)
        out_buf = cl.Buffer(runtime.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
        lanes_buf = cl.Buffer(runtime.context, cl.mem_flags.WRITE_ONLY, lanes.nbytes)
        kernel(runtime.queue, (n,), None, *bufs, out_buf, lanes_buf)
        cl.enqueue_copy(runtime.queue, out, out_buf)
        cl.enqueue_copy(runtime.queue, lanes, lanes_buf)
        runtime.queue.finish()
        return out, lanes
    return run


def test_square_roots_logs_and_powers_match_numpy(check):
    rng = np.random.default_rng(16)
    x = np.float32(10.0) ** rng.uniform(-37, 37, 16 * 4096).astype(np.float32)
    x[:64] = [1.0, 2.0, 0.5, 4.0] * 16
    y = rng.uniform(0, 1, len(x)).astype(np.float32)
    y[:32] = [0.0, 1.0, 0.0031308, 1e-39] * 8
    out, _ = check(x, y)
    sqrt, log, srgb, highlight = (out[:, k].ravel() for k in range(4))
    assert np.array_equal(sqrt, np.sqrt(x))  # the IEEE square root, as sqrt()
    want = np.log(x.astype(float))
    assert np.all(np.abs(log - want) <= 3e-7 * np.maximum(np.abs(want), 1)), "log off by > 2 ulp"
    # A power's error is mostly the log's times power * ln y: within 1e-5 of a highlight's
    # (8 bits resolve 4e-3), within 1e-6 for sRGB.  Below 2^-126 a power is 0 or 2^-126.
    for got, power, rel in ((srgb, 1 / 2.4, 1e-6), (highlight, 32.0, 1e-5)):
        want = y.astype(float) ** power
        want[y < 1.2e-38] = 0
        assert np.all(np.abs(got - want) <= rel * want + 2e-38), power


def test_any_sees_every_lane(check):
    x = np.zeros((18, 16), np.float32)
    for lane in range(16):
        x[lane, lane] = 2.0   # one lane set, each in turn
    x[16, :] = 3e30           # all set, beyond 1e30 too
    _, lanes = check(x.ravel(), np.zeros(x.size))
    assert list(lanes) == [1] * 16 + [3, 0]
