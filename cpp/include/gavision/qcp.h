// Least-squares rotor from a cross-covariance H = sum w a b^T by QCP.
//
// Equation: maximise sum w b . (R a R~) = q^T K(H) q over unit q (Horn 1987): the top
// eigenvector of Horn's 4x4 K. Its eigenvalues are the roots of the characteristic
// polynomial l^4 + c2 l^2 + c1 l + c0 with c2 = -2 |H|_F^2, c1 = -8 det H, c0 = det K
// (Theobald 2005; Liu, Agrafiotis and Theobald 2010, "Fast determination of the optimal
// rotational matrix for macromolecular superpositions"). lambda_1 by Newton from an upper
// bound (H scaled by sqrt(G_a G_b) >= lambda_1 first); the eigenvector is the row of
// adj(K - lambda_1 I) with the largest diagonal entry. Conditioning is the normalised gap
// 0.75 (lambda_1 - lambda_2) / sqrt(G_a G_b) from the deflated cubic (no SVD).
//
// This is a line-for-line port of gavision.solvers.rigid._qcp_core (same operations in
// the same order), so native and reference agree to rounding. Degenerate problems
// (conditioning below the tolerance) take the rotor from a Jacobi eigh of K, as the
// reference takes it from LAPACK's eigh (any member of the optimal family).
#pragma once
#include <cmath>

#include "gavision/linalg.h"

namespace gv {
namespace qcp {

constexpr double kEps64 = 2.220446049250313e-16;
constexpr int kMaxNewton = 30;

// 10 sqrt(eps): 1.5e-7 in float64, 3.5e-3 in float32 (solvers.rigid.degenerate_tolerance).
inline double degenerate_tolerance(bool f32) {
  return 10.0 * std::sqrt(f32 ? 1.1920928955078125e-07 : kEps64);
}

struct Result {
  double q[4];    // rotor components (s, b23, b31, b12), s >= 0
  double lambda;  // largest eigenvalue of K(H) (units of H)
  double cond;    // normalised eigengap in [0, 1]
};

inline double newton_lambda(double c2, double c1, double c0, double lam, double tol) {
  const double c2x2 = 2.0 * c2;
  const double e2 = 8.0 * kEps64 * std::fabs(c2), e1 = 8.0 * kEps64 * std::fabs(c1),
               e0 = 8.0 * kEps64 * std::fabs(c0);
  double prev = lam;
  for (int it = 0; it < kMaxNewton; ++it) {
    const double l2 = lam * lam;
    const double p = ((l2 + c2) * lam + c1) * lam + c0;
    const double dp = (4.0 * l2 + c2x2) * lam + c1;
    const double noise = ((8.0 * kEps64) * l2 + e2) * l2 + e1 * lam + e0;
    double step = (dp > 0 && p > noise) ? (dp != 0 ? p / dp : 0.0) : 0.0;
    step = prev < step ? prev : step;  // Python min(step, prev)
    lam = lam - step;
    prev = step;
    if (!(step > tol)) break;
  }
  return lam;
}

inline double smallest_gap(double lam, double c2, double c1) {
  const double e1 = 4.0 * lam;
  const double l2 = lam * lam;
  const double e2 = 6.0 * l2 + c2;
  double e3 = (4.0 * l2 + 2.0 * c2) * lam + c1;
  e3 = e3 > 0 ? e3 : 0.0;
  const double m = e1 / 3.0;
  const double p = e2 - e1 * m;
  const double q = (m * e2 - 2.0 * m * m * m) - e3;
  const bool neg = p < 0;
  const double r = std::sqrt((neg ? p : -1.0) / -3.0);
  double arg = neg ? (-0.5 * q) / (r * r * r) : 0.0;
  arg = arg > 1.0 ? 1.0 : (arg < -1.0 ? -1.0 : arg);
  const double g = m + (neg ? 2.0 * r * std::cos((std::acos(arg) + 2.0 * 3.14159265358979323846) / 3.0) : 0.0);
  return g > 0 ? g : 0.0;
}

// Coefficients of K(H / sqrt(G_a G_b))'s characteristic polynomial l^4 + c2 l^2 + c1 l + c0.
struct Poly {
  double h[9];              // H / norm
  double m00, m11, m22, m01, m02, m12;  // entries of (H / norm)^T (H / norm)
  double fro2, c2, c1, c0;
  double norm;              // sqrt(G_a) sqrt(G_b)
  bool pos;                 // norm > 0
};

inline Poly poly(const double* hin, double ga, double gb) {
  Poly P;
  P.norm = std::sqrt(ga) * std::sqrt(gb);
  P.pos = P.norm > 0;
  const double inv = 1.0 / (P.pos ? P.norm : 1.0);
  for (int k = 0; k < 9; ++k) P.h[k] = hin[k] * inv;
  const double h00 = P.h[0], h01 = P.h[1], h02 = P.h[2], h10 = P.h[3], h11 = P.h[4], h12 = P.h[5],
               h20 = P.h[6], h21 = P.h[7], h22 = P.h[8];
  P.m00 = h00 * h00 + h10 * h10 + h20 * h20;
  P.m11 = h01 * h01 + h11 * h11 + h21 * h21;
  P.m22 = h02 * h02 + h12 * h12 + h22 * h22;
  P.m01 = h00 * h01 + h10 * h11 + h20 * h21;
  P.m02 = h00 * h02 + h10 * h12 + h20 * h22;
  P.m12 = h01 * h02 + h11 * h12 + h21 * h22;
  P.fro2 = P.m00 + P.m11 + P.m22;
  P.c2 = -2.0 * P.fro2;
  P.c1 = -8.0 * (h00 * (h11 * h22 - h12 * h21) - h01 * (h10 * h22 - h12 * h20) +
                 h02 * (h10 * h21 - h11 * h20));
  P.c0 = 2.0 * (P.m00 * P.m00 + P.m11 * P.m11 + P.m22 * P.m22 +
                2.0 * (P.m01 * P.m01 + P.m02 * P.m02 + P.m12 * P.m12)) -
         P.fro2 * P.fro2;
  return P;
}

// Newton's start: an upper bound of every |root| (1 after the scaling, or sqrt(3 |H|_F^2)).
inline double newton_start(const Poly& P, double tol) {
  const double fro3 = std::sqrt(3.0 * P.fro2);
  return ((P.pos && fro3 > 1.0) ? 1.0 : fro3) * (1.0 + 2.0 * tol);
}

// -lambda_4 (units of H), minus K(H)'s smallest eigenvalue: the largest root of p(-mu),
// by the same Newton iteration from the same bound. Equals s1 + s2 + s3 when det H < 0
// (the best reflection's attained value).
inline double smallest_root_magnitude(const double* hin, double ga, double gb) {
  const Poly P = poly(hin, ga, gb);
  const double tol = 4.0 * kEps64;
  return newton_lambda(P.c2, -P.c1, P.c0, newton_start(P, tol), tol) * P.norm;
}

// h: H row-major (9), ga = sum w |a|^2, gb = sum w |b|^2 (centred for rigid problems).
inline Result solve(const double* hin, double ga, double gb, double deg_tol) {
  const double tol = 4.0 * kEps64;
  const Poly P = poly(hin, ga, gb);
  const double norm = P.norm;
  const bool pos = P.pos;
  const double h00 = P.h[0], h01 = P.h[1], h02 = P.h[2], h10 = P.h[3], h11 = P.h[4], h12 = P.h[5],
               h20 = P.h[6], h21 = P.h[7], h22 = P.h[8];
  const double fro2 = P.fro2;
  const bool nonzero = fro2 > 0;
  const double k00 = h00 + h11 + h22;
  const double k11 = h00 - h11 - h22;
  const double k22 = h11 - h00 - h22;
  const double k33 = h22 - h00 - h11;
  const double k01 = h12 - h21, k02 = h20 - h02, k03 = h01 - h10;
  const double k12 = h01 + h10, k13 = h20 + h02, k23 = h12 + h21;
  const double c2 = P.c2, c1 = P.c1, c0 = P.c0;
  const double lam0 = newton_start(P, tol);
  const double lam = newton_lambda(c2, c1, c0, lam0, tol);
  const double a00 = k00 - lam, a11 = k11 - lam, a22 = k22 - lam, a33 = k33 - lam;
  const double s01 = a00 * a11 - k01 * k01, s02 = a00 * k12 - k02 * k01, s03 = a00 * k13 - k03 * k01;
  const double s12 = k01 * k12 - k02 * a11, s13 = k01 * k13 - k03 * a11, s23 = k02 * k13 - k03 * k12;
  const double t02 = k02 * k23 - a22 * k03, t03 = k02 * a33 - k23 * k03;
  const double t12 = k12 * k23 - a22 * k13, t13 = k12 * a33 - k23 * k13, t23 = a22 * a33 - k23 * k23;
  const double d0 = a11 * t23 - k12 * t13 + k13 * t12;
  const double d1 = a00 * t23 - k02 * t03 + k03 * t02;
  const double d2 = k03 * s13 - k13 * s03 + a33 * s01;
  const double d3 = k02 * s12 - k12 * s02 + a22 * s01;
  const double e01 = k02 * t13 - k01 * t23 - k03 * t12;
  const double e02 = k13 * s23 - k23 * s13 + a33 * s12;
  const double e03 = a22 * s13 - k12 * s23 - k23 * s12;
  const double e12 = k23 * s03 - k03 * s23 - a33 * s02;
  const double e13 = k02 * s23 - a22 * s03 + k23 * s02;
  const double e23 = k12 * s03 - k02 * s13 - k23 * s01;
  const double rows[4][4] = {{d0, e01, e02, e03}, {e01, d1, e12, e13}, {e02, e12, d2, e23}, {e03, e13, e23, d3}};
  int kbest = 0;
  double best = std::fabs(d0);
  for (int k = 1; k < 4; ++k) {
    const double mag = std::fabs(rows[k][k]);
    if (mag > best) best = mag, kbest = k;
  }
  double q[4] = {rows[kbest][0], rows[kbest][1], rows[kbest][2], rows[kbest][3]};
  const double nq = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
  const bool ok = nq > 0;
  const double scale = (q[0] < 0 ? -1.0 : 1.0) / std::sqrt(ok ? nq : 1.0);
  for (double& x : q) x *= scale;
  if (!ok) q[0] = 1.0, q[1] = q[2] = q[3] = 0.0;
  const double gap = smallest_gap(lam, c2, c1);
  double cond = (pos && nonzero) ? 0.75 * gap : 0.0;
  cond = cond < 1.0 ? cond : 1.0;
  Result r;
  r.lambda = lam * norm;
  r.cond = cond;
  if (cond < deg_tol && nonzero) {
    // near a double root Newton's lambda has only ~sqrt(eps) digits: eigh supplies both
    const double kf[16] = {k00, k01, k02, k03, k01, k11, k12, k13, k02, k12, k22, k23, k03, k13, k23, k33};
    double vals[4], vecs[4][4];
    la::eigh4(kf, vals, vecs);
    for (int i = 0; i < 4; ++i) q[i] = vecs[3][i];
    if (q[0] < 0)
      for (double& x : q) x = -x;
    r.lambda = vals[3] * std::sqrt(ga) * std::sqrt(gb);
  }
  // Hamilton (w, x, y, z) -> rotor (w, -x, -y, -z)
  r.q[0] = q[0], r.q[1] = -q[1], r.q[2] = -q[2], r.q[3] = -q[3];
  return r;
}

}  // namespace qcp
}  // namespace gv
