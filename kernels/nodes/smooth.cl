// Polynomial smooth minimum (Quilez).  Its partial derivatives are >= 0 and sum
// to 1, so the result is Lipschitz with the larger of the two inputs' bounds.
inline vreal smooth_min(vreal a, vreal b, real k) {
    vreal h = fmax(k - fabs(a - b), 0) / k;
    return fmin(a, b) - h * h * k * (real)0.25;
}

inline vreal smooth_max(vreal a, vreal b, real k) {
    return -smooth_min(-a, -b, k);
}
