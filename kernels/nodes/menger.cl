// Menger sponge (Quilez's iterative form) for the cube [-1, 1]^3.
// A 1-Lipschitz bound with the exact sign; not an exact distance near the seams
// between sub-cells.  `level` is a parameter, not structure: changing it does
// not rebuild the program.
inline vreal sd_menger_unit(vreal x, vreal y, vreal z, int level) {
    vreal d = sd_box(x, y, z, 1, 1, 1, 0);
    real s = 1;
    for (int m = 0; m < level; m++) {
        vreal ax = vmod(x * s, 2) - 1;
        vreal ay = vmod(y * s, 2) - 1;
        vreal az = vmod(z * s, 2) - 1;
        s *= 3;
        // The outer fabs matters: without it the sponge has no holes.
        vreal rx = fabs(1 - 3 * fabs(ax));
        vreal ry = fabs(1 - 3 * fabs(ay));
        vreal rz = fabs(1 - 3 * fabs(az));
        vreal da = fmax(rx, ry);
        vreal db = fmax(ry, rz);
        vreal dc = fmax(rz, rx);
        vreal c = (fmin(da, fmin(db, dc)) - 1) / s;
        d = fmax(d, c);
    }
    return d;
}
