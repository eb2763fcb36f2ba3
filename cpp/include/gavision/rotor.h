// Rotors of Cl(3,0): even elements psi = s + b23 e23 + b31 e31 + b12 e12 stored as
// (s, b23, b31, b12). With v = (b23, b31, b12), psi = s + I v, and the Hamilton quaternion
// of the same rotation matrix is q = (s, -v) (docs/conventions.md). A unit rotor R
// rotates a vector by the sandwich a -> R a R~.
//
// Every function mirrors the component kernel of the same name in gavision/_kernels.py and
// gavision/rotor.py (same formulas, same operation order where that is cheap), so the
// native and the reference paths agree to rounding; the parity tests pin them to 1e-12.
#pragma once
#include <cmath>
#include <cstdint>

#include "gavision/vmath.h"

// No fused multiply-add contraction here (GCC contracts a * b + c by default on the
// AVX2/FMA build): the rotor ops then round exactly like the reference formulas and like
// each other on the baseline and x86-64-v3 builds. A translation unit compiled with
// -ffp-contract=off says so with GV_FP_CONTRACT_OFF (CMakeLists.txt: cpp/bind/rotor.cpp)
// and gets these functions without the pragma: GCC does not inline a function whose
// optimize attributes differ from its caller's, so under the pragma every rotor op in a
// batch loop was an out-of-line call and no loop vectorised.
#if defined(__GNUC__) && !defined(__clang__) && !defined(GV_FP_CONTRACT_OFF)
#define GV_ROTOR_PRAGMA 1
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
#endif

namespace gv {
namespace rotor {

constexpr double kPi = 3.14159265358979323846;

// Even product (w1 + I v1)(w2 + I v2) = (w1 w2 - v1.v2) + I (w1 v2 + w2 v1 - v1 x v2).
inline void mul(const double* a, const double* b, double* o) {
  const double w1 = a[0], x1 = a[1], y1 = a[2], z1 = a[3];
  const double w2 = b[0], x2 = b[1], y2 = b[2], z2 = b[3];
  const double r0 = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2;
  const double r1 = w1 * x2 + w2 * x1 - (y1 * z2 - z1 * y2);
  const double r2 = w1 * y2 + w2 * y1 - (z1 * x2 - x1 * z2);
  const double r3 = w1 * z2 + w2 * z1 - (x1 * y2 - y1 * x2);
  o[0] = r0, o[1] = r1, o[2] = r2, o[3] = r3;
}

// c / |c| where | |c|^2 - 1 | > 8 eps (gavision.rotor._unit_components: components unit to
// rounding pass unchanged, so exact values survive).
inline void renormalise(double* c) {
  const double n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3];
  if (std::fabs(n2 - 1.0) > 8.0 * 2.220446049250313e-16 && n2 > 0) {
    const double inv = 1.0 / std::sqrt(n2);
    for (int k = 0; k < 4; ++k) c[k] *= inv;
  }
}

// R v R~ (R~ v R if inverse) for unit R: v + w t + u x t with u = -b, t = 2 u x v.
inline void apply(const double* r, const double* v, double* o, bool inverse = false) {
  const double w = r[0];
  double b1 = r[1], b2 = r[2], b3 = r[3];
  if (inverse) b1 = -b1, b2 = -b2, b3 = -b3;
  const double v1 = v[0], v2 = v[1], v3 = v[2];
  const double t1 = 2.0 * (b3 * v2 - b2 * v3);
  const double t2 = 2.0 * (b1 * v3 - b3 * v1);
  const double t3 = 2.0 * (b2 * v1 - b1 * v2);
  o[0] = v1 + w * t1 - (b2 * t3 - b3 * t2);
  o[1] = v2 + w * t2 - (b3 * t1 - b1 * t3);
  o[2] = v3 + w * t3 - (b1 * t2 - b2 * t1);
}

// Rotation matrix (row-major) of R / |R| (normalise) or of the unit-rotor sandwich formula.
inline void to_matrix(const double* r, double* m, bool normalise = true) {
  const double w = r[0], b1 = r[1], b2 = r[2], b3 = r[3];
  double x, y, z;
  if (normalise) {
    const double sc = 2.0 / (w * w + b1 * b1 + b2 * b2 + b3 * b3);
    x = b1 * sc, y = b2 * sc, z = b3 * sc;
  } else {
    x = b1 * 2.0, y = b2 * 2.0, z = b3 * 2.0;
  }
  const double xx = b1 * x, yy = b2 * y, zz = b3 * z;
  const double xy = b1 * y, xz = b1 * z, yz = b2 * z;
  const double wx = w * x, wy = w * y, wz = w * z;
  m[0] = 1.0 - (yy + zz), m[1] = xy + wz, m[2] = xz - wy;
  m[3] = xy - wz, m[4] = 1.0 - (xx + zz), m[5] = yz + wx;
  m[6] = xz + wy, m[7] = yz - wx, m[8] = 1.0 - (xx + yy);
}

// Rotation matrix (row-major) of a unit rotor in the homogeneous form of scipy's as_matrix
// (w^2 + b1^2 - b2^2 - b3^2 on the diagonal): no division (Rotor.as_matrix, whose
// components are unit to 8 eps, so this equals to_matrix(r, m, true) to rounding; the
// division doubled the kernel's cost in cache and cost 25 % at 10^6 rotors), and the
// diagonal cancels exactly where two squares are equal (a quarter turn about a basis axis
// gives exact zeros, as scipy's does).
inline void to_matrix_unit(const double* r, double* m) {
  const double w = r[0], b1 = r[1], b2 = r[2], b3 = r[3];
  const double x = b1 * 2.0, y = b2 * 2.0, z = b3 * 2.0;
  const double ww = w * w, s1 = b1 * b1, s2 = b2 * b2, s3 = b3 * b3;
  const double xy = b1 * y, xz = b1 * z, yz = b2 * z;
  const double wx = w * x, wy = w * y, wz = w * z;
  m[0] = (ww + s1) - (s2 + s3), m[1] = xy + wz, m[2] = xz - wy;
  m[3] = xy - wz, m[4] = (ww + s2) - (s1 + s3), m[5] = yz + wx;
  m[6] = xz + wy, m[7] = yz - wx, m[8] = (ww + s3) - (s1 + s2);
}

// Shepperd's method: the candidate 4 q_k q with the largest |q_k| (first on ties), unit,
// scalar part >= 0. This is psi_X = X + b_k X a^k for X in {1, e23, e31, e12} in GA form.
inline void shepperd(const double* m, double* o) {
  const double m00 = m[0], m01 = m[1], m02 = m[2], m10 = m[3], m11 = m[4], m12 = m[5],
               m20 = m[6], m21 = m[7], m22 = m[8];
  const double tr = m00 + m11 + m22;
  const double c[4][4] = {
      {1.0 + tr, m21 - m12, m02 - m20, m10 - m01},
      {m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20},
      {m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21},
      {m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22},
  };
  int k = 0;
  double best = c[0][0];
  for (int j = 1; j < 4; ++j)
    if (c[j][j] > best) best = c[j][j], k = j;
  const double w = c[k][0], x = c[k][1], y = c[k][2], z = c[k][3];
  double f = 1.0 / std::sqrt(w * w + x * x + y * y + z * z);
  if (w < 0) f = -f;
  o[0] = w * f, o[1] = -x * f, o[2] = -y * f, o[3] = -z * f;
}

inline double det3(const double* m) {
  return m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
         m[2] * (m[3] * m[7] - m[4] * m[6]);
}

// scipy 1.17's orthogonality test isclose(M M^T, I) as gavision.rotor._k_matrix_checks.
inline bool is_orthogonal(const double* m, bool f32) {
  auto dot = [&](int i, int j) { return m[3 * i] * m[3 * j] + m[3 * i + 1] * m[3 * j + 1] + m[3 * i + 2] * m[3 * j + 2]; };
  const double off_tol = f32 ? 1e-6 : 1e-12, diag_tol = off_tol + 1e-5;
  return std::fabs(dot(0, 0) - 1.0) <= diag_tol && std::fabs(dot(1, 1) - 1.0) <= diag_tol &&
         std::fabs(dot(2, 2) - 1.0) <= diag_tol && std::fabs(dot(0, 1)) <= off_tol &&
         std::fabs(dot(0, 2)) <= off_tol && std::fabs(dot(1, 2)) <= off_tol;
}

// One Newton polar step (M + M^-T) / 2 (rounding-only change for an orthogonal M), then
// Shepperd; `d` is det M.
inline void from_matrix_step(const double* m, double d, double* o) {
  const double m00 = m[0], m01 = m[1], m02 = m[2], m10 = m[3], m11 = m[4], m12 = m[5],
               m20 = m[6], m21 = m[7], m22 = m[8];
  const double c00 = m11 * m22 - m12 * m21, c01 = m12 * m20 - m10 * m22, c02 = m10 * m21 - m11 * m20;
  const double c10 = m21 * m02 - m22 * m01, c11 = m22 * m00 - m20 * m02, c12 = m20 * m01 - m21 * m00;
  const double c20 = m01 * m12 - m02 * m11, c21 = m02 * m10 - m00 * m12, c22 = m00 * m11 - m01 * m10;
  const double h = 0.5 / d;
  const double p[9] = {0.5 * m00 + h * c00, 0.5 * m01 + h * c01, 0.5 * m02 + h * c02,
                       0.5 * m10 + h * c10, 0.5 * m11 + h * c11, 0.5 * m12 + h * c12,
                       0.5 * m20 + h * c20, 0.5 * m21 + h * c21, 0.5 * m22 + h * c22};
  shepperd(p, o);
}

// Orthogonal polar factor of M (det M > 0) by 12 scaled Newton steps (Higham 1986); with
// stop >= 0, fewer: the steps end once one changes no entry by more than stop.
inline void polar(const double* m_in, double* m, double stop = -1.0) {
  for (int i = 0; i < 9; ++i) m[i] = m_in[i];
  for (int it = 0; it < 12; ++it) {
    const double m00 = m[0], m01 = m[1], m02 = m[2], m10 = m[3], m11 = m[4], m12 = m[5],
                 m20 = m[6], m21 = m[7], m22 = m[8];
    const double cof[9] = {m11 * m22 - m12 * m21, m12 * m20 - m10 * m22, m10 * m21 - m11 * m20,
                           m21 * m02 - m22 * m01, m22 * m00 - m20 * m02, m20 * m01 - m21 * m00,
                           m01 * m12 - m02 * m11, m02 * m10 - m00 * m12, m00 * m11 - m01 * m10};
    const double det = m00 * cof[0] + m01 * cof[1] + m02 * cof[2];
    double inv_t[9], nm = 0.0, ni = 0.0;
    for (int k = 0; k < 9; ++k) {
      inv_t[k] = cof[k] / det;
      nm += m[k] * m[k];
      ni += inv_t[k] * inv_t[k];
    }
    const double g = std::sqrt(std::sqrt(ni / nm));
    const double hg = 0.5 * g, hi = 0.5 / g;
    double change = 0.0;
    for (int k = 0; k < 9; ++k) {
      const double nv = hg * m[k] + hi * inv_t[k];
      change = std::fmax(change, std::fabs(nv - m[k]));
      m[k] = nv;
    }
    if (stop >= 0.0 && !(change > stop)) break;
  }
}

// Rotor of a rotation matrix (scipy from_matrix semantics: non-orthogonal matrices are
// first projected to their polar factor). Returns det M (the caller rejects det <= 0).
inline double from_matrix(const double* m, double* o, bool f32 = false) {
  const double d = det3(m);
  if (d > 0 && !is_orthogonal(m, f32)) {
    double p[9];
    polar(m, p);
    from_matrix_step(p, det3(p), o);
  } else {
    from_matrix_step(m, d, o);
  }
  return d;
}

// scipy's canonical sign: w >= 0, ties broken by the first non-zero of q = (s, -b) > 0.
inline void canonical(const double* c, double* o) {
  const double s = c[0], b1 = c[1], b2 = c[2], b3 = c[3];
  const bool neg = (s < 0) || (s == 0 && (b1 > 0 || (b1 == 0 && (b2 > 0 || (b2 == 0 && b3 > 0)))));
  const double f = neg ? -1.0 : 1.0;
  o[0] = f * s, o[1] = f * b1, o[2] = f * b2, o[3] = f * b3;
}

// exp(I w) = cos|w| + I w sin|w| / |w| for w = scale * v, given t2 = |w|^2, t = |w| and
// (c, sn) = (cos t, sin t). Below |w|^2 = 1e-8 the Taylor series (relative error
// < |w|^6 / 5040 < 1e-27) replaces sin t / t, exact at 0. Branch-free (selects).
inline void exp_finish(const double* v, double t2, double t, double c, double sn, double scale,
                       double* o) {
  const bool small = t2 < 1e-8;
  // both branches evaluated, then selected (a select of values GCC if-converts; an
  // operation inside one arm it may not speculate)
  const double ct = 1.0 - t2 * (0.5 - t2 * (1.0 / 24.0));
  const double st = 1.0 - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0));
  const double q = sn / (t > 0.0 ? t : 1.0);
  const double cs = small ? ct : c;
  const double sinc = (small ? st : q) * scale;
  o[0] = cs, o[1] = v[0] * sinc, o[2] = v[1] * sinc, o[3] = v[2] * sinc;
}

inline double exp_t2(const double* v, double scale) {
  return (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * (scale * scale);
}

// exp(I scale v) of one bivector with the library's sin / cos (exact argument reduction
// at any magnitude).
inline void exp(const double* v, double* o, double scale = 1.0) {
  const double t2 = exp_t2(v, scale), t = std::sqrt(t2);
  exp_finish(v, t2, t, std::cos(t), std::sin(t), scale, o);
}

// One block of exp_rows in double: y (m, 4) from x (m, 3), t = |scale x| into tb. The
// loop vectorises (gv::vmath::sincos; with -fno-trapping-math, see CMakeLists.txt).
inline void exp_block(const double* x, double* y, double* tb, std::int64_t m, double scale) {
  const double sc2 = scale * scale;
  for (std::int64_t j = 0; j < m; ++j) {
    const double v[3] = {x[3 * j], x[3 * j + 1], x[3 * j + 2]};
    const double t2 = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * sc2;  // = exp_t2
    const double t = std::sqrt(t2);
    double c, sn;
    vmath::sincos(t, sn, c);
    exp_finish(v, t2, t, c, sn, scale, y + 4 * j);
    tb[j] = t;
  }
}

// exp over rows: out (n, 4) from in (n, 3) (T float or double, computed in double) by
// blocks of exp_block (float blocks converted to double first: a mixed-width loop does not
// vectorise); the rare elements outside the polynomial's range (t > 8.2e5, inf, NaN) are
// redone by exp() in a scalar pass. Returns the number of rows whose t is not finite (NaN
// or inf input, |scale v|^2 overflowing).
template <class T>
std::int64_t exp_rows(const T* in, T* out, std::int64_t n, double scale) {
  constexpr std::int64_t kBlock = 256;
  constexpr bool kDouble = sizeof(T) == sizeof(double);
  double tb[kBlock], xb[kDouble ? 1 : 3 * kBlock], yb[kDouble ? 1 : 4 * kBlock];
  std::int64_t bad = 0;
  for (std::int64_t b0 = 0; b0 < n; b0 += kBlock) {
    const std::int64_t m = n - b0 < kBlock ? n - b0 : kBlock;
    const T* x = in + 3 * b0;
    T* y = out + 4 * b0;
    if constexpr (kDouble) {
      exp_block(x, y, tb, m, scale);
    } else {
      for (std::int64_t j = 0; j < 3 * m; ++j) xb[j] = double(x[j]);
      exp_block(xb, yb, tb, m, scale);
      for (std::int64_t j = 0; j < 4 * m; ++j) y[j] = T(yb[j]);
    }
    for (std::int64_t j = 0; j < m; ++j) {
      if (vmath::sincos_in_range(tb[j])) continue;
      const double v[3] = {double(x[3 * j]), double(x[3 * j + 1]), double(x[3 * j + 2])};
      double o[4];
      exp(v, o, scale);
      bad += std::isfinite(tb[j]) ? 0 : 1;
      for (int k = 0; k < 4; ++k) y[4 * j + k] = T(o[k]);
    }
  }
  return bad;
}

// Principal log of unit components times scale: phi u with c = cos phi + I u sin phi,
// phi = atan2(|b|, s) in [0, pi]; (0, 0, pi scale) at c = -1 exactly.
inline void log(const double* c, double* o, double scale = 1.0) {
  const double s = c[0], b1 = c[1], b2 = c[2], b3 = c[3];
  const double n2 = b1 * b1 + b2 * b2 + b3 * b3;
  const double n = std::sqrt(n2 + 1e-300);  // as the reference: atan2(n, s)/n -> 1/s at 0
  double f = vmath::atan2(n, s) / n;  // vectorisable, <= 2 ulp of std::atan2
  if (scale != 1.0) f = f * scale;
  o[0] = b1 * f, o[1] = b2 * f;
  o[2] = (n2 == 0 && s < 0) ? kPi * scale : b3 * f;
}

// Rotation vector theta n (theta in [0, pi]) of a unit rotor: -2 log(canonical(R)).
inline void as_rotvec(const double* c, double* o, double scale = -2.0) {
  double k[4];
  canonical(c, k);
  log(k, o, scale);
}

inline double magnitude(const double* c) {
  const double n2 = c[1] * c[1] + c[2] * c[2] + c[3] * c[3];
  return 2.0 * vmath::atan2(n2 > 0 ? std::sqrt(n2) : 0.0, std::fabs(c[0]));
}

// Hamilton quaternion (xyzw, or wxyz if scalar_first) -> unit rotor; returns |q|^2.
inline double from_quat(const double* q, double* o, bool scalar_first) {
  const double w = scalar_first ? q[0] : q[3];
  const double x = scalar_first ? q[1] : q[0];
  const double y = scalar_first ? q[2] : q[1];
  const double z = scalar_first ? q[3] : q[2];
  const double n2 = w * w + x * x + y * y + z * z;
  const double inv = 1.0 / std::sqrt(n2), m = -inv;
  o[0] = w * inv, o[1] = x * m, o[2] = y * m, o[3] = z * m;
  return n2;
}

inline void as_quat(const double* c, double* o, bool canon, bool scalar_first) {
  double k[4] = {c[0], c[1], c[2], c[3]};
  if (canon) canonical(c, k);
  if (scalar_first) {
    o[0] = k[0], o[1] = -k[1], o[2] = -k[2], o[3] = -k[3];
  } else {
    o[0] = -k[1], o[1] = -k[2], o[2] = -k[3], o[3] = k[0];
  }
}

// Rotation by `angle` about basis axis `axis` (0, 1, 2): exp(-angle I e_axis / 2).
inline void elementary(int axis, double angle, double* o) {
  const double h = angle * 0.5;
  o[0] = std::cos(h), o[1] = 0.0, o[2] = 0.0, o[3] = 0.0;
  o[1 + axis] = -std::sin(h);
}

// Euler angles -> rotor (scipy from_euler): extrinsic R = E_n ... E_1, intrinsic E_1 ... E_n.
inline void from_euler(const double* a, const int* axes, int n, bool intrinsic, double scale,
                       double* o) {
  double r[4], e[4];
  elementary(axes[0], a[0] * scale, r);
  for (int t = 1; t < n; ++t) {
    elementary(axes[t], a[t] * scale, e);
    if (intrinsic)
      mul(r, e, r);
    else
      mul(e, r, r);
  }
  o[0] = r[0], o[1] = r[1], o[2] = r[2], o[3] = r[3];
}

// numpy's floor remainder (np.remainder) for a positive divisor.
inline double floor_mod(double x, double m) {
  double r = std::fmod(x, m);
  if (r != 0.0) {
    if (r < 0) r += m;
  } else {
    r = 0.0;  // +0 (copysign(0, m))
  }
  return r;
}

// Rotor -> Euler angles (Bernardes & Viollet 2022, as scipy 1.17 and gavision's _k_euler).
// Returns false at gimbal lock (third angle set to zero).
inline bool as_euler(const double* c, const int* axes, bool intrinsic, double scale, double* out) {
  const double q[4] = {-c[1], -c[2], -c[3], c[0]};  // Hamilton x, y, z, w
  const bool extrinsic = !intrinsic;
  int i = extrinsic ? axes[0] : axes[2], j = axes[1], k = extrinsic ? axes[2] : axes[0];
  const bool symmetric = i == k;
  if (symmetric) k = 3 - i - j;
  const double sign = double((i - j) * (j - k) * (k - i) / 2);
  const double qw = q[3];
  double a, b, cc, d;
  if (symmetric) {
    a = qw, b = q[i], cc = q[j], d = q[k] * sign;
  } else {
    a = qw - q[j], b = q[i] + q[k] * sign, cc = q[j] + qw, d = q[k] * sign - q[i];
  }
  const double eps = 1e-7;
  const double half_sum = std::atan2(b, a);
  const double half_diff = std::atan2(d, cc);
  const double theta = 2.0 * std::atan2(std::sqrt(cc * cc + d * d), std::sqrt(a * a + b * b));
  const bool case1 = std::fabs(theta) <= eps;
  const bool case2 = std::fabs(theta - kPi) <= eps;
  const bool case0 = !(case1 || case2);
  const double a0 = case1 ? 2.0 * half_sum : 2.0 * half_diff * (extrinsic ? -1.0 : 1.0);
  const int first = extrinsic ? 0 : 2, third = extrinsic ? 2 : 0;
  double ang[3] = {a0, theta, 0.0};
  if (case0) ang[first] = half_sum - half_diff;
  double a3 = case0 ? half_sum + half_diff : ang[third];
  if (!symmetric) {
    a3 = a3 * sign;
    ang[1] = ang[1] - kPi / 2;
  }
  ang[third] = a3;
  for (int t = 0; t < 3; ++t) {
    double x = floor_mod(ang[t] + kPi, 2 * kPi) - kPi;
    out[t] = scale != 1.0 ? x * scale : x;
  }
  return case0;
}

// q**t for a unit q with scalar >= 0 (gavision.interpolate._rotor_pow, series near 0).
inline void pow_aligned(const double* q, double t, double* o) {
  const double w = q[0];
  const double s2 = q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
  const bool small = s2 < 1e-8;
  double ratio;
  if (small) {
    const double x2 = s2 / (w * w);
    ratio = (((-1.0 / 7.0) * x2 + 1.0 / 5.0) * x2 + (-1.0 / 3.0)) * x2 + 1.0;
    ratio = ratio / w;
  } else {
    const double s = std::sqrt(s2);
    ratio = std::atan2(s, w) / s;
  }
  const double s = s2 > 0 ? std::sqrt(s2) : 0.0;
  const double y = t * ratio * s;
  const double y2 = t * t * ratio * ratio * s2;
  double sinc, cs;
  if (y2 < 1e-6) {
    sinc = (((-1.0 / 5040.0) * y2 + 1.0 / 120.0) * y2 + (-1.0 / 6.0)) * y2 + 1.0;
    cs = (((-1.0 / 720.0) * y2 + 1.0 / 24.0) * y2 + (-0.5)) * y2 + 1.0;
  } else {
    sinc = std::sin(y) / y;
    cs = std::cos(y);
  }
  const double f = t * ratio * sinc;
  o[0] = cs, o[1] = q[1] * f, o[2] = q[2] * f, o[3] = q[3] * f;
}

// Spherical linear interpolation R0 (R~0 R1)^t along the shortest arc.
inline void slerp(const double* r0, const double* r1, double t, double* o) {
  const double rev[4] = {r0[0], -r0[1], -r0[2], -r0[3]};
  double rel[4], q[4], p[4];
  mul(rev, r1, rel);
  canonical(rel, q);
  pow_aligned(q, t, p);
  mul(r0, p, o);
}

}  // namespace rotor
}  // namespace gv

#ifdef GV_ROTOR_PRAGMA
#undef GV_ROTOR_PRAGMA
#pragma GCC pop_options
#endif
