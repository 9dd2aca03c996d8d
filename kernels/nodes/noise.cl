// 3D value noise and fBM.  The NumPy reference (sdfmesh/reference_noise.py)
// repeats this integer hash bit for bit.  Written with nodes/inline_math.cl's
// stand-ins for floor, mix and the conversions, which PoCL would call out of line
// (a displaced scene spends most of its time here).

// The hash's last rounds, after the corner's coordinates have been mixed in.
inline uint16 hash_finish(uint16 h, uint seed) {
    h ^= (uint16)(seed * 0x9e3779b9u);
    h ^= h >> 16;
    h *= 0x7feb352du;
    h ^= h >> 15;
    h *= 0x846ca68bu;
    h ^= h >> 16;
    return h;
}

inline uint16 hash3(int16 ix, int16 iy, int16 iz, uint seed) {
    return hash_finish(as_uint16(ix) * 0x8da6b343u ^ as_uint16(iy) * 0xd8163841u
                       ^ as_uint16(iz) * 0xcb1ab31fu, seed);
}

// Lattice value in [-1, 1] from a corner's hash.
inline vreal lattice_of(uint16 h) {
    return VCONVERT(h >> 8, vreal) * (real)(2.0 / 16777215.0) - 1;
}

// Lattice value in [-1, 1].
inline vreal lattice_value(int16 ix, int16 iy, int16 iz, uint seed) {
    return lattice_of(hash3(ix, iy, iz, seed));
}

// What the noise at a point needs apart from the seed: the smoothstep weights and
// the 8 corners' coordinate hashes.  These are shared by every seed at the point
// (the domain warp's three fBMs), and by the corners: in 32-bit wrap-around
// arithmetic (i + 1) K = i K + K, so a corner's hash is the xor of one of two
// products per axis (the same bits as hash3 of the corner).
typedef struct { vreal sx, sy, sz; uint16 h000, h100, h010, h110, h001, h101, h011, h111; } noise_cell;

inline noise_cell noise_cell_at(vreal x, vreal y, vreal z) {
    int16 ix, iy, iz;
    vreal fx = vfloor_whole(x, &ix), fy = vfloor_whole(y, &iy), fz = vfloor_whole(z, &iz);
    vreal tx = x - fx, ty = y - fy, tz = z - fz;
    noise_cell c;
    c.sx = tx * tx * (3 - 2 * tx);
    c.sy = ty * ty * (3 - 2 * ty);
    c.sz = tz * tz * (3 - 2 * tz);
    uint16 ax = as_uint16(ix) * 0x8da6b343u, bx = ax + 0x8da6b343u;
    uint16 ay = as_uint16(iy) * 0xd8163841u, by = ay + 0xd8163841u;
    uint16 az = as_uint16(iz) * 0xcb1ab31fu, bz = az + 0xcb1ab31fu;
    uint16 a_a = ax ^ ay, b_a = bx ^ ay, a_b = ax ^ by, b_b = bx ^ by;
    c.h000 = a_a ^ az;
    c.h100 = b_a ^ az;
    c.h010 = a_b ^ az;
    c.h110 = b_b ^ az;
    c.h001 = a_a ^ bz;
    c.h101 = b_a ^ bz;
    c.h011 = a_b ^ bz;
    c.h111 = b_b ^ bz;
    return c;
}

// Trilinear interpolation with smoothstep weights.  Per axis the derivative is
// at most 1.5 (smoothstep) * 2 (value range), so |grad| <= 3 * sqrt(3).
inline vreal noise_in_cell(const noise_cell *c, uint seed) {
    vreal c000 = lattice_of(hash_finish(c->h000, seed));
    vreal c100 = lattice_of(hash_finish(c->h100, seed));
    vreal c010 = lattice_of(hash_finish(c->h010, seed));
    vreal c110 = lattice_of(hash_finish(c->h110, seed));
    vreal c001 = lattice_of(hash_finish(c->h001, seed));
    vreal c101 = lattice_of(hash_finish(c->h101, seed));
    vreal c011 = lattice_of(hash_finish(c->h011, seed));
    vreal c111 = lattice_of(hash_finish(c->h111, seed));
    vreal x00 = vmix(c000, c100, c->sx), x10 = vmix(c010, c110, c->sx);
    vreal x01 = vmix(c001, c101, c->sx), x11 = vmix(c011, c111, c->sx);
    vreal y0 = vmix(x00, x10, c->sy), y1 = vmix(x01, x11, c->sy);
    return vmix(y0, y1, c->sz);
}

inline vreal value_noise(vreal x, vreal y, vreal z, uint seed) {
    noise_cell c = noise_cell_at(x, y, z);
    return noise_in_cell(&c, seed);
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

// Three fBMs at one point with seeds seed + s1, + s2, + s3: the same values as three
// fbm() calls, sharing each octave's cell (noise_cell_at).
inline void fbm3(vreal x, vreal y, vreal z, int octaves, real gain, uint seed, uint s1, uint s2,
                 uint s3, vreal *a, vreal *b, vreal *c) {
    vreal sa = 0, sb = 0, sc = 0;
    real weight = 1, total = 0, freq = 1;
    for (int i = 0; i < octaves; i++) {
        noise_cell cell = noise_cell_at(x * freq, y * freq, z * freq);
        sa += weight * noise_in_cell(&cell, seed + s1 + (uint)i);
        sb += weight * noise_in_cell(&cell, seed + s2 + (uint)i);
        sc += weight * noise_in_cell(&cell, seed + s3 + (uint)i);
        total += weight;
        weight *= gain;
        freq *= 2;
    }
    *a = sa / total;
    *b = sb / total;
    *c = sc / total;
}

// Displacement amplitude * fbm(frequency * q), where q = p, or with domain warp
// q = p + (warp / frequency) * (three decorrelated fBMs of frequency * p).
inline vreal fbm_displacement(vreal x, vreal y, vreal z, real amplitude, real frequency,
                              int octaves, real gain, uint seed, real warp) {
    vreal qx = x * frequency, qy = y * frequency, qz = z * frequency;
    if (warp != 0) {
        vreal wx, wy, wz;
        fbm3(qx, qy, qz, octaves, gain, seed, 101u, 202u, 303u, &wx, &wy, &wz);
        qx += warp * wx;
        qy += warp * wy;
        qz += warp * wz;
    }
    return amplitude * fbm(qx, qy, qz, octaves, gain, seed);
}
