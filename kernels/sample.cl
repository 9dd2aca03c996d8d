// Sampling kernels.  The generated scene_sdf() is pasted above this file.

// A deterministic jitter in [-1, 1] per grid sample, from its global index.
// Symmetric fractals give cubes whose faces are exact saddle ties (a*c == b*d),
// and marching cubes breaks exact ties differently depending on where the cube
// sits in the array; a jitter far below the tie value breaks them the same way
// everywhere, so bricks and the dense grid triangulate every cube alike.
inline vreal sample_jitter(int i, int j, int16 k) {
    uint16 h = (uint16)((uint)i * 0x8da6b343u ^ (uint)j * 0xd8163841u) ^ as_uint16(k) * 0xcb1ab31fu;
    h ^= h >> 16;
    h *= 0x7feb352du;
    h ^= h >> 15;
    return convert_vreal(h >> 8) * (real)(2.0 / 16777215.0) - 1;
}

// One sample per lane at grid index (i, j, k): the SDF with the tie rule and the jitter.
inline vreal grid_sample(vreal x, vreal y, vreal z, int i, int j, int16 k,
                         __global const real *P, real tie,
                         real shift_x, real shift_y, real shift_z) {
    vreal d = scene_sdf(x, y, z, P);
    vmask tied = fabs(d) < tie;
    if (any(tied)) {
        vreal shifted = scene_sdf(x + shift_x, y + shift_y, z + shift_z, P);
        d = where(tied, where(shifted < 0, (vreal)(-tie), (vreal)tie), d);
    }
    return d + (real)0.01 * tie * sample_jitter(i, j, k);  // never flips a sign: |d| >= tie
}

// Store the first `count` lanes: one vector store when all 16 exist.
inline void store_lanes(__global real *dst, vreal d, int count) {
    if (count >= LANES) {
        vstore_real(d, 0, dst);
    } else {
        real lanes[LANES];
        vstore_real(d, 0, lanes);
        for (int l = 0; l < count; l++) dst[l] = lanes[l];
    }
}

// A dense grid of nx*ny*nz samples, z fastest (C order, indexing "ij").
// One work-item fills LANES consecutive z samples of one (i, j) row; the last
// block of a row stores only the lanes that exist.
//
// The tie rule: a sample closer to the surface than `tie` would put a
// marching-cubes vertex on a grid node (zero-area triangles, accidental
// pinches), and some distance bounds are exactly zero at interior points on
// cell planes (the Menger sponge's), where "zero means outside" would punch
// holes.  So a tied sample takes the sign of the SDF a hundredth of a voxel
// away in a fixed generic direction (shift_*), and the value +-tie: the sign an
// infinitesimally shifted grid would have seen there.
__kernel void sample_grid(__global real *out, __global const real *P,
                          const int ny, const int nz, const int i_start,
                          const real ox, const real oy, const real oz,
                          const real h, const real tie,
                          const real shift_x, const real shift_y, const real shift_z) {
    int row = get_global_id(0);         // row within this slab: (i - i_start) * ny + j
    int kb = get_global_id(1) * LANES;  // first z index of this block
    int i = i_start + row / ny;
    int j = row % ny;
    vreal x = (vreal)(ox + h * i);
    vreal y = (vreal)(oy + h * j);
    vreal z = oz + h * convert_vreal(kb + LANE_INDEX);
    vreal d = grid_sample(x, y, z, i, j, kb + LANE_INDEX, P, tie, shift_x, shift_y, shift_z);
    store_lanes(out + (size_t)row * nz + kb, d, nz - kb);
}

// Arbitrary points, as three arrays padded to a multiple of LANES.
__kernel void sample_points(__global real *out, __global const real *P,
                            __global const real *px, __global const real *py,
                            __global const real *pz) {
    size_t g = get_global_id(0);
    vreal x = vload_real(g, px), y = vload_real(g, py), z = vload_real(g, pz);
    vstore_real(scene_sdf(x, y, z, P), g, out);
}

// One brick of a grid, pruned: the brick is cut into sub-bricks of `sub` cells
// (a multiple of LANES, so a work-item's 16 samples lie in one sub-brick along
// k); a sub-brick with near[s] == 0 cannot hold surface (|f(centre)| exceeds L
// times its half-diagonal), so its samples are not evaluated but take the SDF
// at its centre, which has their sign.  Samples shared with a sub-brick that
// may hold surface are evaluated, so every crossed grid edge sees the true
// values: the mesh is the unpruned grid's, triangle for triangle.
// Non-finite values are reported through bad (the lowest flat index).
__kernel void sample_brick(__global real *out, __global const real *P,
                           const int i0, const int j0, const int k0,
                           const int ni, const int nj, const int nk, const int sub,
                           const int si, const int sj, const int sk,
                           __global const uchar *near, __global const real *centre_value,
                           const real ox, const real oy, const real oz,
                           const real h, const real tie,
                           const real shift_x, const real shift_y, const real shift_z,
                           __global int *bad) {
    int row = get_global_id(0);         // li * nj + lj
    int kb = get_global_id(1) * LANES;  // first local k of this block
    if (row >= ni * nj) return;         // the launch is rounded up to whole work-groups
    int li = row / nj, lj = row % nj;
    int kend = min(kb + LANES, nk);
    // The sub-bricks that hold any of these samples (a sample on a sub-brick face
    // belongs to both sides).
    int ia = clamp((li - 1) / sub, 0, si - 1), ib = clamp(li / sub, 0, si - 1);
    int ja = clamp((lj - 1) / sub, 0, sj - 1), jb = clamp(lj / sub, 0, sj - 1);
    int ka = clamp((kb - 1) / sub, 0, sk - 1), kc = clamp((kend - 1) / sub, 0, sk - 1);
    if (li == 0) ia = 0;
    if (lj == 0) ja = 0;
    if (kb == 0) ka = 0;
    int needed = 0;
    for (int a = ia; a <= ib; a++)
        for (int b = ja; b <= jb; b++)
            for (int c = ka; c <= kc; c++)
                needed |= near[(a * sj + b) * sk + c];
    vreal d;
    if (needed) {
        int i = i0 + li, j = j0 + lj;
        vreal x = (vreal)(ox + h * i);
        vreal y = (vreal)(oy + h * j);
        int16 k = k0 + kb + LANE_INDEX;
        vreal z = oz + h * convert_vreal(k);
        d = grid_sample(x, y, z, i, j, k, P, tie, shift_x, shift_y, shift_z);
        if (any(isnan(d)) || any(isinf(d))) atomic_min(bad, row * nk + kb);
    } else {
        d = (vreal)(centre_value[(ib * sj + jb) * sk + clamp(kb / sub, 0, sk - 1)]);
    }
    store_lanes(out + (size_t)row * nk + kb, d, nk - kb);
}

// Hermite data for sharp features (sdfmesh/sharp.py): on every crossed grid edge
// the exact crossing f = 0 and the unit gradient there.  Sixteen edges per
// work-item, as arrays padded to a multiple of LANES: the edge's first node
// (x0, y0, z0), its step (dx, dy, dz: h along the edge's axis) and the two
// samples at its ends (fa, fb: opposite signs, the bracket).  The crossing is
// found by the Illinois variant of regula falsi inside the bracket, so it stays
// on the edge whatever the function does; t is kept off the nodes by a
// thousandth of the edge, as marching cubes' tie rule keeps vertices off them.
// The gradient: Quilez's four-point tetrahedral difference, `step` apart.
// `steps`: regula falsi iterations (more where the root may sit on a kink).
__kernel void edge_hermite(__global real *t_out, __global real *gx_out, __global real *gy_out,
                           __global real *gz_out, __global real *kink_out, __global const real *P,
                           __global const real *x0, __global const real *y0,
                           __global const real *z0, __global const real *dx,
                           __global const real *dy, __global const real *dz,
                           __global const real *fa, __global const real *fb, const real step,
                           const int steps, __global int *evaluations) {
    size_t g = get_global_id(0);
    vreal x = vload_real(g, x0), y = vload_real(g, y0), z = vload_real(g, z0);
    vreal ex = vload_real(g, dx), ey = vload_real(g, dy), ez = vload_real(g, dz);
    vreal a = 0, b = 1, va = vload_real(g, fa), vb = vload_real(g, fb);
    vreal last = 0;  // which end moved last: +1 a, -1 b (Illinois halves the other's value)
    // A lane that has found f = 0 (to a thousandth of the gradient step) keeps that t,
    // so that no lane's answer depends on its neighbours: two bricks computing the same
    // edge in different lanes get the same bits.
    vreal root = 0;
    vmask done = (vmask)(0);
    int used = steps;
    for (int it = 0; it < steps; it++) {
        vreal t = clamp((a * vb - b * va) / (vb - va), a, b);
        vreal v = scene_sdf(x + t * ex, y + t * ey, z + t * ez, P);
        root = where(done, root, t);
        done = done | (fabs(v) <= (real)1e-3 * step);
        vmask move_a = (v < 0) == (va < 0);
        vb = where(move_a && last > 0, vb * (real)0.5, vb);
        va = where(!move_a && last < 0, va * (real)0.5, va);
        a = where(move_a, t, a);
        va = where(move_a, v, va);
        b = where(move_a, b, t);
        vb = where(move_a, vb, v);
        last = where(move_a, (vreal)1, (vreal)-1);
        if (all(done)) {  // linear along the edge (flat faces): one step
            used = it + 1;
            break;
        }
    }
    vreal t = where(done, root, (a * vb - b * va) / (vb - va));
    t = clamp(t, (real)0.001, (real)0.999);
    vreal px = x + t * ex, py = y + t * ey, pz = z + t * ez;
    vreal f0 = scene_sdf(px + step, py - step, pz - step, P);
    vreal f1 = scene_sdf(px - step, py - step, pz + step, P);
    vreal f2 = scene_sdf(px - step, py + step, pz - step, P);
    vreal f3 = scene_sdf(px + step, py + step, pz + step, P);
    vreal gx = f0 - f1 - f2 + f3, gy = -f0 - f1 + f2 + f3, gz = -f0 + f1 - f2 + f3;
    vreal norm = sqrt(gx * gx + gy * gy + gz * gz);
    norm = where(norm > 0, norm, (vreal)1);
    vstore_real(t, g, t_out);
    vstore_real(gx / norm, g, gx_out);
    vstore_real(gy / norm, g, gy_out);
    vstore_real(gz / norm, g, gz_out);
    // The four samples of a regular tetrahedron about a point sum to four times its value
    // where f is linear there (zero, on the surface); a kink inside the stencil (an edge of
    // the solid within `step`) leaves a sum of the order of the samples: that gradient
    // mixes two faces' and is no face's normal.
    atomic_add(evaluations, (used + 4) * LANES);
    vreal spread = fabs(f0) + fabs(f1) + fabs(f2) + fabs(f3);
    vstore_real(fabs(f0 + f1 + f2 + f3) / where(spread > 0, spread, (vreal)1), g, kink_out);
}

// For sharp features (sdfmesh/sharp.py), one work-item per triangle of a brick: the
// flat id of the cell it lies in (the floor of its centroid: no triangle has all three
// corners on one face of its cell) and whether its corners' gradients disagree by more
// than cos_flat (only such triangles can be near a feature), so that the host looks
// at a few per cent of the triangles instead of all of them.
__kernel void sharp_triangles(__global int *cell, __global uchar *bent,
                              __global const int *faces, __global const float *position,
                              __global const float *normals, const int cj, const int ck,
                              const float cos_flat, const int n) {
    int t = get_global_id(0);
    if (t >= n) return;
    int a = faces[3 * t], b = faces[3 * t + 1], c = faces[3 * t + 2];
    float3 centre = (vload3(a, position) + vload3(b, position) + vload3(c, position)) / 3.0f;
    int3 q = convert_int3(floor(centre));
    cell[t] = (q.x * cj + q.y) * ck + q.z;
    float3 na = vload3(a, normals), nb = vload3(b, normals), nc = vload3(c, normals);
    bent[t] = fmin(dot(na, nb), fmin(dot(nb, nc), dot(nc, na))) < cos_flat;
}
