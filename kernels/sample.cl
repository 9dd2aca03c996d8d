// Sampling kernels.  The generated scene_sdf() is pasted above this file.

// A dense grid of nx*ny*nz samples, z fastest (C order, indexing "ij").
// One work-item fills LANES consecutive z samples of one (i, j) row; the last
// block of a row stores only the lanes that exist.  Values closer to the surface
// than `tie` are set to +tie, so that no sample is exactly zero: a zero sample
// puts a marching-cubes vertex on a grid node and makes zero-area triangles.
__kernel void sample_grid(__global real *out, __global const real *P,
                          const int ny, const int nz, const int i_start,
                          const real ox, const real oy, const real oz,
                          const real h, const real tie) {
    int row = get_global_id(0);         // row within this slab: (i - i_start) * ny + j
    int kb = get_global_id(1) * LANES;  // first z index of this block
    int i = i_start + row / ny;
    int j = row % ny;
    vreal x = (vreal)(ox + h * i);
    vreal y = (vreal)(oy + h * j);
    vreal z = oz + h * convert_vreal(kb + LANE_INDEX);
    vreal d = scene_sdf(x, y, z, P);
    d = where(fabs(d) < tie, (vreal)tie, d);
    __global real *dst = out + (size_t)row * nz + kb;
    if (kb + LANES <= nz) {
        vstore_real(d, 0, dst);
    } else {
        real lanes[LANES];
        vstore_real(d, 0, lanes);
        for (int l = 0; l < nz - kb; l++) dst[l] = lanes[l];
    }
}

// Arbitrary points, as three arrays padded to a multiple of LANES.
__kernel void sample_points(__global real *out, __global const real *P,
                            __global const real *px, __global const real *py,
                            __global const real *pz) {
    size_t g = get_global_id(0);
    vreal x = vload_real(g, px), y = vload_real(g, py), z = vload_real(g, pz);
    vstore_real(scene_sdf(x, y, z, P), g, out);
}
