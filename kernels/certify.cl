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

inline int slot_of(uint a, uint b) {
    int code = 0;
    for (int d = 0; d < 3; d++) {
        int delta = KEY_NODE(b, d) - KEY_NODE(a, d);
        if (delta < -1 || delta > 1) return -1;
        code = code * 3 + delta + 1;
    }
    return SLOT_OF[KEY_AXIS(a) * 81 + code * 3 + KEY_AXIS(b)];
}

inline int cell_index(int3 c, int3 cells) {
    return (c.x * cells.y + c.y) * cells.z + c.z;
}

inline int3 cell_of_index(int index, int3 cells) {
    return (int3)(index / (cells.y * cells.z), (index / cells.z) % cells.y, index % cells.z);
}

inline int in_brick(int3 c, int3 cells) {
    return all(c >= (int3)(0)) && all(c < cells);
}

inline int get3(int3 v, int d) { return d == 0 ? v.x : (d == 1 ? v.y : v.z); }

inline int3 set3(int3 v, int d, int value) {
    if (d == 0) v.x = value; else if (d == 1) v.y = value; else v.z = value;
    return v;
}

// The face (0..3) around a's grid edge that holds the mesh edge a-b in cell c, or -1
// when the edge runs inside the cell.  Faces 0, 1 are perpendicular to axis Q = A + 1
// (on the low and high side along R), faces 2, 3 perpendicular to R = A + 2.
inline int face_around(uint a, uint b, int3 c) {
    int A = KEY_AXIS(a), B = KEY_AXIS(b);
    int Q = (A + 1) % 3, R = (A + 2) % 3;
    if (B != Q && KEY_NODE(b, Q) == KEY_NODE(a, Q))
        return 0 + (get3(c, R) - KEY_NODE(a, R) + 1);
    if (B != R && KEY_NODE(b, R) == KEY_NODE(a, R))
        return 2 + (get3(c, Q) - KEY_NODE(a, Q) + 1);
    return -1;
}

// The cell on the other side of face f around a's edge, seen from cell c.
inline int3 across_face(uint a, int f, int3 c) {
    int A = KEY_AXIS(a);
    int axis = f < 2 ? (A + 1) % 3 : (A + 2) % 3;
    int n = KEY_NODE(a, axis);
    return set3(c, axis, get3(c, axis) == n ? n - 1 : n);
}

// The cell every vertex of the triangle lies on an edge of, or -1.
inline int triangle_cell(uint k0, uint k1, uint k2, int3 cells) {
    uint k[3] = {k0, k1, k2};
    int3 lo = (int3)(-(1 << 20)), hi = (int3)(1 << 20);
    for (int v = 0; v < 3; v++) {
        for (int d = 0; d < 3; d++) {
            int n = KEY_NODE(k[v], d);
            int below = KEY_AXIS(k[v]) == d ? n : n - 1;  // cells touching the edge along d
            lo = set3(lo, d, max(get3(lo, d), below));
            hi = set3(hi, d, min(get3(hi, d), n));
        }
    }
    // One cell exactly: two would mean all three vertices on one face (a flat triangle).
    if (any(lo != hi) || !in_brick(lo, cells)) return -1;
    return cell_index(lo, cells);
}

__kernel void certify_triangles(__global const int *faces, __global const uint *keys,
                                const int n_tri, const int ci, const int cj, const int ck,
                                __global int *table, __global int *tri_cell,
                                __global int *face_out, __global int *face_in,
                                __global int *errors) {
    int3 cells = (int3)(ci, cj, ck);
    int t = get_global_id(0);
    if (t >= n_tri) return;
    int v[3] = {faces[3 * t], faces[3 * t + 1], faces[3 * t + 2]};
    uint k[3] = {keys[v[0]], keys[v[1]], keys[v[2]]};
    if (v[0] == v[1] || v[1] == v[2] || v[2] == v[0]) {
        atomic_inc(&errors[E_DEGENERATE]);
        tri_cell[t] = -1;
        return;
    }
    int cell = triangle_cell(k[0], k[1], k[2], cells);
    tri_cell[t] = cell;
    if (cell < 0) {
        atomic_inc(&errors[E_NOT_IN_CELL]);
        return;
    }
    int3 c = cell_of_index(cell, cells);
    for (int e = 0; e < 3; e++) {
        int a = v[e], b = v[(e + 1) % 3];
        table[a * 32 + slot_of(k[e], k[(e + 1) % 3])] = 3 * t + e;
        // Plain stores, read back by certify_edges: a second writer shows as a
        // mismatch, so "exactly one" needs no atomic counter.
        int fa = face_around(k[e], k[(e + 1) % 3], c);
        if (fa >= 0) {
            face_out[4 * a + fa] = 3 * t + e;
            face_in[4 * b + face_around(k[(e + 1) % 3], k[e], c)] = 3 * t + e;
        }
    }
}

__kernel void certify_edges(__global const int *faces, __global const uint *keys,
                            const int n_tri, const int ci, const int cj, const int ck,
                            __global const int *table, __global const int *tri_cell,
                            __global const int *face_out, __global const int *face_in,
                            __global int *twin, __global int *seam, const int seam_room,
                            __global int *errors) {
    int3 cells = (int3)(ci, cj, ck);
    int h = get_global_id(0);
    if (h >= 3 * n_tri) return;
    int t = h / 3, e = h % 3;
    twin[h] = NO_TWIN;
    int cell = tri_cell[t];
    if (cell < 0) return;  // counted already
    int a = faces[3 * t + e], b = faces[3 * t + (e + 1) % 3];
    uint ka = keys[a], kb = keys[b];
    int back = table[b * 32 + slot_of(kb, ka)];
    if (table[a * 32 + slot_of(ka, kb)] != h) {
        atomic_inc(&errors[back >= 0 ? E_NONMANIFOLD : E_DUPLICATE]);
        return;
    }
    int3 c = cell_of_index(cell, cells);
    int f = face_around(ka, kb, c);
    if (f >= 0 && (face_out[4 * a + f] != h || face_in[4 * b + face_around(kb, ka, c)] != h))
        atomic_inc(&errors[E_FACE_SLOT]);  // two segments of one face meet at a vertex
    int3 other = f >= 0 ? across_face(ka, f, c) : c;
    if (back < 0) {
        if (f >= 0 && !in_brick(other, cells)) {  // the twin is in the next brick
            int at = atomic_inc(&errors[N_ERRORS]);  // the seam count lives after the errors
            if (at < seam_room) seam[at] = h;
            else atomic_inc(&errors[E_SEAM_OVERFLOW]);
        } else {
            atomic_inc(&errors[E_BOUNDARY]);
        }
        return;
    }
    int u = back / 3;
    if (faces[3 * u + (back % 3 + 1) % 3] != a) {  // b's slot for a's edge ends elsewhere
        atomic_inc(&errors[E_KEYS]);
        return;
    }
    if (tri_cell[u] != cell_index(other, cells) || !in_brick(other, cells)) {
        atomic_inc(&errors[E_WRONG_SIDE]);
        return;
    }
    twin[h] = back;
}

// From corner (t, c), turn around its vertex through the twins of incoming edges,
// inside the cell.  Reaching a face edge leaves the cell (the fan goes on next door);
// coming back to the start without one is a fan closed inside the cell.
__kernel void certify_corners(__global const int *faces, __global const uint *keys,
                              const int n_tri, const int ci, const int cj, const int ck,
                              __global const int *twin, __global const int *tri_cell,
                              __global int *errors) {
    int3 cells = (int3)(ci, cj, ck);
    int start = get_global_id(0);
    if (start >= 3 * n_tri || tri_cell[start / 3] < 0) return;
    int corner = start, lowest = start;
    uint ka = keys[faces[start]];
    int3 c = cell_of_index(tri_cell[start / 3], cells);
    for (int step = 0; step < 16; step++) {
        int t = corner / 3, i = corner % 3;
        int incoming = 3 * t + (i + 2) % 3;  // ends at this corner's vertex
        uint kx = keys[faces[incoming]];
        if (face_around(ka, kx, c) >= 0) return;  // the fan leaves the cell: fine
        int g = twin[incoming];
        if (g < 0) return;  // counted by certify_edges
        corner = g;  // g starts at the vertex, so its index is the next corner
        lowest = min(lowest, corner);
        if (corner == start) {
            if (lowest == start) atomic_inc(&errors[E_CELL_CYCLE]);
            return;
        }
    }
    atomic_inc(&errors[E_CELL_CYCLE]);  // longer than any cell's fan can be
}

__kernel void certify_vertices(__global const uint *keys, const int n_vert, const int ci, const int cj, const int ck,
                               __global const int *face_out, __global const int *face_in,
                               __global int *errors) {
    int3 cells = (int3)(ci, cj, ck);
    int a = get_global_id(0);
    if (a >= n_vert) return;
    uint ka = keys[a];
    int A = KEY_AXIS(ka), Q = (A + 1) % 3, R = (A + 2) % 3;
    int3 n = (int3)(KEY_NODE(ka, 0), KEY_NODE(ka, 1), KEY_NODE(ka, 2));
    int bad = 0;
    for (int f = 0; f < 4; f++) {
        int across = f < 2 ? Q : R, along = f < 2 ? R : Q;
        int3 c = set3(n, along, get3(n, along) - 1 + (f & 1));
        int3 low = set3(c, across, get3(n, across) - 1), high = set3(c, across, get3(n, across));
        int inside = in_brick(low, cells) + in_brick(high, cells);
        int out = face_out[4 * a + f] >= 0, in = face_in[4 * a + f] >= 0;
        if (inside == 2) bad |= out != 1 || in != 1;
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

// Union-find over triangles joined by twins: hook the larger root under the smaller.
__kernel void label_hook(__global const int *twin, const int n_tri,
                         __global volatile int *label, __global int *changed) {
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
            if (atomic_cmpxchg(&label[high], high, low) == high) {
                *changed = 1;
                break;
            }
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
// zero-area triangles; GEOMETRY_CHUNK triangles per work-item, one partial sum each.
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
