// Skipping children of a wide union, a box of them at a time (codegen.py, Emitter._loop).
//
// b points at a box: lo x, y, z, hi x, y, z.  Every child inside it is an exact
// distance (or the box is infinite), so at a point outside the box each child is
// at least as far as the box.  The children can change min(best, child) only at
// a lane where the box is no farther than max(best, 0): the 0 keeps a box that
// contains the point, whose children may be negative there.
inline int box_needed(vreal x, vreal y, vreal z, __global const real *b, vreal best) {
    vreal dx = fmax(fmax(b[0] - x, x - b[3]), 0);
    vreal dy = fmax(fmax(b[1] - y, y - b[4]), 0);
    vreal dz = fmax(fmax(b[2] - z, z - b[5]), 0);
    return any(vlength3(dx, dy, dz) <= fmax(best, 0));
}
