// Mandelbulb distance estimate 0.5 * log(r) * r / dr, with the bailout radius 2.
// An estimate, not a bound in the strict sense; see nodes.py for the measured
// Lipschitz factor.  Lanes that escaped keep their values (masks, no branches).
// The whole-power form is the hottest code of a Mandelbulb render: it is written
// with inline_math.cl's operators (?:, lengths by vsqrt, vany, vlog), no builtin calls.

// (c + i s)^n for a whole n >= 1, by repeated squaring: cos and sin of n times
// the angle whose cosine and sine are c and s.  (n = 8: three squarings.)
inline void angle_times(vreal *c, vreal *s, int n) {
    vreal bc = *c, bs = *s;
    for (; (n & 1) == 0; n >>= 1) {  // the low zero bits: squarings only
        vreal t = bc * bc - bs * bs;
        bs = 2 * bc * bs;
        bc = t;
    }
    vreal rc = bc, rs = bs;
    for (n >>= 1; n > 0; n >>= 1) {
        vreal t = bc * bc - bs * bs;
        bs = 2 * bc * bs;
        bc = t;
        if (n & 1) {
            t = rc * bc - rs * bs;
            rs = rc * bs + rs * bc;
            rc = t;
        }
    }
    *c = rc;
    *s = rs;
}

// x^n for a whole n >= 0.
inline vreal whole_power(vreal x, int n) {
    vreal r = 1;
    for (; n > 0; n >>= 1) {
        if (n & 1) r *= x;
        x *= x;
    }
    return r;
}

// One iteration z -> z^power + c in spherical form, for a whole power: the
// angles' cosines and sines come from the coordinates and are multiplied up
// by angle_times(), with no acos, atan2, pow, sin or cos (several times faster
// than the trigonometric form below, and the same function to rounding:
// theta = acos(z / r) has sin(theta) = |(x, y)| / r >= 0, and
// phi = atan2(y, x) has (cos, sin) = (x, y) / |(x, y)|, or (1, 0) at x = y = 0).
// theta's pair is not divided by r: (z + i |(x, y)|)^n = r^n (cos + i sin)(n theta)
// is the new z and the new distance from the axis at once.
inline vreal sd_mandelbulb_whole(vreal px, vreal py, vreal pz, int power, int iterations) {
    vreal x = px, y = py, z = pz;
    vreal dr = 1;
    vreal r = vlength3(x, y, z);
    for (int i = 0; i < iterations; i++) {
        vmask active = r <= 2;
        if (!vany(active)) break;
        vreal rho = vlength2(x, y);
        vmask axis = rho > 0;
        vreal inv_rho = 1 / rho;
        vreal cp = axis ? x * inv_rho : (vreal)1, sp = axis ? y * inv_rho : (vreal)0;
        vreal zc = z, zs = rho;
        angle_times(&zc, &zs, power);
        angle_times(&cp, &sp, power);
        vreal rp = whole_power(r, power - 1);
        dr = active ? rp * power * dr + 1 : dr;
        x = active ? zs * cp + px : x;
        y = active ? zs * sp + py : y;
        z = active ? zc + pz : z;
        r = vlength3(x, y, z);
    }
    vreal rs = vmax(r, (vreal)(real)1e-20);
    return (real)0.5 * vlog(rs) * rs / dr;
}

inline vreal sd_mandelbulb(vreal px, vreal py, vreal pz, real power, int iterations) {
    // (a cast, not floor(): a builtin call on every evaluation)
    if (power == (real)(int)power) return sd_mandelbulb_whole(px, py, pz, (int)power, iterations);
    vreal x = px, y = py, z = pz;
    vreal dr = 1;
    vreal r = vlength3(x, y, z);
    for (int i = 0; i < iterations; i++) {
        vmask active = r <= 2;
        if (!any(active)) break;
        // r is clamped away from 0: the origin is inside, not NaN.
        vreal rs = fmax(r, (real)1e-20);
        vreal theta = acos(clamp(z / rs, (real)-1, (real)1)) * power;
        vreal phi = atan2(y, x) * power;
        vreal rp = pow(rs, power - 1);
        vreal new_dr = rp * power * dr + 1;
        vreal zr = rp * rs;
        vreal st = sin(theta);
        vreal nx = zr * st * cos(phi) + px;
        vreal ny = zr * st * sin(phi) + py;
        vreal nz = zr * cos(theta) + pz;
        x = where(active, nx, x);
        y = where(active, ny, y);
        z = where(active, nz, z);
        dr = where(active, new_dr, dr);
        r = vlength3(x, y, z);
    }
    vreal rs = fmax(r, (real)1e-20);
    return (real)0.5 * log(rs) * rs / dr;
}
