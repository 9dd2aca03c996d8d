// 3D value noise and fBM.  The NumPy reference (sdfmesh/reference_noise.py)
// repeats this integer hash bit for bit.

inline uint16 hash3(int16 ix, int16 iy, int16 iz, uint seed) {
    uint16 h = as_uint16(ix) * 0x8da6b343u;
    h ^= as_uint16(iy) * 0xd8163841u;
    h ^= as_uint16(iz) * 0xcb1ab31fu;
    h ^= (uint16)(seed * 0x9e3779b9u);
    h ^= h >> 16;
    h *= 0x7feb352du;
    h ^= h >> 15;
    h *= 0x846ca68bu;
    h ^= h >> 16;
    return h;
}

// Lattice value in [-1, 1].
inline vreal lattice_value(int16 ix, int16 iy, int16 iz, uint seed) {
    return convert_vreal(hash3(ix, iy, iz, seed) >> 8) * (real)(2.0 / 16777215.0) - 1;
}

// Trilinear interpolation with smoothstep weights.  Per axis the derivative is
// at most 1.5 (smoothstep) * 2 (value range), so |grad| <= 3 * sqrt(3).
inline vreal value_noise(vreal x, vreal y, vreal z, uint seed) {
    vreal fx = floor(x), fy = floor(y), fz = floor(z);
    int16 ix = convert_int16(fx), iy = convert_int16(fy), iz = convert_int16(fz);
    vreal tx = x - fx, ty = y - fy, tz = z - fz;
    vreal sx = tx * tx * (3 - 2 * tx);
    vreal sy = ty * ty * (3 - 2 * ty);
    vreal sz = tz * tz * (3 - 2 * tz);
    vreal c000 = lattice_value(ix, iy, iz, seed);
    vreal c100 = lattice_value(ix + 1, iy, iz, seed);
    vreal c010 = lattice_value(ix, iy + 1, iz, seed);
    vreal c110 = lattice_value(ix + 1, iy + 1, iz, seed);
    vreal c001 = lattice_value(ix, iy, iz + 1, seed);
    vreal c101 = lattice_value(ix + 1, iy, iz + 1, seed);
    vreal c011 = lattice_value(ix, iy + 1, iz + 1, seed);
    vreal c111 = lattice_value(ix + 1, iy + 1, iz + 1, seed);
    vreal x00 = mix(c000, c100, sx), x10 = mix(c010, c110, sx);
    vreal x01 = mix(c001, c101, sx), x11 = mix(c011, c111, sx);
    vreal y0 = mix(x00, x10, sy), y1 = mix(x01, x11, sy);
    return mix(y0, y1, sz);
}

// fBM normalised so that its range is [-1, 1]: octave i has frequency 2^i and
// weight gain^i, gain = 2^-H.
inline vreal fbm(vreal x, vreal y, vreal z, int octaves, real gain, uint seed) {
    vreal sum = 0;
    real weight = 1, total = 0, freq = 1;
    for (int i = 0; i < octaves; i++) {
        sum += weight * value_noise(x * freq, y * freq, z * freq, seed + (uint)i);
        total += weight;
        weight *= gain;
        freq *= 2;
    }
    return sum / total;
}

// Displacement amplitude * fbm(frequency * q), where q = p, or with domain warp
// q = p + (warp / frequency) * (three decorrelated fBMs of frequency * p).
inline vreal fbm_displacement(vreal x, vreal y, vreal z, real amplitude, real frequency,
                              int octaves, real gain, uint seed, real warp) {
    vreal qx = x * frequency, qy = y * frequency, qz = z * frequency;
    if (warp != 0) {
        vreal wx = fbm(qx, qy, qz, octaves, gain, seed + 101u);
        vreal wy = fbm(qx, qy, qz, octaves, gain, seed + 202u);
        vreal wz = fbm(qx, qy, qz, octaves, gain, seed + 303u);
        qx += warp * wx;
        qy += warp * wy;
        qz += warp * wz;
    }
    return amplitude * fbm(qx, qy, qz, octaves, gain, seed);
}
