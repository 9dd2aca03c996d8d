// Moving spheres against the scene.  The generated scene_sdf() is pasted above this file.
//
// One work-item advances LANES spheres for one time step, as vreal packets, so
// scene_sdf() runs on 16 spheres per call like the sampling kernels.  The step is
// split into sub-steps; each one is semi-implicit Euler (velocity, then position)
// with contact impulses applied in between.  Why each rule is there:
//
// * Clearance c = sdf(p) - radius.  Away from contact a sub-step moves the sphere
//   at most c / L (L the scene's Lipschitz bound), so sdf stays >= radius: a fast
//   sphere cannot jump over a thin wall.  The speed bound |v| + |g| t_left covers
//   the gravity still to come within the sub-step.
// * In contact (c < tolerance) the velocity is first made non-inward, and then the
//   sphere may move up to half its radius: its centre cannot cross the middle of
//   any wall in that distance, so a projection along the normal afterwards puts
//   it back on the side it came from.
// * Bounce, support and friction only remove kinetic energy, and semi-implicit
//   Euler loses 0.5 |g|^2 h^2 per sub-step, so the energy never grows (see
//   sdfmesh/simulate.py for the argument).  Support cancels only the part of
//   gravity that would push the sphere into the surface, so a sphere at rest
//   stays exactly at rest and a rising sphere still decelerates.
// * A sphere that ends inside the solid (a concave corner, a push from another
//   sphere) is projected out along the normal; the potential energy this adds is
//   taken from its kinetic energy.
// * Far from a displaced surface (scenes with scene_far, codegen.generate_far: the
//   scene without its noise, minus the noise's amplitude) g = scene_far - radius is a
//   lower bound of the clearance with its own, smaller Lipschitz bound L_far.  A
//   sphere with g >= tolerance touches nothing and may move g / L_far, and where that
//   is at least `near` (what c / L could give at most there) scene_sdf is not
//   evaluated for it.  No sphere's answer depends on the others in its packet.

#define HALF_RADIUS_STEP ((real)0.5)
#define PROJECTION_ITERATIONS 4

typedef struct {
    vreal x, y, z;
} vvec;

inline vreal vdot(vvec a, vvec b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

inline vvec vscaled(vvec a, vreal s) {
    vvec r = {a.x * s, a.y * s, a.z * s};
    return r;
}

inline vvec vadd(vvec a, vvec b) {
    vvec r = {a.x + b.x, a.y + b.y, a.z + b.z};
    return r;
}

inline vvec vselect(vmask m, vvec a, vvec b) {
    vvec r = {where(m, a.x, b.x), where(m, a.y, b.y), where(m, a.z, b.z)};
    return r;
}

// The unit SDF gradient by central differences; `up` where the gradient vanishes.
inline vvec sdf_normal(vvec p, real eps, vvec up, __global const real *P) {
    vreal gx = scene_sdf(p.x + eps, p.y, p.z, P) - scene_sdf(p.x - eps, p.y, p.z, P);
    vreal gy = scene_sdf(p.x, p.y + eps, p.z, P) - scene_sdf(p.x, p.y - eps, p.z, P);
    vreal gz = scene_sdf(p.x, p.y, p.z + eps, P) - scene_sdf(p.x, p.y, p.z - eps, P);
    vreal len = vlength3(gx, gy, gz);
    vmask flat = len < (real)1e-20;
    vreal inv = (real)1 / where(flat, (vreal)1, len);
    vvec n = {gx * inv, gy * inv, gz * inv};
    return vselect(flat, up, n);
}

// Move spheres with clearance c < 0 out along n by -c; pay the potential energy
// gained out of the kinetic energy, and drop any velocity into the surface.
inline void project_out(vvec *p, vvec *v, vreal c, vvec n, vvec g) {
    vmask inside = c < (real)0;
    vreal depth = where(inside, -c, (vreal)0);
    *p = vadd(*p, vscaled(n, depth));
    vreal vn = vdot(*v, n);
    *v = vadd(*v, vscaled(n, where(inside && vn < (real)0, -vn, (vreal)0)));
    vreal gained = -vdot(g, n) * depth;          // potential energy per unit mass
    vreal kinetic = (real)0.5 * vdot(*v, *v);
    vreal keep = where(gained > (real)0 && kinetic > (real)0,
                       sqrt(fmax(kinetic - gained, (real)0) / where(kinetic > (real)0, kinetic, (vreal)1)),
                       (vreal)1);
    *v = vscaled(*v, keep);
}

// Gravity over h, then support and friction for lanes in `contact`.  `bounce` is
// the normal impulse already given this sub-step; friction may use it too.
inline vvec contact_velocity(vvec v, vvec n, vvec g, vreal h, vmask contact, vreal bounce,
                             real friction) {
    vvec w = vadd(v, vscaled(g, h));
    vreal wn = vdot(w, n);
    vreal support = where(contact && wn < (real)0, -wn, (vreal)0);
    w = vadd(w, vscaled(n, support));
    // Coulomb: the tangential impulse is at most friction times the normal impulse.
    wn = vdot(w, n);
    vvec wt = vadd(w, vscaled(n, -wn));
    vreal wt_len = vlength3(wt.x, wt.y, wt.z);
    vreal slowed = fmax((real)1 - friction * (bounce + support) /
                        where(wt_len > (real)0, wt_len, (vreal)1), (real)0);
    vreal keep = where(contact && wt_len > (real)0, slowed, (vreal)1);
    // Lanes not in contact keep w to the bit: split and joined again along n (which is
    // whatever normal the packet's contact lanes needed) it would move by rounding, and
    // a sphere's steps would depend on the spheres packed with it.
    return vselect(contact, vadd(vscaled(n, wn), vscaled(wt, keep)), w);
}

// The longest h with (|v| + |g| h) h <= reach: the sphere then moves at most reach.
inline vreal reachable_time(vreal speed, real g_len, vreal reach, vreal t_left) {
    vreal root = speed + sqrt(speed * speed + (real)4 * g_len * reach);
    vreal h = (real)2 * reach / where(root > (real)0, root, (vreal)1);
    return where(root > (real)0, fmin(h, t_left), t_left);
}

// The clearance's lower bound from scene_far (see above), or -INFINITY without one.
inline vreal far_clearance(vvec p, vreal r, __global const real *F) {
#ifdef SCENE_HAS_FAR
    return scene_far(p.x, p.y, p.z, F) - r;
#else
    return (vreal)(-INFINITY);
#endif
}

__kernel void advance_spheres(__global real *px, __global real *py, __global real *pz,
                              __global real *vx, __global real *vy, __global real *vz,
                              __global const real *radius, __global const real *P,
                              __global const real *F, const real inv_l_far, const real near,
                              const real gx, const real gy, const real gz, const real dt,
                              const real restitution, const real resting_speed,
                              const real friction,
                              const real tolerance, const real inv_lipschitz,
                              const real normal_eps, const int max_substeps,
                              __global real *time_left) {
    size_t i = get_global_id(0);
    vvec p = {vload_real(i, px), vload_real(i, py), vload_real(i, pz)};
    vvec v = {vload_real(i, vx), vload_real(i, vy), vload_real(i, vz)};
    vreal r = vload_real(i, radius);
    vvec g = {(vreal)gx, (vreal)gy, (vreal)gz};
    real g_len = sqrt(gx * gx + gy * gy + gz * gz);
    vvec up = {(vreal)0, (vreal)1, (vreal)0};
    if (g_len > (real)0) up = vscaled(g, (vreal)(-(real)1 / g_len));
    vreal t_left = (vreal)dt;

    for (int k = 0; k < max_substeps; k++) {
        vmask active = t_left > (real)0;
        if (!any(active)) break;
        vreal far = far_clearance(p, r, F) * inv_l_far;  // a free move, -inf without scene_far
        vmask exact = active && (far < near || far < tolerance * inv_l_far);
        vreal c = (vreal)INFINITY;  // never read where `exact` is false
        if (any(exact)) c = scene_sdf(p.x, p.y, p.z, P) - r;
        vmask contact = exact && c < tolerance;
        vvec n = up;
        vreal bounce = (vreal)0;
        if (any(contact)) {
            n = sdf_normal(p, normal_eps, up, P);
            project_out(&p, &v, where(contact, c, (vreal)0), n, g);
            // Bounce before choosing h, so that h sees the outgoing speed.
            vreal vn = vdot(v, n);
            // Slower than gravity brings in two steps: meet without bouncing, so that a
            // sphere pressed down by others rests instead of jittering.
            vreal e = where(vn < -resting_speed, (vreal)restitution, (vreal)0);
            bounce = where(contact && vn < (real)0, -((real)1 + e) * vn, (vreal)0);
            v = vadd(v, vscaled(n, bounce));
        }
        vreal reach = where(contact, fmax(c * inv_lipschitz, HALF_RADIUS_STEP * r),
                            where(exact, fmax(c * inv_lipschitz, far), far));
        vreal h = reachable_time(vlength3(v.x, v.y, v.z), g_len, reach, t_left);
        h = where(active, h, (vreal)0);
        v = vselect(active, contact_velocity(v, n, g, h, contact, bounce, friction), v);
        p = vadd(p, vscaled(v, h));
        t_left = where(h >= t_left, (vreal)0, t_left - h);
    }

    // Never end a step inside the solid (none is where the far clearance is >= 0).
    for (int k = 0; k < PROJECTION_ITERATIONS; k++) {
        if (!any(far_clearance(p, r, F) < (real)0)) break;
        vreal c = scene_sdf(p.x, p.y, p.z, P) - r;
        vmask inside = c < (real)0;
        if (!any(inside)) break;
        vvec n = sdf_normal(p, normal_eps, up, P);
        project_out(&p, &v, c, n, g);
    }

    vstore_real(p.x, i, px); vstore_real(p.y, i, py); vstore_real(p.z, i, pz);
    vstore_real(v.x, i, vx); vstore_real(v.y, i, vy); vstore_real(v.z, i, vz);
    // Time a sphere did not move for because it ran out of sub-steps (0 for almost all).
    vstore_real(t_left, i, time_left);
}

// The unit normal of the surface each sphere touches (clearance < tolerance), else 0;
// ball-ball collisions use it so that spheres in a pile are not pushed into the floor.
__kernel void scene_contacts(__global const real *px, __global const real *py,
                             __global const real *pz, __global const real *radius,
                             __global const real *P, __global const real *F,
                             const real tolerance, const real normal_eps,
                             __global real *nx, __global real *ny, __global real *nz) {
    size_t i = get_global_id(0);
    vvec p = {vload_real(i, px), vload_real(i, py), vload_real(i, pz)};
    vreal r = vload_real(i, radius);
    vvec zero = {(vreal)0, (vreal)0, (vreal)0};
    vvec n = zero;
    if (any(far_clearance(p, r, F) < tolerance)) {  // else none can touch
        vmask touching = scene_sdf(p.x, p.y, p.z, P) - r < tolerance;
        if (any(touching)) n = vselect(touching, sdf_normal(p, normal_eps, zero, P), zero);
    }
    vstore_real(n.x, i, nx); vstore_real(n.y, i, ny); vstore_real(n.z, i, nz);
}
