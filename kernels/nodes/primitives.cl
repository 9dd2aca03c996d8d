// Primitives.  All are exact distances (Quilez's sense), Lipschitz 1.

inline vreal sd_sphere(vreal x, vreal y, vreal z, real radius) {
    return vlength3(x, y, z) - radius;
}

// Box with half-extents (bx, by, bz), edges rounded by `rounding`.
inline vreal sd_box(vreal x, vreal y, vreal z, real bx, real by, real bz, real rounding) {
    vreal qx = fabs(x) - bx + rounding;
    vreal qy = fabs(y) - by + rounding;
    vreal qz = fabs(z) - bz + rounding;
    vreal outside = vlength3(fmax(qx, 0), fmax(qy, 0), fmax(qz, 0));
    vreal inside = fmin(fmax(qx, fmax(qy, qz)), 0);
    return outside + inside - rounding;
}

// Torus in the xz plane (axis y).
inline vreal sd_torus(vreal x, vreal y, vreal z, real major, real minor) {
    vreal qx = vlength2(x, z) - major;
    return vlength2(qx, y) - minor;
}

// Capped cylinder along y, total height 2 * half_height.
inline vreal sd_cylinder(vreal x, vreal y, vreal z, real radius, real half_height) {
    vreal dx = vlength2(x, z) - radius;
    vreal dy = fabs(y) - half_height;
    return fmin(fmax(dx, dy), 0) + vlength2(fmax(dx, 0), fmax(dy, 0));
}

// Half-space below the plane n.p = offset; (nx, ny, nz) is a unit normal.
inline vreal sd_plane(vreal x, vreal y, vreal z, real nx, real ny, real nz, real offset) {
    return x * nx + y * ny + z * nz - offset;
}
