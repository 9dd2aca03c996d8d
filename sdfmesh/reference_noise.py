"""Float64 NumPy reference of kernels/nodes/noise.cl, hash bit for bit."""

import numpy as np

_U32 = np.uint32


def _hash3(ix, iy, iz, seed):
    with np.errstate(over="ignore"):
        h = ix.astype(np.int32).view(_U32) * _U32(0x8DA6B343)
        h ^= iy.astype(np.int32).view(_U32) * _U32(0xD8163841)
        h ^= iz.astype(np.int32).view(_U32) * _U32(0xCB1AB31F)
        h ^= _U32((int(seed) * 0x9E3779B9) & 0xFFFFFFFF)
        h ^= h >> _U32(16)
        h *= _U32(0x7FEB352D)
        h ^= h >> _U32(15)
        h *= _U32(0x846CA68B)
        h ^= h >> _U32(16)
    return h


def _lattice(ix, iy, iz, seed):
    return (_hash3(ix, iy, iz, seed) >> _U32(8)).astype(np.float64) * (2.0 / 16777215.0) - 1.0


def value_noise(p: np.ndarray, seed: int) -> np.ndarray:
    """Value noise at points p of shape (N, 3); values in [-1, 1]."""
    f = np.floor(p)
    i = f.astype(np.int64)
    t = p - f
    s = t * t * (3.0 - 2.0 * t)
    ix, iy, iz = i[:, 0], i[:, 1], i[:, 2]
    sx, sy, sz = s[:, 0], s[:, 1], s[:, 2]

    def lerp(a, b, w):
        return a + (b - a) * w

    def c(dx, dy, dz):
        return _lattice(ix + dx, iy + dy, iz + dz, seed)

    x00 = lerp(c(0, 0, 0), c(1, 0, 0), sx)
    x10 = lerp(c(0, 1, 0), c(1, 1, 0), sx)
    x01 = lerp(c(0, 0, 1), c(1, 0, 1), sx)
    x11 = lerp(c(0, 1, 1), c(1, 1, 1), sx)
    return lerp(lerp(x00, x10, sy), lerp(x01, x11, sy), sz)


def fbm(p: np.ndarray, octaves: int, gain: float, seed: int) -> np.ndarray:
    total_weight = 0.0
    acc = np.zeros(len(p))
    weight, freq = 1.0, 1.0
    for i in range(octaves):
        acc += weight * value_noise(p * freq, (seed + i) & 0xFFFFFFFF)
        total_weight += weight
        weight *= gain
        freq *= 2.0
    return acc / total_weight


def fbm_displacement(p, amplitude, frequency, octaves, gain, seed, warp):
    q = p * frequency
    if warp != 0:
        w = np.stack([fbm(q, octaves, gain, seed + k) for k in (101, 202, 303)], axis=1)
        q = q + warp * w
    return amplitude * fbm(q, octaves, gain, seed)


# The largest |grad value_noise|.  For a position in the cell the gradient is
# linear in the 8 corner values, so its norm (convex) peaks with every corner at
# +-1; an exhaustive search over those 256 patterns and an 81^3 grid of positions
# (the cell centre included) gives exactly 3.0 (one axis at full difference 2
# times smoothstep's 1.5 at the centre).  1% covers positions between the grid
# points.  tests/test_nodes.py repeats the search.  (Per axis 3, so 3 * sqrt(3)
# would also be a bound, 1.7x looser: it slows sphere tracing and pruning by as much.)
NOISE_GRADIENT_BOUND = 3.0 * 1.01


def fbm_lipschitz(octaves: int, gain: float) -> float:
    """Lipschitz bound of the normalised fBM at unit frequency."""
    weights = gain ** np.arange(octaves)
    return float(NOISE_GRADIENT_BOUND * np.sum(weights * 2.0 ** np.arange(octaves)) / np.sum(weights))
