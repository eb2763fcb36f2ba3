// Minimal absolute pose (P3P) on unit bearings: the solver of gavision/solvers/p3p.py,
// one triplet at a time, same slots and validity rules.
//
// Problem: find every (R, t), cam_from_world, with lambda_k y_k = R X_k R~ + t,
// lambda_k > 0 (k = 0, 1, 2). Eliminating the pose leaves the distance equations
//     lambda_i^2 - 2 lambda_i lambda_j (y_i . y_j) + lambda_j^2 = |X_i - X_j|^2.
// Ding, Yang, Larsson, Olsson, Astrom, "Revisiting the P3P problem", CVPR 2023: one real
// root of a cubic picks a degenerate conic of the pencil of two of these conics; it splits
// into two lines, each meeting a conic in at most two points: at most four solutions,
// slots (line 0, root 1), (line 1, root 1), (line 0, root 2), (line 1, root 2). The cubic
// root and the depths are polished by Newton's method; the rotation comes from the
// reciprocal frame of (X0 - X1, X0 - X2, their cross product) and Shepperd's method.
//
// `relaxed` (initialising non-minimal solvers from noisy triplets): complex root pairs
// contribute their real part, the distance equations need not hold; depths stay positive.
// `mirror`: also the solutions for the mirrored points -X (same depths; the world frame
// (X01, X02, n) becomes (-X01, -X02, n)).
#pragma once
#include <cmath>

#include "gavision/pnp_math.h"

namespace gv {
namespace pnp {

struct P3PResult {
  Rot4 rot[4];
  V3 tr[4];
  Rot4 rot_m[4];  // mirror solutions (only with mirror)
  V3 tr_m[4];
  bool valid[4];
};

namespace p3p_detail {

inline double safe(double x, double tiny) {
  return std::fabs(x) < tiny ? (x < 0 ? -tiny : tiny) : x;
}
inline double cbrt_signed(double x) { return std::cbrt(x); }  // odd: sign(x) |x|^(1/3)

inline double cubic_root(double c2, double c1, double c0, double tiny) {
  const double a = c1 - c2 * c2 / 3.0;
  const double b = (2.0 * c2 * c2 * c2 - 9.0 * c2 * c1) / 27.0 + c0;
  const double c = b * b / 4.0 + a * a * a / 27.0;
  const bool one_real = c > 0;
  double r;
  if (one_real || a >= 0) {
    const double sc = std::sqrt(one_real ? c : 0.0);
    r = cbrt_signed(-0.5 * b + sc) + cbrt_signed(-0.5 * b - sc);
  } else {
    double arg = 3.0 * b / (2.0 * a) * std::sqrt(-3.0 / a);
    arg = arg < -1.0 ? -1.0 : (arg > 1.0 ? 1.0 : arg);
    r = 2.0 * std::sqrt(-a / 3.0) * std::cos(std::acos(arg) / 3.0);
  }
  r = r - c2 / 3.0;
  for (int i = 0; i < 2; ++i) {
    const double f = ((r + c2) * r + c1) * r + c0;
    const double df = (3.0 * r + 2.0 * c2) * r + c1;
    const double step = f / safe(df, tiny);
    if (std::isfinite(step) && std::fabs(df) > tiny) r = r - step;
  }
  return r;
}

struct Dist {
  double a01, a02, a12, m01, m02, m12;
};

inline void refine_depths(double& l0, double& l1, double& l2, const Dist& D, double tiny, int iterations) {
  for (int i = 0; i < iterations; ++i) {
    const double r1 = l0 * l0 - 2.0 * l0 * l1 * D.m01 + l1 * l1 - D.a01;
    const double r2 = l0 * l0 - 2.0 * l0 * l2 * D.m02 + l2 * l2 - D.a02;
    const double r3 = l1 * l1 - 2.0 * l1 * l2 * D.m12 + l2 * l2 - D.a12;
    const double x11 = l0 - l1 * D.m01, x12 = l1 - l0 * D.m01;
    const double x21 = l0 - l2 * D.m02, x23 = l2 - l0 * D.m02;
    const double x32 = l1 - l2 * D.m12, x33 = l2 - l1 * D.m12;
    const double den = x11 * x23 * x32 + x12 * x21 * x33;
    bool ok = std::fabs(den) > tiny;
    const double h = 0.5 / safe(den, tiny);
    const double d0 = (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h;
    const double d1 = (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h;
    const double d2 = (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h;
    ok = ok && std::isfinite(d0) && std::isfinite(d1) && std::isfinite(d2);
    if (ok) { l0 += d0; l1 += d1; l2 += d2; }
  }
}

inline double depth_residual(double l0, double l1, double l2, const Dist& D) {
  const double e1 = l0 * l0 - 2.0 * l0 * l1 * D.m01 + l1 * l1 - D.a01;
  const double e2 = l0 * l0 - 2.0 * l0 * l2 * D.m02 + l2 * l2 - D.a02;
  const double e3 = l1 * l1 - 2.0 * l1 * l2 * D.m12 + l2 * l2 - D.a12;
  return std::fabs(e1) + std::fabs(e2) + std::fabs(e3);
}

}  // namespace p3p_detail

// y: three unit bearings (rows), X: three world points (rows), 9 doubles each.
// f32: use the float32 tolerances of the reference (inputs that were float32).
// kSkipInvalid (RANSAC's minimal solves, not relaxed): a slot found invalid before the depth
// polish is left invalid at once (the same output; about half the slots). It is a
// compile-time switch so that the default instantiation compiles to the code it always was
// (the non-minimal solvers' relaxed starts are compared with the reference to 1e-9).
template <bool kSkipInvalid = false>
inline void p3p_solve(const double* yin, const double* Xin, bool relaxed, bool mirror, bool f32,
                      P3PResult& out) {
  using namespace p3p_detail;
  const double e = f32 ? 1.1920928955078125e-07 : 2.220446049250313e-16;
  const double tiny = e < 1e-10 ? e * 1e-3 : 1e-30;
  const double res_tol = e < 1e-10 ? 1e-6 : 1e-3;

  V3 y0{yin[0], yin[1], yin[2]}, y1{yin[3], yin[4], yin[5]}, y2{yin[6], yin[7], yin[8]};
  V3 X0{Xin[0], Xin[1], Xin[2]}, X1{Xin[3], Xin[4], Xin[5]}, X2{Xin[6], Xin[7], Xin[8]};
  {
    const V3 d01 = X0 - X1, d02 = X0 - X2, d12 = X1 - X2;
    const double a01 = dot(d01, d01), a02 = dot(d02, d02), a12 = dot(d12, d12);
    const bool sw02 = (a01 > a02) && (a01 > a12);
    const bool sw01 = (a01 <= a02) && (a02 > a12);
    const V3 nX0 = sw02 ? X2 : (sw01 ? X1 : X0), nX1 = sw01 ? X0 : X1, nX2 = sw02 ? X0 : X2;
    const V3 ny0 = sw02 ? y2 : (sw01 ? y1 : y0), ny1 = sw01 ? y0 : y1, ny2 = sw02 ? y0 : y2;
    X0 = nX0; X1 = nX1; X2 = nX2;
    y0 = ny0; y1 = ny1; y2 = ny2;
  }
  const V3 X01 = X0 - X1, X02 = X0 - X2, X12 = X1 - X2;
  Dist D;
  D.a01 = dot(X01, X01);
  D.a02 = dot(X02, X02);
  D.a12 = dot(X12, X12);
  const double a12s = safe(D.a12, tiny);
  const double a = D.a01 / a12s, b = D.a02 / a12s;
  D.m01 = dot(y0, y1);
  D.m02 = dot(y0, y2);
  D.m12 = dot(y1, y2);
  const double m01 = D.m01, m02 = D.m02, m12 = D.m12;

  const double m12sq = 1.0 - m12 * m12, m02sq = m02 * m02 - 1.0, m01sq = m01 * m01 - 1.0;
  const double ab = a * b;
  const double m013 = -2.0 + 2.0 * m01 * m02 * m12;
  const double k3 = b * b * m12sq + b * m02sq;
  const double k3s = safe(k3, tiny);
  const double k2 = ((a - 1.0) * m02sq + 2.0 * ab * m12sq + b * b * m12sq + b * m013) / k3s;
  const double k1 = (a * a * m12sq + 2.0 * ab * m12sq + a * m013 + (b - 1.0) * m01sq) / k3s;
  const double k0 = (a * a * m12sq + a * m01sq) / k3s;
  const double s = cubic_root(k2, k1, k0, tiny);

  const double c00 = -a + s * (1.0 - b), c01 = -m02 * s, c02 = a * m12 + b * m12 * s;
  const double c11 = s + 1.0, c12 = -m01, c22 = -a - b * s + 1.0;
  const double j00 = c12 * c12 - c11 * c22, j11 = c02 * c02 - c00 * c22, j22 = c01 * c01 - c00 * c11;
  const double j01 = c01 * c22 - c02 * c12, j02 = c02 * c11 - c01 * c12, j12 = c00 * c12 - c02 * c01;
  const bool use0 = (j00 > j11) && (j00 > j22);
  const bool use1 = !use0 && (j11 > j22);
  double v1, v2, dmax;
  if (use0) { v1 = j01; v2 = j02; dmax = j00; }
  else if (use1) { v1 = j11; v2 = j12; dmax = j11; }
  else { v1 = j12; v2 = j22; dmax = j22; }
  const bool conic_ok = dmax > tiny;
  const double sq = std::sqrt(conic_ok ? dmax : 1.0);
  v1 = v1 / sq;
  v2 = v2 / sq;
  const double lines[2][3] = {{c00, c01 + v2, c02 - v1}, {c00, c01 - v2, c02 + v1}};

  const V3 n = cross(X01, X02);
  const double det = dot(n, n);
  const bool frame_ok = det > (res_tol * 1e-4) * D.a12 * D.a12;
  const double dets = safe(det, tiny);
  const V3 r0 = div(cross(X02, n), dets), r1 = div(cross(n, X01), dets), r2 = div(n, dets);

  for (int slot = 0; slot < 4; ++slot) {
    const int li = slot & 1;
    const bool second = slot >= 2;
    const double p0 = lines[li][0], p1 = lines[li][1], p2 = lines[li][2];
    const bool swb = std::fabs(p0) <= std::fabs(p1);
    const double p1s = safe(p1, tiny);
    const double w0s = -p0 / p1s, w1s = -p2 / p1s;
    const double cas = w1s * w1s - b;
    const double cbs = 2.0 * (b * m12 - m02 * w1s + w0s * w1s) / safe(cas, tiny);
    const double ccs = (w0s * w0s - 2.0 * m02 * w0s - b + 1.0) / safe(cas, tiny);
    const double p0s = safe(p0, tiny);
    const double w0n = -p1 / p0s, w1n = -p2 / p0s;
    const double can = -a * w1n * w1n + 2.0 * a * m12 * w1n - a + 1.0;
    const double cbn = 2.0 * (a * m12 * w0n - m01 - a * w0n * w1n) / safe(can, tiny);
    const double ccn = (1.0 - a * w0n * w0n) / safe(can, tiny);
    const double cb = swb ? cbs : cbn, cc = swb ? ccs : ccn;
    const bool ca_ok = std::fabs(swb ? cas : can) > tiny;
    const bool line_ok = conic_ok && ca_ok && (std::max(std::fabs(p0), std::fabs(p1)) > tiny);
    // roots of tau^2 + cb tau + cc (stable form)
    const double vdisc = cb * cb - 4.0 * cc;
    const double yq = std::sqrt(vdisc > 0 ? vdisc : 0.0);
    const double q = -0.5 * (cb + (cb < 0 ? -yq : yq));
    double tau;
    bool okr;
    if (!second) {
      tau = q;
      okr = relaxed ? true : (vdisc >= -1e-12);
    } else {
      tau = cc / safe(q, tiny);
      okr = vdisc >= 0;
    }
    const double mm = swb ? m12 : m01;
    const double qq = tau * (tau - 2.0 * mm) + 1.0;
    const double base = std::sqrt((swb ? D.a12 : D.a01) / (qq > tiny ? qq : 1.0));
    double l1 = tau * base;
    double l0 = swb ? w0s * base + w1s * l1 : base;
    double l2 = swb ? base : w0n * base + w1n * l1;
    bool good = line_ok && okr && (tau > 0) && (qq > tiny) && (l0 > 0) && (l2 > 0);
    if (!good) { l0 = 1.0; l1 = 1.0; l2 = 1.0; }
    if constexpr (kSkipInvalid) {
      if (!relaxed && !(good && frame_ok)) {  // invalid whatever follows
        out.valid[slot] = false;
        out.rot[slot] = identity_rotor();
        out.tr[slot] = V3{0, 0, 0};
        if (mirror) {
          out.rot_m[slot] = identity_rotor();
          out.tr_m[slot] = V3{0, 0, 0};
        }
        continue;
      }
    }
    const double k0d = l0, k1d = l1, k2d = l2;
    refine_depths(l0, l1, l2, D, tiny, relaxed ? 2 : 3);
    double resid = depth_residual(l0, l1, l2, D) / a12s;
    if (relaxed) {
      const double res0 = depth_residual(k0d, k1d, k2d, D) / a12s;
      const bool keep = (res0 < resid) || !std::isfinite(resid);
      if (keep) { l0 = k0d; l1 = k1d; l2 = k2d; }
      resid = 0.0;
    }
    good = good && frame_ok && (l0 > 0) && (l1 > 0) && (l2 > 0) && (resid < res_tol) &&
           std::isfinite(l0 + l1 + l2);
    const V3 cc0 = l0 * y0;
    const V3 u1 = cc0 - l1 * y1, u2 = cc0 - l2 * y2;
    const V3 u3 = cross(u1, u2);
    // R = sum_k u_k (x) r^k
    M3 Rp, Rn;
    const double uu1[3] = {u1.x, u1.y, u1.z}, uu2[3] = {u2.x, u2.y, u2.z}, uu3[3] = {u3.x, u3.y, u3.z};
    const double rr0[3] = {r0.x, r0.y, r0.z}, rr1[3] = {r1.x, r1.y, r1.z}, rr2[3] = {r2.x, r2.y, r2.z};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        Rp.m[3 * i + j] = uu1[i] * rr0[j] + uu2[i] * rr1[j];
        Rn.m[3 * i + j] = uu3[i] * rr2[j];
      }
    M3 R, Rm;
    for (int k = 0; k < 9; ++k) {
      R.m[k] = good ? Rp.m[k] + Rn.m[k] : identity3().m[k];
      Rm.m[k] = good ? Rn.m[k] - Rp.m[k] : identity3().m[k];
    }
    Rot4 rot = matrix_to_rotor(R);
    const M3 Ru = rotor_to_matrix(rot);
    V3 tr = cc0 - mul(Ru, X0);
    bool ok = std::isfinite(rot.w) && std::isfinite(rot.b1) && std::isfinite(rot.b2) &&
              std::isfinite(rot.b3) && std::isfinite(tr.x) && std::isfinite(tr.y) && std::isfinite(tr.z);
    Rot4 rotm{1, 0, 0, 0};
    V3 trm{0, 0, 0};
    if (mirror) {
      rotm = matrix_to_rotor(Rm);
      trm = cc0 - mul(rotor_to_matrix(rotm), -X0);
      ok = ok && std::isfinite(rotm.w) && std::isfinite(rotm.b1) && std::isfinite(rotm.b2) &&
           std::isfinite(rotm.b3) && std::isfinite(trm.x) && std::isfinite(trm.y) && std::isfinite(trm.z);
    }
    good = good && ok;
    out.valid[slot] = good;
    out.rot[slot] = good ? rot : identity_rotor();
    out.tr[slot] = good ? tr : V3{0, 0, 0};
    if (mirror) {
      out.rot_m[slot] = good ? rotm : identity_rotor();
      out.tr_m[slot] = good ? trm : V3{0, 0, 0};
    }
  }
}

}  // namespace pnp
}  // namespace gv
