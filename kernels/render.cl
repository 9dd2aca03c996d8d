// Sphere tracer.  The generated scene_sdf() (and nodes/noise.cl, for the
// lighting texture) is pasted above this file.
//
// Stepping (trace, light_visibility): each sample gives a free radius r, a ball
// around the point that holds no surface: f / L from scene_sdf, or, where the
// generated scene_far exists (a scene with displacements), scene_far / L_far,
// a lower bound of f that skips the noise (codegen.generate_far).  Far from the
// displaced surface only scene_far is evaluated.  Steps are over-relaxed
// (keep_sample, next_omega) and checked: a step is kept only where the new ball reaches back
// to the last one, so that every point passed lies in some free ball.
//
// One work-item traces a TILE x TILE tile of pixels as one packet of LANES rays:
// every step evaluates scene_sdf() on 16 points at once, which PoCL turns into
// SIMD code.  Lanes that are done are masked, and the packet stops when all of
// them are.  A compact tile keeps the 16 rays close, so they finish together.

// -- settings: sdfmesh/render.py lays them out and packs them ---------------------
// S (reals), I (ints) and the light rows are read at offsets the build defines:
// S_ORIGIN, ..., I_WIDTH, ... (render.SETTINGS, render.INTEGERS), LIGHT_STRIDE, the
// per-pixel status codes ST_MISS, ST_HIT, ST_OUT_OF_STEPS, ST_STARTED_INSIDE (a flag)
// and TILE (a tile is TILE x TILE pixels, TILE * TILE = LANES).  See render.py for
// what each slot holds.

// Every step of every ray runs the code below, so it calls no builtin where an
// operator will do (nodes/inline_math.cl: PoCL calls builtins out of line, and each
// call spills all live vectors; the prelude's where() is the ?: operator for that reason).

typedef struct { vreal x, y, z; } v3;

inline v3 v3make(vreal x, vreal y, vreal z) { v3 r = {x, y, z}; return r; }
inline v3 v3load(__global const real *s) { return v3make((vreal)s[0], (vreal)s[1], (vreal)s[2]); }
inline v3 v3add(v3 a, v3 b) { return v3make(a.x + b.x, a.y + b.y, a.z + b.z); }
inline v3 v3sub(v3 a, v3 b) { return v3make(a.x - b.x, a.y - b.y, a.z - b.z); }
inline v3 v3scale(v3 a, vreal s) { return v3make(a.x * s, a.y * s, a.z * s); }
inline v3 v3mul(v3 a, v3 b) { return v3make(a.x * b.x, a.y * b.y, a.z * b.z); }
inline v3 v3fma(v3 a, vreal s, v3 b) { return v3make(a.x * s + b.x, a.y * s + b.y, a.z * s + b.z); }
inline vreal v3dot(v3 a, v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline v3 v3normalize(v3 a) { return v3scale(a, 1 / vsqrt(vmax(v3dot(a, a), (vreal)1e-30f))); }
inline v3 v3where(vmask m, v3 a, v3 b) {
    return v3make(where(m, a.x, b.x), where(m, a.y, b.y), where(m, a.z, b.z));
}
inline vreal sdf_at(v3 p, __global const real *P) { return scene_sdf(p.x, p.y, p.z, P); }

inline vreal hit_tolerance(vreal t, __global const real *S) {
    return vmax(S[S_HIT_TOL] * t, (vreal)S[S_MIN_TOL]);
}

// The part [t0, t1] of each ray inside the clip box and the distance limit.
// Infinite box sides give infinite slab ends; fmin/fmax drop the NaN of 0/0.
inline void clip_to_box(v3 o, v3 d, __global const real *S, vreal *t0, vreal *t1) {
    vreal ix = 1 / d.x, iy = 1 / d.y, iz = 1 / d.z;
    vreal ax = (S[S_BOX_LO] - o.x) * ix, bx = (S[S_BOX_HI] - o.x) * ix;
    vreal ay = (S[S_BOX_LO + 1] - o.y) * iy, by = (S[S_BOX_HI + 1] - o.y) * iy;
    vreal az = (S[S_BOX_LO + 2] - o.z) * iz, bz = (S[S_BOX_HI + 2] - o.z) * iz;
    vreal near = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmax(fmin(az, bz), (vreal)0));
    vreal far = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmin(fmax(az, bz), (vreal)S[S_MAX_DIST]));
    *t0 = near;
    *t1 = far;
}

// [t0, t1] cut to the ball that holds all of the surface drawn (d a unit vector;
// render.py: Renderer.surface_ball).  A ray that has left the ball never comes
// back, so a hard shadow ray ends there instead of at the box's far side (the
// Mandelbulb's ball is much smaller than its box's corners).  The ball holds the
// line's points at t = -b +- h, none where h^2 < 0; an infinite radius (no ball)
// gives h = inf: the whole line.
inline void clip_to_ball(v3 o, v3 d, __global const real *S, vreal *t0, vreal *t1) {
    v3 oc = v3sub(o, v3load(S + S_BALL_CENTRE));
    real radius = S[S_BALL_RADIUS];
    vreal b = v3dot(oc, d), h2 = b * b - (v3dot(oc, oc) - radius * radius);
    vreal h = vsqrt(vmax(h2, (vreal)0));
    *t0 = fmax(*t0, -b - h);
    *t1 = where(h2 >= 0, fmin(*t1, -b + h), (vreal)-1);
}

// The free radius r at a sample: scene_far's where it is large enough (then *dist,
// the SDF, is not evaluated: *evaluated is 0), else the larger of it and f / L
// (both are free balls).  `force` lanes always evaluate the SDF.
inline vreal free_radius(v3 p, vreal tol, vmask active, vmask force, __global const real *P,
                         __global const real *F, __global const real *S, vreal *dist,
                         vmask *evaluated) {
#ifdef SCENE_HAS_FAR
    vreal r = scene_far(p.x, p.y, p.z, F) * S[S_INV_L_FAR];
    vmask need = active & (force | (r < vmax(tol, (vreal)S[S_NEAR])));
    *evaluated = (vmask)0;
    if (vany(need)) {  // the SDF for all lanes: one SIMD evaluation costs the same
        *dist = sdf_at(p, P);
        *evaluated = active;
        r = vmax(r, *dist * S[S_INV_L]);
    }
    return r;
#else
    *dist = sdf_at(p, P);
    *evaluated = active;
    return *dist * S[S_INV_L];
#endif
}

// Over-relaxation (Keinert et al. 2014, "Enhanced sphere tracing"), checked.  The
// last kept sample is at t_base with free radius r_base; the next is at t_base +
// omega r_base.  A sample is kept where its ball reaches back to that one
// (r_base + r >= t - t_base): the segment between lies in the two balls.  Else
// the lane goes back to t_base + r_base, which the ball at t_base certifies,
// with omega = 1.  omega follows the slope s of r along the ray (r falls by s per
// unit of t; the next ball reaches back while omega <= 2 / (1 + s)), so that an
// exact distance met head-on (s = 1) is not over-relaxed and wastes no samples.
inline vmask keep_sample(vreal t, vreal r, vreal t_base, vreal r_base, vreal omega) {
    return (omega <= 1) | (r_base + r >= t - t_base);
}

// A step that would leave [t, t1] unchecked is not over-relaxed: the sample past t1
// is never taken, so the ray ends on what the ball at t certifies.
inline vreal next_omega(vreal t, vreal r, vreal t_base, vreal r_base, real relax, vreal t1) {
    vreal slope = vmax((r_base - r) / vmax(t - t_base, (vreal)1e-30f), (vreal)0);
    vreal omega = vmax(vmin(0.95f * 2 / (1 + slope), (vreal)relax), (vreal)1);
    return where(t + omega * r < t1, omega, (vreal)1);
}

// Where a march stopped: the hit's t and SDF value f, and the last two samples
// in front of the surface (t_out with f_out > 0, then t_prev, f_prev; f = 0
// where there is none).  refine_hit() starts from them.
typedef struct { vreal t, f, t_out, f_out, t_prev, f_prev; } march_end;

// Sphere-trace the live lanes from t0 to t1, stepping by free radii (f / L at
// least) so that a shape with L > 1 is never stepped through.  With `exit_first`,
// a lane that starts inside the solid first marches out of it (the solid around
// the camera is cut away instead of filling the image) and only then looks for a
// surface; those lanes step by |f| / L, not over-relaxed.
inline march_end trace(v3 o, v3 d, vreal t, vreal t1, vmask live, int exit_first,
                       __global const real *P, __global const real *F,
                       __global const real *S, int max_steps,
                       vmask *hit, vmask *out_of_steps, vmask *started_inside) {
    real inv_l = S[S_INV_L], relax = S[S_RELAX];
    vmask active = live & (t < t1);
    vmask found = (vmask)0;
    vmask inside = (vmask)0;
    vreal f_hit = 0, t_out = t, f_out = 0, t_prev = t, f_prev = 0;
    vreal t_base = t, r_base = 0, omega = 1;
    for (int i = 0; i < max_steps && vany(active); i++) {
        v3 q = v3fma(d, t, o);
        vreal tol = hit_tolerance(t, S);
        vreal dist = 0;
        vmask evaluated;
        // Only a ray from the camera itself (t = 0) can start inside.
        vmask first = (i == 0 && exit_first) ? active : (vmask)0;
        vreal r = free_radius(q, tol, active, first | inside, P, F, S, &dist, &evaluated);
        if (i == 0 && exit_first) {
            inside = active & (dist < 0) & (t <= 0);
            *started_inside = inside;
        }
        // Leaving the solid: keep stepping until clear of its surface.
        inside &= dist < 4 * tol;
        vmask kept = active & (inside | keep_sample(t, r, t_base, r_base, omega));
        vmask seen = kept & evaluated & ~inside;  // samples whose f counts
        vmask outside = seen & (dist > 0);
        t_prev = where(outside, t_out, t_prev);
        f_prev = where(outside, f_out, f_prev);
        t_out = where(outside, t, t_out);
        f_out = where(outside, dist, f_out);
        vmask now = seen & (dist < tol);
        f_hit = where(now, dist, f_hit);
        found |= now;
        active &= ~now;
        vmask back = active & ~kept;  // overshot: back to what the last ball certifies
        vmask ahead = active & kept & ~inside;
        vreal omega_next = where(ahead, next_omega(t, r, t_base, r_base, relax, t1), (vreal)1);
        vreal t_next = where(inside, t + vmax(vabs(dist), tol) * inv_l,
                             where(back, t_base + r_base, t + omega_next * r));
        t_base = where(ahead, t, where(inside & active, t_next, t_base));
        r_base = where(ahead, r, where(inside & active, (vreal)0, r_base));
        omega = where(active, omega_next, omega);
        t = where(active, t_next, t);
        active &= t < t1;
    }
    *hit = found;
    *out_of_steps = active;
    march_end end = {t, f_hit, t_out, f_out, t_prev, f_prev};
    return end;
}

#define REFINE_STEPS 8   // SDF evaluations per hit at most, probes and regula falsi together
#define MAX_PROBES 6     // of which probes; a ray that finds no crossing by then grazes an outline
#define REFINE_EPS 1e-3f // a point with |f| < REFINE_EPS * tolerance is on the surface

// The next probe past a, the last sample in front of the surface (f > 0): where
// the line through the last two such samples meets f = 0 (exact on a flat
// face), but never past a + f / L + tol.  That first f / L is free of surface
// (Lipschitz), so only the last tol is unchecked: a probe never passes a
// crossing by more than the tolerance, whatever L.
inline vreal probe_after(vreal a, vreal fa, vreal ap, vreal fap, real inv_l,
                         __global const real *S) {
    vreal safe = a + fa * inv_l + hit_tolerance(a, S);
    vreal aimed = a + fa * (a - ap) / (fap - fa);
    return where((fap > fa) & (a > ap), vmin(aimed, safe), safe);
}

// Move each hit onto f = 0.  The march stops up to a tolerance in front of the
// surface (half a pixel's footprint: a third of a voxel in `compare`).  Probes
// (probe_after) walk on until one lands on the surface or past it; the surface
// is then bracketed between a sample a with f > 0 and one b with f <= 0, and
// found by regula falsi (Illinois) between them.  A hit that finds no crossing
// (a ray grazing the silhouette) keeps the march's t.  Probing and regula falsi
// share one loop, and so one inlined copy of the scene: each lane takes the
// step its phase needs.
//
// Only for distance bounds.  A distance estimate (the Mandelbulb's) stays small
// along the ray well past the shell f < tol it is drawn at, and its f = 0 lies
// deep in the fuzz: half of its hits found it within REFINE_STEPS and half did
// not, which speckled the picture.
inline vreal refine_hit(v3 o, v3 d, march_end m, vmask hit, vreal t1,
                        __global const real *P, __global const real *S) {
    real inv_l = S[S_INV_L];
    vmask behind = hit & (m.f <= 0) & (m.f_out > 0);  // the march already crossed
    vmask probing = hit & (m.f > 0);
    vmask bracketed = behind, landed = (vmask)0;
    vreal a = where(behind, m.t_out, m.t), fa = where(behind, m.f_out, m.f);
    vreal ap = m.t_prev, fap = m.f_prev;
    vreal b = m.t, fb = m.f, t = m.t;
    // Illinois weights: an end kept twice in a row has its weight halved, so that
    // both ends close in (plain regula falsi leaves one end fixed on a convex f).
    vreal wa = fa, wb = fb;
    vmask kept_a = (vmask)0, kept_b = (vmask)0;
    vmask busy = probing | bracketed;
    for (int i = 0; i < REFINE_STEPS && vany(busy); i++) {
        // wa > 0 >= wb on a bracket; the floor keeps idle lanes (wa = wb) free of NaN.
        vreal secant = vmin(vmax(a + (b - a) * (wa / vmax(wa - wb, (vreal)1e-30f)), a), b);
        vreal tm = where(probing, probe_after(a, fa, ap, fap, inv_l, S), secant);
        vreal fm = sdf_at(v3fma(d, tm, o), P);
        vmask on = busy & (vabs(fm) < REFINE_EPS * hit_tolerance(tm, S));
        t = where(on, tm, t);
        landed |= on;
        vmask front = busy & ~on & (fm > 0), past = busy & ~on & ~(fm > 0);
        wb = where(bracketed & front & kept_b, wb * 0.5f, wb);
        wa = where(bracketed & past & kept_a, wa * 0.5f, wa);
        kept_b = bracketed & front;
        kept_a = bracketed & past;
        ap = where(front, a, ap);
        fap = where(front, fa, fap);
        a = where(front, tm, a);
        fa = where(front, fm, fa);
        wa = where(front, fm, wa);
        b = where(past, tm, b);
        fb = where(past, fm, fb);
        wb = where(past, fm, wb);
        bracketed |= probing & past;  // a probe past the surface closes the bracket
        probing &= front & (tm < t1);
        if (i + 1 >= MAX_PROBES) probing = (vmask)0;
        busy = (probing | (bracketed & (b - a > 1e-6f * b))) & ~landed;
    }
    // Else the root of the line through the bracket's ends, with their true values.
    vreal root = clamp(a + (b - a) * (fa / fmax(fa - fb, (vreal)1e-30f)), a, b);
    return where(landed, t, where(bracketed, root, m.t));
}

// Unit gradient of the SDF by tetrahedral differences: four evaluations at
// p + h k for k = (1,-1,-1), (-1,-1,1), (-1,1,-1), (1,1,1).  A loop, so that the
// scene is inlined once here, not four times (PoCL build time grows with it).
inline v3 surface_normal(v3 p, vreal h, __global const real *P) {
    v3 g = v3make(0, 0, 0);
    for (int k = 0; k < 4; k++) {
        real kx = (k == 0 || k == 3) ? 1 : -1;
        real ky = (k >= 2) ? 1 : -1;
        real kz = (k == 1 || k == 3) ? 1 : -1;
        vreal d = scene_sdf(p.x + kx * h, p.y + ky * h, p.z + kz * h, P);
        g = v3add(g, v3make(kx * d, ky * d, kz * d));
    }
    return v3normalize(g);
}

// 1 where the light is seen from p, 0 where the solid blocks it.  Soft shadows
// darken by the closest approach of the shadow ray at distance t, in free radii r
// (h / L where only scene_sdf is evaluated): min(k r / t).  They sample every
// step (omega = 1); hard shadows step as the primary rays do.  A shadow ray is
// blocked where it comes within seen_tol of a surface, the lit point's own hit
// tolerance (what a pixel there resolves; a ray that creeps along a crevice stops
// early instead of taking hundreds of tiny steps), but never by less than half
// the SDF where it starts: a surface whose gradient is below 1 would otherwise
// shadow itself, the start being 2 tolerances off it along the normal.
inline vreal light_visibility(v3 p, v3 l, vreal t1, vmask live, vreal seen_tol,
                              __global const real *P, __global const real *F,
                              __global const real *S, const int soft, int max_steps) {
    real k = S[S_SOFTNESS], min_step = S[S_MIN_TOL];
    real relax = soft ? 1 : S[S_RELAX];
    vreal lit = (vreal)1;
    vreal t = hit_tolerance((vreal)0, S);
    vreal b0, b1;
    clip_to_box(p, l, S, &b0, &b1);
    if (!soft) clip_to_ball(p, l, S, &b0, &b1);  // a penumbra may lie outside the ball
    t1 = fmin(t1, b1);
    vmask active = live & (t < t1);
    vreal t_base = t, r_base = 0, omega = 1;
    for (int i = 0; i < max_steps && vany(active); i++) {
        vreal tol = vmax(hit_tolerance(t, S), seen_tol);
        vreal h = 0;
        vmask evaluated;
        vreal r = free_radius(v3fma(l, t, p), tol, active, i == 0 ? active : (vmask)0, P, F, S,
                               &h, &evaluated);
        if (i == 0) {  // never blocked by the surface the ray leaves: half its value here at most
            seen_tol = vmin(0.5f * h, seen_tol);
            tol = vmax(hit_tolerance(t, S), seen_tol);
        }
        vmask kept = active & keep_sample(t, r, t_base, r_base, omega);
        vmask blocked = kept & evaluated & (h < tol);
        lit = where(blocked, (vreal)0, lit);
        if (soft) lit = where(kept, vmin(k * r / t, lit), lit);
        active &= ~blocked;
        vmask back = active & ~kept;
        vmask ahead = active & kept;
        vreal omega_next = where(ahead, next_omega(t, r, t_base, r_base, relax, t1), (vreal)1);
        vreal t_next = where(back, t_base + vmax(r_base, (vreal)min_step),
                             t + omega_next * vmax(r, (vreal)min_step));
        t_base = where(ahead, t, t_base);
        r_base = where(ahead, r, r_base);
        omega = where(active, omega_next, omega);
        t = where(active, t_next, t);
        active &= t < t1;
    }
    return clamp(lit, (vreal)0, (vreal)1);
}

// Ambient occlusion: how far the SDF falls short of the distance along the normal.
inline vreal ambient_occlusion(v3 p, v3 n, __global const real *P, __global const real *S) {
    real reach = S[S_AO_DIST];
    vreal missing = 0;
    real weight = 1, total = 0;
    for (int i = 1; i <= 5; i++) {
        real h = reach * i / 5;
        vreal d = sdf_at(v3fma(n, (vreal)h, p), P);
        missing += weight * vmax((vreal)h - d, (vreal)0);
        total += weight * h;
        weight *= 0.6f;
    }
    return clamp(1 - S[S_AO_STRENGTH] * missing / total, (vreal)0, (vreal)1);
}

// The fBM texture on the lighting: 1 - s + s * (value in [0, 1]).
inline vreal lighting_texture(v3 p, __global const real *S, __global const int *I) {
    if (I[I_TEX_OCTAVES] == 0) return (vreal)1;
    real f = S[S_TEX_FREQ], s = S[S_TEX_STRENGTH];
    vreal n = fbm(p.x * f, p.y * f, p.z * f, I[I_TEX_OCTAVES], S[S_TEX_GAIN], (uint)I[I_TEX_SEED]);
    return 1 - s + s * (0.5f + 0.5f * n);
}

// Phong lighting at hit points p with normal n, seen along d (toward p).
inline v3 shade(v3 p, v3 n, v3 d, vreal t, vmask live, __global const real *P,
                __global const real *F, __global const real *S, __global const int *I, __global const real *lights) {
    v3 base = v3load(S + S_COLOR);
    vreal texture = lighting_texture(p, S, I);
    vreal occlusion = I[I_AO] ? ambient_occlusion(p, n, P, S) : (vreal)1;
    v3 colour = v3scale(base, S[S_AMBIENT] * texture * occlusion);
    // Secondary rays start off the surface so that they do not hit it at once.
    v3 start = v3fma(n, 2 * hit_tolerance(t, S), p);
    for (int k = 0; k < I[I_LIGHTS]; k++) {
        __global const real *light = lights + k * LIGHT_STRIDE;
        v3 light_xyz = v3load(light + 1);
        v3 rgb = v3load(light + 4);
        v3 l;
        vreal reach;
        if (light[0] == 0) {  // a direction toward the light
            l = v3normalize(light_xyz);
            reach = (vreal)S[S_MAX_DIST];
        } else {              // a point light
            v3 to_light = v3sub(light_xyz, p);
            reach = sqrt(v3dot(to_light, to_light));
            l = v3scale(to_light, 1 / fmax(reach, (vreal)1e-20f));
        }
        vreal facing = fmax(v3dot(n, l), (vreal)0);
        vmask lit = live & (facing > 0);
        if (!vany(lit)) continue;
        vreal seen = (I[I_SHADOWS] && light[7] != 0) ? light_visibility(start, l, reach, lit, hit_tolerance(t, S), P, F, S, I[I_SHADOWS] == 2,
                                                     I[I_MAX_STEPS])
                                  : (vreal)1;
        v3 half_way = v3normalize(v3sub(l, d));
        vreal spec = where(lit, vpow(vmax(v3dot(n, half_way), (vreal)0), S[S_SHININESS]),
                           (vreal)0);
        vreal strength = seen * texture;
        v3 diffuse = v3scale(base, S[S_DIFFUSE] * facing);
        v3 term = v3add(diffuse, v3make((vreal)S[S_SPECULAR] * spec, (vreal)S[S_SPECULAR] * spec,
                                        (vreal)S[S_SPECULAR] * spec));
        colour = v3add(colour, v3scale(v3mul(term, rgb), strength));
    }
    return colour;
}

// The 8-bit code of sRGB value c in [0, 1], rounded to nearest (even on a tie, as
// convert_uchar_sat_rte): adding 1.5 * 2^23 (2^52 in double) leaves no fraction
// bits.  For all lanes at once; the builtin is a call per pixel and channel.
#if SDF_DOUBLE
#define ROUNDING_SHIFT 0x1.8p52
#else
#define ROUNDING_SHIFT 0x1.8p23f
#endif
inline int16 srgb_byte(vreal c) {
    vreal v = vmin(vmax(c * 255, (vreal)0), (vreal)255);
    return VCONVERT((v + ROUNDING_SHIFT) - ROUNDING_SHIFT, int16);
}

inline vreal srgb_encode(vreal c) {
    c = vmin(vmax(c, (vreal)0), (vreal)1);
    return where(c <= 0.0031308f, 12.92f * c, 1.055f * vpow(c, 1 / 2.4f) - 0.055f);
}

// The unit direction of the camera ray through pixel-space position (px, py).
inline v3 ray_direction(vreal px, vreal py, __global const real *S, __global const int *I) {
    vreal ndc_x = 2 * px / I[I_WIDTH] - 1;
    vreal ndc_y = 1 - 2 * py / I[I_HEIGHT];
    return v3normalize(v3add(v3load(S + S_FORWARD), v3add(v3scale(v3load(S + S_RIGHT), ndc_x),
                                                          v3scale(v3load(S + S_UP), ndc_y))));
}

// The primary ray through pixel-space position (px, py) and its reflections.
// Returns the linear colour; the first hit's distance, normal and status go to
// *t_hit, *normal and *status.  The primary ray starts no nearer than t_free
// (cone_march: the tile's rays are free of surface up to there).
inline v3 radiance(vreal px, vreal py, vmask live, real t_free, __global const real *P,
                   __global const real *F, __global const real *S, __global const int *I,
                   __global const real *lights, vreal *t_hit, v3 *normal, int16 *status) {
    v3 o = v3load(S + S_ORIGIN);
    v3 d = ray_direction(px, py, S, I);
    v3 background = v3load(S + S_BACKGROUND);
    v3 colour = v3make(0, 0, 0);
    vreal weight = 1;
    real k = S[S_REFLECT];
    int bounces = I[I_BOUNCES];
    for (int bounce = 0; bounce <= bounces; bounce++) {
        vreal t0, t1;
        clip_to_box(o, d, S, &t0, &t1);
        clip_to_ball(o, d, S, &t0, &t1);
        if (bounce == 0) t0 = fmax(t0, (vreal)t_free);
        vmask hit, stuck, inside = (vmask)0;
        march_end end = trace(o, d, t0, t1, live, bounce == 0, P, F, S, I[I_MAX_STEPS], &hit, &stuck,
                              &inside);
        // Depth, normal, shadow rays and reflections all start from the refined point.
        vreal t = (I[I_REFINE] && vany(hit)) ? refine_hit(o, d, end, hit, t1, P, S) : end.t;
        v3 p = v3fma(d, t, o);
        v3 n = vany(hit) ? surface_normal(p, hit_tolerance(t, S), P) : v3make(0, 0, 0);
        if (bounce == 0) {
            *t_hit = t;
            *normal = n;
            *status = where(hit, (int16)ST_HIT, where(stuck, (int16)ST_OUT_OF_STEPS, (int16)ST_MISS))
                      | (inside & (int16)ST_STARTED_INSIDE);
        }
        vmask missed = live & ~hit;
        colour = v3add(colour, v3scale(background, where(missed, weight, (vreal)0)));
        if (!vany(hit)) break;
        // A surface keeps (1 - k) of what reaches it and reflects k, except at the
        // last bounce, which keeps everything.
        real keep = bounce < bounces ? 1 - k : 1;
        v3 c = shade(p, n, d, t, hit, P, F, S, I, lights);
        colour = v3add(colour, v3scale(c, where(hit, weight * keep, (vreal)0)));
        live = hit;
        weight *= k;
        if (bounce == bounces || k == 0) break;
        d = v3sub(d, v3scale(n, 2 * v3dot(d, n)));
        o = v3fma(n, 2 * hit_tolerance(t, S), p);
    }
    return colour;
}

__kernel void render(__global uchar *rgb, __global float *depth, __global float *normals,
                     __global uchar *status, __global const real *P, __global const real *S,
                     __global const int *I, __global const real *lights,
                     __global const real *F, __global const float *t_free) {
    int width = I[I_WIDTH], height = I[I_HEIGHT], n = I[I_SUPERSAMPLE];
    real t_tile = t_free[get_global_id(1) * ((width + TILE - 1) / TILE) + get_global_id(0)];
    int16 col = (int)get_global_id(0) * TILE + (LANE_INDEX % TILE);
    int16 row = (int)get_global_id(1) * TILE + (LANE_INDEX / TILE);
    vmask live = (col < width) & (row < height);
    vreal x = convert_vreal(col), y = convert_vreal(row);

    // The pixel-centre ray (s = -1) gives depth, normal and status.  With an odd
    // n it is also the middle sub-pixel, so it is not traced twice.  A single
    // call site keeps radiance() (and the scene inlined in it) built once.
    vreal t = 0;
    v3 nrm = v3make(0, 0, 0);
    int16 st = 0;
    v3 sum = v3make(0, 0, 0);
    for (int s = (n % 2 == 1) ? 0 : -1; s < n * n; s++) {
        real ox = s < 0 ? 0.5f : (s % n + 0.5f) / n;
        real oy = s < 0 ? 0.5f : (s / n + 0.5f) / n;
        vreal sample_t;
        v3 sample_n;
        int16 sample_st;
        v3 c = radiance(x + ox, y + oy, live, t_tile, P, F, S, I, lights, &sample_t, &sample_n, &sample_st);
        if (s >= 0) sum = v3add(sum, c);
        if (s < 0 || (n % 2 == 1 && s == (n * n) / 2)) {
            t = sample_t;
            nrm = sample_n;
            st = sample_st;
        }
    }
    sum = v3scale(sum, (vreal)(1.0f / (n * n)));

    vmask hit = (st & (int16)ST_HIT) != 0;
    float lanes_t[LANES], lanes_nx[LANES], lanes_ny[LANES], lanes_nz[LANES];
    int lanes_r[LANES], lanes_g[LANES], lanes_b[LANES];
    int lanes_st[LANES];
    vstore16(convert_float16(where(hit, t, (vreal)NAN)), 0, lanes_t);
    vstore16(convert_float16(where(hit, nrm.x, (vreal)NAN)), 0, lanes_nx);
    vstore16(convert_float16(where(hit, nrm.y, (vreal)NAN)), 0, lanes_ny);
    vstore16(convert_float16(where(hit, nrm.z, (vreal)NAN)), 0, lanes_nz);
    vstore16(srgb_byte(srgb_encode(sum.x)), 0, lanes_r);
    vstore16(srgb_byte(srgb_encode(sum.y)), 0, lanes_g);
    vstore16(srgb_byte(srgb_encode(sum.z)), 0, lanes_b);
    vstore16(st, 0, lanes_st);
    for (int l = 0; l < LANES; l++) {
        int c = get_global_id(0) * TILE + (l % TILE), r = get_global_id(1) * TILE + (l / TILE);
        if (c >= width || r >= height) continue;
        size_t px = (size_t)r * width + c;
        depth[px] = lanes_t[l];
        normals[3 * px] = lanes_nx[l];
        normals[3 * px + 1] = lanes_ny[l];
        normals[3 * px + 2] = lanes_nz[l];
        rgb[3 * px] = (uchar)lanes_r[l];
        rgb[3 * px + 1] = (uchar)lanes_g[l];
        rgb[3 * px + 2] = (uchar)lanes_b[l];
        status[px] = (uchar)lanes_st[l];
    }
}

// -- cone marching: a tile's rays share their first, empty steps ------------------------
#define CONE_STEPS 64

// One lane per TILE x TILE tile of pixels (a work-item: TILE x TILE tiles).  Every ray of the
// tile (every sub-pixel too) leaves the camera o within angle of the tile's centre
// ray c: at the same distance t its point is within t k of c(t), k the largest
// |d_corner - d_centre| (the chord between unit directions, padded).  A free ball
// of radius r around c(t) then holds a free ball of radius rho = r - t k around each
// ray's point at t, so stepping t by rho leaves every ray of the tile free of surface
// up to t.  The march starts at the camera (the rays may enter the scene's box
// before the centre ray does) and stops where the cone is too wide for the ball
// (rho < r / 4); t_free[tile] is where it stopped, 0 where it began inside the solid.
__kernel void cone_march(__global float *t_free, __global const real *P,
                         __global const real *F, __global const real *S,
                         __global const int *I) {
    int tiles_x = (I[I_WIDTH] + TILE - 1) / TILE, tiles_y = (I[I_HEIGHT] + TILE - 1) / TILE;
    int16 tx = (int)get_global_id(0) * TILE + (LANE_INDEX % TILE);
    int16 ty = (int)get_global_id(1) * TILE + (LANE_INDEX / TILE);
    vmask live = (tx < tiles_x) & (ty < tiles_y);
    vreal x0 = convert_vreal(tx * TILE), y0 = convert_vreal(ty * TILE);
    v3 o = v3load(S + S_ORIGIN);
    v3 c = ray_direction(x0 + TILE / 2, y0 + TILE / 2, S, I);
    vreal k = 0;
    for (int corner = 0; corner < 4; corner++) {
        v3 e = v3sub(ray_direction(x0 + TILE * (corner & 1), y0 + TILE * (corner >> 1), S, I), c);
        k = fmax(k, sqrt(v3dot(e, e)));
    }
    k = k * 1.02f + 1e-6f;  // the largest chord lies at a corner of the tile, to rounding
    vreal t = 0, t_end = S[S_MAX_DIST];
    vmask active = live;
    for (int i = 0; i < CONE_STEPS && vany(active); i++) {
        vreal dist = 0;
        vmask evaluated;
        vreal r = free_radius(v3fma(c, t, o), (vreal)0, active, (vmask)0, P, F, S, &dist,
                              &evaluated);
        vreal rho = r - t * k;
        active &= rho >= 0.25f * r & r > 0;
        t = where(active, t + rho, t);
        active &= t < t_end;
    }
    float lanes_t[LANES];
    vstore16(convert_float16(fmin(t, t_end)), 0, lanes_t);
    for (int l = 0; l < LANES; l++) {
        int x = get_global_id(0) * TILE + (l % TILE), y = get_global_id(1) * TILE + (l / TILE);
        if (x < tiles_x && y < tiles_y) t_free[y * tiles_x + x] = lanes_t[l];
    }
}
