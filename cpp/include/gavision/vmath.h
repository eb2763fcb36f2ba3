// Branch-free elementary functions that GCC vectorises without -ffast-math (glibc's scalar
// sin / cos are opaque calls, so a loop that calls them runs one element at a time).
//
// sincos(x) for |x| <= kSinCosMax (about 8.2e5): Cody-Waite reduction x = n pi/2 + r with
// pi/2 split into three 33-bit pieces and a 53-bit tail (fdlibm's pio2_1 .. pio2_3t; n < 2^19
// keeps every product n * piece exact, TwoSum carries the rounding of each subtraction, so
// r + y holds the reduced argument to about 2^-100 absolute), then fdlibm's kernels on
// [-pi/4, pi/4] (FreeBSD k_sin.c / k_cos.c, Bruce Evans: sin error < 1 ulp with the tail y,
// the branch-free cos form), then the quadrant in double arithmetic (no integer lanes or
// mask logic, so the baseline SSE2 build vectorises too). Measured against glibc (numpy) <= 1 ulp
// (tests/test_native_rotor.py `test_sincos_ulp`). Outside the range (huge angles, inf, NaN)
// `sincos_in_range` is false and the caller recomputes that element with std::sin / std::cos.
// Contraction to FMA (the x86-64-v3 build) is harmless: every product n * piece is exact,
// and a fused kernel rounds no worse. No `#pragma GCC optimize` here: a function under a
// different optimize attribute is not inlined into its callers (and then not vectorised).
#pragma once
#include <cmath>

namespace gv {
namespace vmath {

constexpr double kSinCosMax = 524288.0 * 1.5707963267948966;  // |n| <= 2^19

// TwoSum: a + b = s + e exactly.
inline void two_sum(double a, double b, double& s, double& e) {
  s = a + b;
  const double bb = s - a;
  e = (a - (s - bb)) + (b - bb);
}

// Whether sincos(x) is accurate: |x| <= kSinCosMax (false for NaN; a quiet comparison).
inline bool sincos_in_range(double x) { return __builtin_islessequal(std::fabs(x), kSinCosMax); }

// sin and cos of x, to <= 1 ulp where sincos_in_range(x); unspecified (but no trap)
// elsewhere: callers recompute those elements with std::sin / std::cos in a scalar pass
// (a flag reduced inside the element loop stops the baseline build's vectoriser).
inline void sincos(double x, double& s, double& c) {
  constexpr double kInvPio2 = 6.36619772367581382433e-01;
  constexpr double kP1 = 1.57079632673412561417e+00;   // first 33 bits of pi/2
  constexpr double kP2 = 6.07710050630396597660e-11;   // next 33 bits
  constexpr double kP3 = 2.02226624871116645580e-21;   // next 33 bits
  constexpr double kP3t = 8.47842766036889956997e-32;  // pi/2 - (kP1 + kP2 + kP3)
  constexpr double kRound = 6755399441055744.0;        // 1.5 * 2^52: round to nearest
  const double xr = x;  // no clamp: a select to a constant lets GCC thread a branch
  const double n = (xr * kInvPio2 + kRound) - kRound;
  // r + y = x - n pi/2
  const double r1 = xr - n * kP1;  // exact (Sterbenz; n * kP1 exact)
  double h, l, h2, l2;
  two_sum(r1, -(n * kP2), h, l);
  two_sum(h, -(n * kP3), h2, l2);
  const double lo = (l + l2) - n * kP3t;
  const double r = h2 + lo;
  const double y = (h2 - r) + lo;
  // fdlibm kernels on |r| <= pi/4 (+ rounding), with the tail y
  constexpr double S1 = -1.66666666666666324348e-01, S2 = 8.33333333332248946124e-03,
                   S3 = -1.98412698298579493134e-04, S4 = 2.75573137070700676789e-06,
                   S5 = -2.50507602534068634195e-08, S6 = 1.58969099521155010221e-10;
  constexpr double C1 = 4.16666666666666019037e-02, C2 = -1.38888888888741095749e-03,
                   C3 = 2.48015872894767294178e-05, C4 = -2.75573143513906633035e-07,
                   C5 = 2.08757232129817482790e-09, C6 = -1.13596475577881948265e-11;
  const double z = r * r, w = z * z;
  const double ps = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
  const double v = z * r;
  const double sr = r - ((z * (0.5 * y - v * ps) - y) - v * S1);
  const double pc = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
  const double hz = 0.5 * z, wc = 1.0 - hz;
  const double cr = wc + (((1.0 - wc) - hz) + (z * pc - r * y));
  // quadrant q = n mod 4 = 2 b1 + b0 in {0, 1, 2, 3}, all in double arithmetic (exact; no
  // masks of mixed widths, which stop GCC's vectoriser): (sin, cos) = (S, C), (C, -S),
  // (-S, -C), (-C, S), i.e. sin = (1 - 2 b1) [b0 ? C : S], cos = (1 - 2 b0)(1 - 2 b1) [b0 ? S : C]
  const double q = n - 4.0 * (((n - 1.5) * 0.25 + kRound) - kRound);
  const double b1 = ((q - 1.5) * 0.25 + 0.5 + kRound) - kRound;
  const double b0 = q - 2.0 * b1;
  const double s0 = b0 * cr + (1.0 - b0) * sr, c0 = b0 * sr + (1.0 - b0) * cr;
  const double sg = 1.0 - 2.0 * b1;
  s = sg * s0;
  c = (sg * (1.0 - 2.0 * b0)) * c0;
}

// atan2(y, x) for finite y, x, branch-free (fdlibm s_atan.c / e_atan2.c, Sun Microsystems:
// |y / x| reduced into five intervals by one division (the interval's numerator and
// denominator are selected first), the odd polynomial of degree 23, atan of the interval's
// point added in two parts), within 2 ulp of glibc's; atan2(+-0, x) = +-0 (x > 0) or
// +-pi (x < 0 or -0). Not for inf / NaN arguments (the callers' inputs are validated).
inline double atan2(double y, double x) {
  constexpr double kAtanHi[4] = {4.63647609000806093515e-01, 7.85398163397448278999e-01,
                                 9.82793723247329054082e-01, 1.57079632679489655800e+00};
  constexpr double kAtanLo[4] = {2.26987774529616870924e-17, 3.06161699786838301793e-17,
                                 1.39033110312309984516e-17, 6.12323399573676603587e-17};
  constexpr double aT0 = 3.33333333333329318027e-01, aT1 = -1.99999999998764832476e-01,
                   aT2 = 1.42857142725034663711e-01, aT3 = -1.11111104054623557880e-01,
                   aT4 = 9.09088713343650656196e-02, aT5 = -7.69187620504482999495e-02,
                   aT6 = 6.66107313738753120669e-02, aT7 = -5.83357013379057348645e-02,
                   aT8 = 4.97687799461593236017e-02, aT9 = -3.65315727442169155270e-02,
                   aT10 = 1.62858201153657823623e-02;
  constexpr double kPi = 3.1415926535897931160e+00, kPiLo = 1.2246467991473531772e-16;
  const double ay = std::fabs(y), ax = std::fabs(x);
  const bool zero = ay == 0.0;
  const double a = ay / (zero ? 1.0 : ax);  // |y / x| (inf where x = 0)
  // interval: a < 7/16 (none), < 11/16 (0), < 19/16 (1), < 39/16 (2), else (3)
  const bool i0 = a >= 0.4375, i1 = a >= 0.6875, i2 = a >= 1.1875, i3 = a >= 2.4375;
  const double p = i3 ? -1.0 : i2 ? a - 1.5 : i1 ? a - 1.0 : i0 ? 2.0 * a - 1.0 : a;
  const double q = i3 ? a : i2 ? 1.0 + 1.5 * a : i1 ? a + 1.0 : i0 ? 2.0 + a : 1.0;
  const double hi = i3 ? kAtanHi[3] : i2 ? kAtanHi[2] : i1 ? kAtanHi[1] : kAtanHi[0];
  const double lo = i3 ? kAtanLo[3] : i2 ? kAtanLo[2] : i1 ? kAtanLo[1] : kAtanLo[0];
  const double t = p / q;
  const double z = t * t, w = z * z;
  const double s1 = z * (aT0 + w * (aT2 + w * (aT4 + w * (aT6 + w * (aT8 + w * aT10)))));
  const double s2 = w * (aT1 + w * (aT3 + w * (aT5 + w * (aT7 + w * aT9))));
  const double small = t - t * (s1 + s2);
  const double big = hi - ((t * (s1 + s2) - lo) - t);
  const double r = zero ? 0.0 : (i0 ? big : small);  // atan(|y / x|) in [0, pi / 2]
  const double m = std::copysign(1.0, x) < 0.0 ? kPi - (r - kPiLo) : r;  // signbit: not vectorised
  return std::copysign(m, y);
}

}  // namespace vmath
}  // namespace gv
