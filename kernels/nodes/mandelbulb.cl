// Mandelbulb distance estimate 0.5 * log(r) * r / dr, with the bailout radius 2.
// An estimate, not a bound in the strict sense; see nodes.py for the measured
// Lipschitz factor.  Lanes that escaped keep their values (masks, no branches).
inline vreal sd_mandelbulb(vreal px, vreal py, vreal pz, real power, int iterations) {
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
