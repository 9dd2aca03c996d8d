// Inline stand-ins for a few OpenCL builtins, for the hottest loops (the sphere
// tracer, the Mandelbulb's iteration).  PoCL 3.0, the CPU device here, calls its
// builtins out of line, even select(), any() and sqrt(), and a call spills every
// live vector register to the stack: in a Mandelbulb render those calls took
// about a third of the time.  Operators (?:, comparisons, arithmetic) and clang's
// scalar builtins are inlined, and the vectorizer turns 16 scalar square roots
// into one vector instruction.  Pasted after the prelude into every scene's source
// (codegen.generate), so every node file and kernel may use it.
#ifndef INLINE_MATH_CL
#define INLINE_MATH_CL

// max and min where `a` may be NaN and `b` is not: both give b then, as fmax/fmin do.
inline vreal vmax(vreal a, vreal b) { return a > b ? a : b; }
inline vreal vmin(vreal a, vreal b) { return a < b ? a : b; }
inline vreal vabs(vreal a) { return a < 0 ? -a : a; }

#if defined(__clang__)  // clang's extensions (PoCL, most OpenCL compilers); else the builtins
// any(m) for a comparison's mask: the lanes or-ed in halves, 16 -> 1, then the sign bit.
inline int vany(vmask m) {
    __typeof__(m.lo) a = m.lo | m.hi;
    __typeof__(a.lo) b = a.lo | a.hi;
    __typeof__(b.lo) c = b.lo | b.hi;
    return (c.x | c.y) < 0;
}

#if SDF_DOUBLE
#define SQRT_LANE __builtin_sqrt
#else
#define SQRT_LANE __builtin_sqrtf
#endif
// The IEEE square root (as sqrt()), lane by lane: the 16 scalar builtins become one
// vector instruction.
inline vreal vsqrt(vreal x) {
    return (vreal)(SQRT_LANE(x.s0), SQRT_LANE(x.s1), SQRT_LANE(x.s2), SQRT_LANE(x.s3),
                   SQRT_LANE(x.s4), SQRT_LANE(x.s5), SQRT_LANE(x.s6), SQRT_LANE(x.s7),
                   SQRT_LANE(x.s8), SQRT_LANE(x.s9), SQRT_LANE(x.sa), SQRT_LANE(x.sb),
                   SQRT_LANE(x.sc), SQRT_LANE(x.sd), SQRT_LANE(x.se), SQRT_LANE(x.sf));
}
#undef SQRT_LANE

// Lane-wise conversion, toward zero (as convert_int16 and the like).
#define VCONVERT(v, type) __builtin_convertvector(v, type)
#else
inline int vany(vmask m) { return any(m); }
inline vreal vsqrt(vreal x) { return sqrt(x); }
#define VCONVERT(v, type) convert_##type(v)
#endif

// floor(x) and its whole number (as floor() and convert_int16(floor(x))) for
// |x| < 2^31, without a call: the conversion truncates toward zero, one less where
// that landed above x.
inline vreal vfloor_whole(vreal x, int16 *whole) {
    int16 i = VCONVERT(x, int16);
    vreal f = VCONVERT(i, vreal);
    vmask above = f > x;
    *whole = i + VCONVERT(above, int16);  // -1 where set
    return above ? f - 1 : f;
}

// mix(a, b, t) = a + (b - a) t, as OpenCL defines it.
inline vreal vmix(vreal a, vreal b, vreal t) { return a + (b - a) * t; }

inline vreal vlength3(vreal x, vreal y, vreal z) { return vsqrt(x * x + y * y + z * z); }
inline vreal vlength2(vreal x, vreal y) { return vsqrt(x * x + y * y); }

// GLSL-style mod (floors).  OpenCL's fmod truncates toward zero, which is wrong
// for negative coordinates and slow.
inline vreal vmod(vreal x, real y) {
    int16 whole;
    return x - y * vfloor_whole(x / y, &whole);
}

#if SDF_DOUBLE
// Double precision is for references and checks: the builtins, at full accuracy.
inline vreal vlog(vreal x) { return log(x); }
inline vreal vpow(vreal x, real y) { return pow(x, (vreal)y); }
#else
// ln x for finite x >= 2^-126 (Cephes logf, within 2 ulp): x = m 2^e, m in [sqrt(1/2), sqrt(2)).
inline vreal vlog(vreal x) {
    int16 bits = as_int16(x);
    int16 e = ((bits >> 23) & 0xff) - 126;
    vreal m = as_float16((bits & 0x007fffff) | 0x3f000000);  // in [1/2, 1)
    int16 low = m < 0.70710678f;  // -1 where set
    e += low;
    m = (low ? m + m : m) - 1;
    vreal z = m * m;
    vreal y = 7.0376836292e-2f;
    y = y * m - 1.1514610310e-1f;
    y = y * m + 1.1676998740e-1f;
    y = y * m - 1.2420140846e-1f;
    y = y * m + 1.4249322787e-1f;
    y = y * m - 1.6668057665e-1f;
    y = y * m + 2.0000714765e-1f;
    y = y * m - 2.4999993993e-1f;
    y = y * m + 3.3333331174e-1f;
    vreal fe = VCONVERT(e, float16);
    y = y * m * z - 2.12194440e-4f * fe - 0.5f * z;
    return m + y + 0.693359375f * fe;
}

// 2^x, x clamped to [-126, 126] (Cephes exp2f, within 2 ulp): 2^n (1 + p(f)), |f| <= 1/2.
inline vreal vexp2(vreal x) {
    x = vmin(vmax(x, (vreal)-126), (vreal)126);
    int16 n = VCONVERT(x + 128.5f, int16) - 128;  // round to nearest: x + 128.5 > 0
    vreal f = x - VCONVERT(n, float16);
    vreal p = 1.535336188319500e-4f;
    p = p * f + 1.339887440266574e-3f;
    p = p * f + 9.618437357674640e-3f;
    p = p * f + 5.550332471162809e-2f;
    p = p * f + 2.402264791363012e-1f;
    p = p * f + 6.931472028550421e-1f;
    return (1 + p * f) * as_float16((n + 127) << 23);
}

// x^y for x >= 0, y > 0 (lighting: sRGB, highlights); x below 2^-126 gives 0, and a
// power below 2^-126 gives 2^-126 (vexp2's clamp), which no 8-bit colour resolves.
inline vreal vpow(vreal x, real y) {
    vreal r = vexp2(y * 1.44269504f * vlog(vmax(x, (vreal)1.2e-38f)));
    return x < 1.2e-38f ? (vreal)0 : r;
}
#endif

#endif
