// The marching-cubes certificate: is one brick's mesh a closed, oriented
// 2-manifold?  Linear time, no sort, using only the structure marching cubes
// gives: every vertex lies on one grid edge (its key), every triangle lies in
// one cell, and every mesh edge lies on one face of that cell or inside it.
//
//   certify_triangles  the cell of every triangle; every half-edge a -> b is
//                      written into a's slot for b's grid edge (32 slots: the
//                      edges that share a cell with a's); face segments noted
//   certify_edges      every half-edge reads its own slot back (a second writer
//                      means a duplicated directed edge) and finds its twin in
//                      b's slot for a; the twin must lie across the same face
//                      (or in the same cell, for an edge inside the cell); an
//                      edge on the brick's outer face with no twin is a seam
//                      half-edge, matched with the neighbouring brick's later
//   certify_corners    the fan around a vertex cannot close inside one cell
//   certify_vertices   one segment at each vertex on each of the four faces
//                      around its grid edge (so exactly one fan crosses faces)
//   label_hook, label_compress   connected parts of the brick (union-find)
//   mesh_geometry      signed volume, area and zero-area triangles
//
// A key packs the edge's first grid node (local to the brick) and its axis:
// i | j << 10 | k << 20 | axis << 30.  SLOT_OF (generated, see certify.py)
// maps (axis of a, offset of b's node from a's, axis of b) to a slot or -1.

#define KEY_NODE(key, d) ((int)(((key) >> (10 * (d))) & 1023u))
#define KEY_AXIS(key) ((int)((key) >> 30))
#define NO_TWIN (-1)

// Error counters (certify.py reads them by these indices).
#define E_NOT_IN_CELL 0    // a triangle whose vertices are not on one cell's edges
#define E_DEGENERATE 1     // a triangle using one vertex twice
#define E_DUPLICATE 2      // a directed edge twice (misoriented neighbours)
#define E_NONMANIFOLD 3    // a directed edge twice and its reverse too
#define E_BOUNDARY 4       // a half-edge with no twin: a hole
#define E_WRONG_SIDE 5     // a twin in a cell that does not share the edge's face
#define E_FACE_SLOT 6      // not one segment on a face around a vertex's edge
#define E_CELL_CYCLE 7     // a fan closed inside one cell (a second fan: a pinch)
#define E_SEAM_OVERFLOW 8  // more seam half-edges than room was made for
#define E_KEYS 9           // two vertices on one grid edge
#define N_ERRORS 10

// The node coordinate d of a key; d may be a run-time value (a shift, no branch).
// Everything below is written without loops over axes: PoCL turns straight-line
// code of this kind into code twice as fast as the same with int3 lanes picked
// at run time.
inline int below(uint k, int d) { return KEY_NODE(k, d) - (KEY_AXIS(k) != d); }

inline int slot_of(uint a, uint b) {
    int dx = KEY_NODE(b, 0) - KEY_NODE(a, 0), dy = KEY_NODE(b, 1) - KEY_NODE(a, 1);
    int dz = KEY_NODE(b, 2) - KEY_NODE(a, 2);
    if (abs(dx) > 1 || abs(dy) > 1 || abs(dz) > 1) return -1;
    int code = ((dx + 1) * 3 + (dy + 1)) * 3 + (dz + 1);
    return SLOT_OF[KEY_AXIS(a) * 81 + code * 3 + KEY_AXIS(b)];
}

// A cell packs like a key's node: i | j << 10 | k << 20.
#define CELL(i, j, k) ((i) | ((j) << 10) | ((k) << 20))
#define CELL_AT(c, d) KEY_NODE((uint)(c), d)

inline int in_brick(int i, int j, int k, int ci, int cj, int ck) {
    return (i >= 0) & (j >= 0) & (k >= 0) & (i < ci) & (j < cj) & (k < ck);
}

// The face (0..3) around a's grid edge that holds the mesh edge a-b in cell c, or -1
// when the edge runs inside the cell.  Faces 0, 1 are perpendicular to axis Q = A + 1
// (on the low and high side along R), faces 2, 3 perpendicular to R = A + 2.
inline int face_around(uint a, uint b, int c) {
    int A = KEY_AXIS(a), B = KEY_AXIS(b);
    int Q = A == 2 ? 0 : A + 1, R = A == 0 ? 2 : A - 1;
    int in_q = (B != Q) & (KEY_NODE(b, Q) == KEY_NODE(a, Q));
    int in_r = (B != R) & (KEY_NODE(b, R) == KEY_NODE(a, R));
    return in_q ? CELL_AT(c, R) - KEY_NODE(a, R) + 1
                : (in_r ? 3 + CELL_AT(c, Q) - KEY_NODE(a, Q) : -1);
}

// The cell on the other side of face f around a's edge, seen from cell c.
inline int across_face(uint a, int f, int c) {
    int A = KEY_AXIS(a);
    int axis = f < 2 ? (A == 2 ? 0 : A + 1) : (A == 0 ? 2 : A - 1);
    int n = KEY_NODE(a, axis);
    int moved = CELL_AT(c, axis) == n ? n - 1 : n;  // -1 becomes 1023: outside any brick
    return (c & ~(1023 << (10 * axis))) | ((moved & 1023) << (10 * axis));
}

inline int cell_in_brick(int c, int ci, int cj, int ck) {
    return c >= 0 && CELL_AT(c, 0) < ci && CELL_AT(c, 1) < cj && CELL_AT(c, 2) < ck;
}

__kernel void certify_triangles(__global const int *faces, __global const uint *keys,
                                const int n_tri, const int ci, const int cj, const int ck,
                                __global int *table, __global int *tri_cell,
                                __global int *face_out, __global int *face_in,
                                __global int *errors) {
    int t = get_global_id(0);
    if (t >= n_tri) return;
    int v0 = faces[3 * t], v1 = faces[3 * t + 1], v2 = faces[3 * t + 2];
    uint k0 = keys[v0], k1 = keys[v1], k2 = keys[v2];
    // The one cell every corner's edge touches: its low corner on each axis.  Two
    // cells would mean all three corners on one face (a flat triangle).
    int l0 = max(max(below(k0, 0), below(k1, 0)), below(k2, 0));
    int l1 = max(max(below(k0, 1), below(k1, 1)), below(k2, 1));
    int l2 = max(max(below(k0, 2), below(k1, 2)), below(k2, 2));
    int h0 = min(min(KEY_NODE(k0, 0), KEY_NODE(k1, 0)), KEY_NODE(k2, 0));
    int h1 = min(min(KEY_NODE(k0, 1), KEY_NODE(k1, 1)), KEY_NODE(k2, 1));
    int h2 = min(min(KEY_NODE(k0, 2), KEY_NODE(k1, 2)), KEY_NODE(k2, 2));
    int repeated = (v0 == v1) | (v1 == v2) | (v2 == v0);
    int one_cell = (l0 == h0) & (l1 == h1) & (l2 == h2) & in_brick(l0, l1, l2, ci, cj, ck);
    if (repeated || !one_cell) {
        tri_cell[t] = -1;
        atomic_inc(&errors[repeated ? E_DEGENERATE : E_NOT_IN_CELL]);
        return;
    }
    int c = CELL(l0, l1, l2);
    tri_cell[t] = c;
    // Plain stores, read back by certify_edges: a second writer shows as a
    // mismatch, so "exactly one" needs no atomic counter.
    table[v0 * 32 + slot_of(k0, k1)] = 3 * t;
    table[v1 * 32 + slot_of(k1, k2)] = 3 * t + 1;
    table[v2 * 32 + slot_of(k2, k0)] = 3 * t + 2;
    int f;
    if ((f = face_around(k0, k1, c)) >= 0) {
        face_out[4 * v0 + f] = 3 * t;
        face_in[4 * v1 + face_around(k1, k0, c)] = 3 * t;
    }
    if ((f = face_around(k1, k2, c)) >= 0) {
        face_out[4 * v1 + f] = 3 * t + 1;
        face_in[4 * v2 + face_around(k2, k1, c)] = 3 * t + 1;
    }
    if ((f = face_around(k2, k0, c)) >= 0) {
        face_out[4 * v2 + f] = 3 * t + 2;
        face_in[4 * v0 + face_around(k0, k2, c)] = 3 * t + 2;
    }
}

// The half-edge stored in a slot, if the slot really holds one that starts at
// `from` and ends at `to`.  Slots are never cleared between bricks: a stale entry
// fails this test, and a current one passes it (so no fill pass is needed).
inline int stored(__global const int *faces, int n_tri, int h, int from, int to) {
    if (h < 0 || h >= 3 * n_tri) return -1;
    int t = h / 3, e = h - 3 * t;
    return faces[h] == from && faces[e == 2 ? 3 * t : h + 1] == to ? h : -1;
}

// Every half-edge of a triangle: read its own slot back, find its twin.
__kernel void certify_edges(__global const int *faces, __global const uint *keys,
                            const int n_tri, const int ci, const int cj, const int ck,
                            __global const int *table, __global const int *tri_cell,
                            __global const int *face_out, __global const int *face_in,
                            __global int *twin, __global int *seam, const int seam_room,
                            __global int *errors) {
    int t = get_global_id(0);
    if (t >= n_tri) return;
    int c = tri_cell[t];
    if (c < 0) {  // counted already
        twin[3 * t] = twin[3 * t + 1] = twin[3 * t + 2] = NO_TWIN;
        return;
    }
    int v[3] = {faces[3 * t], faces[3 * t + 1], faces[3 * t + 2]};
    uint k[3] = {keys[v[0]], keys[v[1]], keys[v[2]]};
    for (int e = 0; e < 3; e++) {
        int h = 3 * t + e, n = e == 2 ? 0 : e + 1;
        int a = v[e], b = v[n];
        uint ka = k[e], kb = k[n];
        twin[h] = NO_TWIN;
        int back = stored(faces, n_tri, table[b * 32 + slot_of(kb, ka)], b, a);
        if (table[a * 32 + slot_of(ka, kb)] != h) {
            atomic_inc(&errors[back >= 0 ? E_NONMANIFOLD : E_DUPLICATE]);
            continue;
        }
        int f = face_around(ka, kb, c);
        if (f >= 0 && (face_out[4 * a + f] != h || face_in[4 * b + face_around(kb, ka, c)] != h))
            atomic_inc(&errors[E_FACE_SLOT]);  // two segments of one face meet at a vertex
        int other = f >= 0 ? across_face(ka, f, c) : c;
        int other_inside = cell_in_brick(other, ci, cj, ck);
        if (back < 0) {
            if (f >= 0 && !other_inside) {  // the twin is in the next brick
                int at = atomic_inc(&errors[N_ERRORS]);  // the seam count lives after the errors
                if (at < seam_room) seam[at] = h;
                else atomic_inc(&errors[E_SEAM_OVERFLOW]);
            } else {
                atomic_inc(&errors[E_BOUNDARY]);
            }
            continue;
        }
        if (tri_cell[back / 3] != other || !other_inside) {
            atomic_inc(&errors[E_WRONG_SIDE]);
            continue;
        }
        twin[h] = back;
    }
}

// From each corner, turn around its vertex through the twins of incoming edges,
// inside the cell.  Reaching a face edge leaves the cell (the fan goes on next door);
// coming back to the start without one is a fan closed inside the cell.
__kernel void certify_corners(__global const int *faces, __global const uint *keys,
                              const int n_tri, __global const int *twin,
                              __global const int *tri_cell, __global int *errors) {
    int t0 = get_global_id(0);
    if (t0 >= n_tri) return;
    int c = tri_cell[t0];
    if (c < 0) return;
    for (int i0 = 0; i0 < 3; i0++) {
        int start = 3 * t0 + i0, corner = start, lowest = start, closed = 0, step = 0;
        uint ka = keys[faces[start]];
        for (; step < 16; step++) {
            int t = corner / 3, i = corner - 3 * t;
            int incoming = 3 * t + (i == 0 ? 2 : i - 1);  // ends at this corner's vertex
            if (face_around(ka, keys[faces[incoming]], c) >= 0) break;  // leaves the cell
            int g = twin[incoming];
            if (g < 0) break;  // counted by certify_edges
            corner = g;  // g starts at the vertex, so its index is the next corner
            lowest = min(lowest, corner);
            if (corner == start) {
                closed = 1;
                break;
            }
        }
        if ((closed && lowest == start) || step == 16)  // longer than any cell's fan can be
            atomic_inc(&errors[E_CELL_CYCLE]);
    }
}

// One segment at each vertex on each face around its edge that lies in the brick
// (both cells in the brick: in and out; one: one of them; the seam's other half is
// in the next brick, matched there).
__kernel void certify_vertices(__global const int *faces, __global const uint *keys,
                               const int n_tri, const int n_vert,
                               const int ci, const int cj, const int ck,
                               __global const int *face_out, __global const int *face_in,
                               __global const int *tri_cell, __global int *errors) {
    int a = get_global_id(0);
    if (a >= n_vert) return;
    uint ka = keys[a];
    int A = KEY_AXIS(ka), Q = A == 2 ? 0 : A + 1, R = A == 0 ? 2 : A - 1;
    int n[3] = {KEY_NODE(ka, 0), KEY_NODE(ka, 1), KEY_NODE(ka, 2)};
    int bad = 0;
    for (int f = 0; f < 4; f++) {
        int across = f < 2 ? Q : R, along = f < 2 ? R : Q;
        int c[3] = {n[0], n[1], n[2]};
        c[along] = n[along] - 1 + (f & 1);
        c[across] = n[across] - 1;
        int inside = in_brick(c[0], c[1], c[2], ci, cj, ck);
        c[across] = n[across];
        inside += in_brick(c[0], c[1], c[2], ci, cj, ck);
        int out = face_out[4 * a + f], in = face_in[4 * a + f];
        out = out >= 0 && out < 3 * n_tri && faces[out] == a && tri_cell[out / 3] >= 0
              && face_around(ka, keys[faces[out % 3 == 2 ? out - 2 : out + 1]],
                             tri_cell[out / 3]) == f;
        in = in >= 0 && in < 3 * n_tri && tri_cell[in / 3] >= 0
             && faces[in % 3 == 2 ? in - 2 : in + 1] == a
             && face_around(ka, keys[faces[in]], tri_cell[in / 3]) == f;
        if (inside == 2) bad |= !out || !in;
        else if (inside == 1) bad |= out + in != 1;
        else bad |= out + in != 0;
    }
    if (bad) atomic_inc(&errors[E_FACE_SLOT]);
}

inline int find_root(__global volatile int *label, int x) {
    int parent = label[x];
    while (parent != x) {
        x = parent;
        parent = label[x];
    }
    return x;
}

// Union-find over triangles joined by twins: hook the larger root under the smaller,
// retrying until the two share a root (one pass suffices: each union completes).
__kernel void label_hook(__global const int *twin, const int n_tri,
                         __global volatile int *label) {
    int t = get_global_id(0);
    if (t >= n_tri) return;
    for (int e = 0; e < 3; e++) {
        int g = twin[3 * t + e];
        if (g < 0) continue;
        int u = g / 3;
        while (1) {
            int rt = find_root(label, t), ru = find_root(label, u);
            if (rt == ru) break;
            int high = max(rt, ru), low = min(rt, ru);
            if (atomic_cmpxchg(&label[high], high, low) == high) break;
        }
    }
}

__kernel void label_compress(const int n_tri, __global volatile int *label) {
    int t = get_global_id(0);
    if (t < n_tri) label[t] = find_root(label, t);
}

#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double acc;
typedef double3 acc3;
#define convert_acc3 convert_double3
#else
typedef float acc;
typedef float3 acc3;
#define convert_acc3 convert_float3
#endif

// Signed volume (about `centre`, which keeps the sums well conditioned), area and
// zero-area triangles; GEOMETRY_CHUNK triangles per work-item, one partial sum each
// (work-items past the last triangle write zeros: the launch is whole work-groups).
__kernel void mesh_geometry(__global const int *faces, __global const float *verts,
                            const int n_tri, const float cx, const float cy, const float cz,
                            __global acc *volume, __global acc *area, __global int *zero_area) {
    int g = get_global_id(0);
    int first = g * GEOMETRY_CHUNK, last = min(first + GEOMETRY_CHUNK, n_tri);
    acc3 centre = (acc3)(cx, cy, cz);
    acc v = 0, s = 0;
    int zeros = 0;
    for (int t = first; t < last; t++) {
        acc3 p0 = convert_acc3(vload3(faces[3 * t], verts)) - centre;
        acc3 p1 = convert_acc3(vload3(faces[3 * t + 1], verts)) - centre;
        acc3 p2 = convert_acc3(vload3(faces[3 * t + 2], verts)) - centre;
        acc3 n = cross(p1 - p0, p2 - p0);
        acc twice = length(n);
        zeros += twice <= 0;
        s += twice / 2;
        v += dot(p0, n) / 6;
    }
    volume[g] = v;
    area[g] = s;
    zero_area[g] = zeros;
}
