// Sierpinski tetrahedron by space folding, for the tetrahedron with vertices
// (1,1,1), (-1,-1,1), (1,-1,-1), (-1,1,-1).
//
// Each level folds the point into the Voronoi cell of the vertex (1,1,1): the
// reflection that swaps the nearest vertex with (1,1,1) is a symmetry of the
// whole fractal, and inside that cell the corner piece at (1,1,1) is the
// nearest piece.  Then the corner piece is scaled up to the whole tetrahedron.
// The distance of the folded point to the base tetrahedron (its four face
// planes: exact sign, a bound outside near edges) is scaled back by 2^-level.
// So the result is a 1-Lipschitz bound that is exact inside, never the
// "distance to the centres" estimate that is positive inside the solid.
inline vreal sd_tetra_planes(vreal x, vreal y, vreal z) {
    const real inv_sqrt3 = (real)0.57735026918962576;
    vreal d = fmax(fmax(-x - y - z, x + y - z), fmax(x - y + z, -x + y + z));
    return (d - 1) * inv_sqrt3;
}

inline vreal sd_sierpinski_unit(vreal x, vreal y, vreal z, int level) {
    for (int n = 0; n < level; n++) {
        // Dots with the four vertices; the largest is the nearest vertex.
        vreal d1 = x + y + z;     // (1,1,1)
        vreal d2 = -x - y + z;    // (-1,-1,1): swap with (x,y,z) -> (-y,-x,z)
        vreal d3 = x - y - z;     // (1,-1,-1): (x,y,z) -> (x,-z,-y)
        vreal d4 = -x + y - z;    // (-1,1,-1): (x,y,z) -> (-z,y,-x)
        vmask n2 = (d2 > d1) & (d2 >= d3) & (d2 >= d4);
        vmask n3 = (d3 > d1) & (d3 > d2) & (d3 >= d4);
        vmask n4 = (d4 > d1) & (d4 > d2) & (d4 > d3);
        vreal fx = where(n2, -y, where(n4, -z, x));
        vreal fy = where(n2, -x, where(n3, -z, y));
        vreal fz = where(n3, -y, where(n4, -x, z));
        // Scale the corner piece at (1,1,1) up to the whole tetrahedron.
        x = 2 * fx - 1;
        y = 2 * fy - 1;
        z = 2 * fz - 1;
    }
    return sd_tetra_planes(x, y, z) * pown((real)0.5, level);
}
