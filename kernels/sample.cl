// Sampling kernels.  The generated scene_sdf() is pasted above this file.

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
    vreal d = scene_sdf(x, y, z, P);
    vmask tied = fabs(d) < tie;
    if (any(tied)) {
        vreal shifted = scene_sdf(x + shift_x, y + shift_y, z + shift_z, P);
        d = where(tied, where(shifted < 0, (vreal)(-tie), (vreal)tie), d);
    }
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
