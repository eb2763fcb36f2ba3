// Minimal absolute pose with an unknown focal length (P4Pf): four pixels x_k (principal
// point subtracted, square pixels), four world points X_k; the C++ twin of
// gavision/solvers/p4pf.py (same equations, same elimination, same chart).
//
//     x_k ~= f (x_c / z_c, y_c / z_c),   (x_c, y_c, z_c) = R X_k R~ + t   (cam_from_world).
//
// Formulation of Larsson, Kukelova, Oskarsson & Astrom, "Making minimal solvers for
// absolute pose estimation compact and robust", ICCV 2017, section 4 (the problem of
// Bujnak, Kukelova & Pajdla, CVPR 2008); this is gavision's own implementation of it (no
// code taken from PoseLib; the per-point choice of equation, the pixel scaling by f0 and the
// aspect filter are the choices PoseLib's p4pf.cc, BSD-3, Viktor Larsson, also makes; the
// three-quadrics elimination is this file's own). P = [p1; p2; p3] ~ diag(fx, fy, 1) [R | t], pixels scaled by
// f0 = mean |x_k|, X~ = (X, 1):
//   * y_k p1.X~ - x_k p2.X~ = 0: (p1, p2) = N c, N (8 x 4) the last four columns of the
//     complete Householder QR of the transposed 4 x 8 system (LAPACK's reflector
//     convention, so numpy's qr gives the same basis), c = (c1, c2, c3, 1);
//   * per point x_k p3.X~ = p1.X~ or y_k p3.X~ = p2.X~ (larger |x_k| or |y_k|): A p3 = B c,
//     p3 = G c (A singular for coplanar points, planar scenes take the homography, and for
//     a pixel exactly at the principal point: such samples give no solution);
//   * p1.p2 = p1.p3 = p2.p3 = 0 on the left 3 x 3 blocks: three quadrics in (c1, c2, c3),
//     each scaled to unit norm.
// Three quadrics (E3Q3 idea of Kukelova, Heller & Pajdla, CVPR 2016; own elimination):
// hide the unknown z whose [x^2, xy, y^2] block is best conditioned (|det| / |Q|_F^3),
// eliminate x^2 = A1 x + B1 y + C1, xy = A2 x + B2 y + C2, y^2 = A3 x + B3 y + C3, and the
// syzygies x(xy) - y(x^2), x(y^2) - y(xy), y(x(xy) - y(x^2)) reduced by the same rules are
// three linear forms in (x, y, 1); det M(z) is the resultant, an octic (Bézout: <= 8
// solutions). Real roots by Sturm bisection (gp3p::real_roots; the reference takes the
// companion matrix's eigenvalues), (x, y) from the largest cross product of two rows of
// M(z), two Newton steps on the quadrics (residual <= 1e-6 of the coefficients to keep).
// Then P (sign with det P[:, :3] > 0), P / |p3|, fx = |p1|, fy = |p2| (times f0), R rows
// (p1 / fx, p2 / fy, p3), t likewise, f = (fx + fy) / 2, aspect error
// max(|fx / fy - 1|, |fy / fx - 1|); a candidate whose rows of R have a cosine above 1e-6
// is dropped. `best` keeps the candidate of least aspect error
// below 1 with all four points in front (PoseLib's filter_solutions).
#pragma once
#include <algorithm>
#include <cmath>

#include "gavision/gp3p.h"
#include "gavision/pnp_math.h"
#include "gavision/rotor.h"

namespace gv {
namespace p4pf {

using pnp::M3;
using pnp::V3;

constexpr int kMaxSolutions = 8;

struct Solution {
  M3 R = pnp::identity3();
  V3 t{0.0, 0.0, 0.0};
  double f = 0.0, aspect = INFINITY;
};

// A X = B (n x n, m right-hand sides, row-major), partial pivoting; det out. false when
// a pivot is exactly zero.
template <int n, int m>
inline bool gauss_solve(const double* Ain, const double* Bin, double* X, double* det_out) {
  double A[n * n], B[n * m];
  for (int i = 0; i < n * n; ++i) A[i] = Ain[i];
  for (int i = 0; i < n * m; ++i) B[i] = Bin[i];
  double det = 1.0;
  for (int c = 0; c < n; ++c) {
    int p = c;
    for (int r = c + 1; r < n; ++r)
      if (std::fabs(A[n * r + c]) > std::fabs(A[n * p + c])) p = r;
    if (p != c) {
      for (int k = 0; k < n; ++k) std::swap(A[n * c + k], A[n * p + k]);
      for (int k = 0; k < m; ++k) std::swap(B[m * c + k], B[m * p + k]);
      det = -det;
    }
    const double piv = A[n * c + c];
    det *= piv;
    if (piv == 0.0) {
      if (det_out) *det_out = 0.0;
      return false;
    }
    for (int r = c + 1; r < n; ++r) {
      const double fct = A[n * r + c] / piv;
      for (int k = c; k < n; ++k) A[n * r + k] -= fct * A[n * c + k];
      for (int k = 0; k < m; ++k) B[m * r + k] -= fct * B[m * c + k];
    }
  }
  for (int i = n - 1; i >= 0; --i)
    for (int k = 0; k < m; ++k) {
      double s = B[m * i + k];
      for (int j = i + 1; j < n; ++j) s -= A[n * i + j] * X[m * j + k];
      X[m * i + k] = s / A[n * i + i];
    }
  if (det_out) *det_out = det;
  return true;
}

// Orthonormal basis N (8 x 4, row-major) of the null space of Mt (4 x 8, row-major): the
// last four columns of Q of the complete Householder QR of Mt^T (LAPACK dgeqr2 / dorg2r).
inline void null_basis(const double Mt[32], double N[32]) {
  double A[32];  // Mt^T, 8 x 4 row-major
  for (int r = 0; r < 8; ++r)
    for (int c = 0; c < 4; ++c) A[4 * r + c] = Mt[8 * c + r];
  double v[4][8], tau[4];
  for (int j = 0; j < 4; ++j) {
    const double alpha = A[4 * j + j];
    double xn2 = 0.0;
    for (int r = j + 1; r < 8; ++r) xn2 += A[4 * r + j] * A[4 * r + j];
    for (int r = 0; r < 8; ++r) v[j][r] = 0.0;
    v[j][j] = 1.0;
    if (xn2 == 0.0) {
      tau[j] = 0.0;
      continue;
    }
    const double beta = -std::copysign(std::hypot(alpha, std::sqrt(xn2)), alpha);
    tau[j] = (beta - alpha) / beta;
    const double s = 1.0 / (alpha - beta);
    for (int r = j + 1; r < 8; ++r) v[j][r] = A[4 * r + j] * s;
    A[4 * j + j] = beta;
    for (int r = j + 1; r < 8; ++r) A[4 * r + j] = 0.0;
    for (int c = j + 1; c < 4; ++c) {
      double d = 0.0;
      for (int r = j; r < 8; ++r) d += v[j][r] * A[4 * r + c];
      d *= tau[j];
      for (int r = j; r < 8; ++r) A[4 * r + c] -= d * v[j][r];
    }
  }
  for (int k = 0; k < 4; ++k) {
    double e[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    e[4 + k] = 1.0;
    for (int j = 3; j >= 0; --j) {  // Q e = H1 (H2 (H3 (H4 e)))
      double d = 0.0;
      for (int r = j; r < 8; ++r) d += v[j][r] * e[r];
      d *= tau[j];
      for (int r = j; r < 8; ++r) e[r] -= d * v[j][r];
    }
    for (int r = 0; r < 8; ++r) N[4 * r + k] = e[r];
  }
}

// monomials [x^2, xy, xz, y^2, yz, z^2, x, y, z, 1]; the cyclic relabellings (x, y, z) =
// (c[s0], c[s1], c[s2]) and the original index of each relabelled monomial
// (solvers/p4pf.py's _PERM_INDEX).
constexpr int kPerms[3][3] = {{0, 1, 2}, {1, 2, 0}, {2, 0, 1}};
constexpr int kPermIndex[3][10] = {{0, 1, 2, 3, 4, 5, 6, 7, 8, 9},
                                   {3, 4, 1, 5, 2, 0, 7, 8, 6, 9},
                                   {5, 2, 4, 0, 1, 3, 8, 6, 7, 9}};

inline void quadric_values(const double C[30], const double s[3], double F[3], double J[9]) {
  const double x = s[0], y = s[1], z = s[2];
  const double mons[10] = {x * x, x * y, x * z, y * y, y * z, z * z, x, y, z, 1.0};
  const double dx[10] = {2 * x, y, z, 0, 0, 0, 1, 0, 0, 0};
  const double dy[10] = {0, x, 0, 2 * y, z, 0, 0, 1, 0, 0};
  const double dz[10] = {0, 0, x, 0, y, 2 * z, 0, 0, 1, 0};
  for (int e = 0; e < 3; ++e) {
    double f = 0.0, a = 0.0, b = 0.0, c = 0.0;
    for (int k = 0; k < 10; ++k) {
      const double q = C[10 * e + k];
      f += q * mons[k];
      a += q * dx[k];
      b += q * dy[k];
      c += q * dz[k];
    }
    F[e] = f;
    J[3 * e] = a;
    J[3 * e + 1] = b;
    J[3 * e + 2] = c;
  }
}

inline double det3(const double* Q) {
  return Q[0] * (Q[4] * Q[8] - Q[5] * Q[7]) - Q[1] * (Q[3] * Q[8] - Q[5] * Q[6]) +
         Q[2] * (Q[3] * Q[7] - Q[4] * Q[6]);
}

// All real solutions (<= 8) of three quadrics C (3 x 10, row-major, monomials above in
// (c1, c2, c3)); returns their number.
inline int three_quadrics(const double Cin[30], double sols[8][3]) {
  using gp3p::XPoly;
  double Cn[30];
  for (int e = 0; e < 3; ++e) {
    double nn = 0.0;
    for (int k = 0; k < 10; ++k) nn += Cin[10 * e + k] * Cin[10 * e + k];
    nn = std::sqrt(nn);
    const double s = nn > 0 ? 1.0 / nn : 1.0;
    for (int k = 0; k < 10; ++k) Cn[10 * e + k] = Cin[10 * e + k] * s;
  }
  int best = 0;
  double best_score = -1.0;
  double Cp[3][30];
  for (int q = 0; q < 3; ++q) {
    for (int e = 0; e < 3; ++e)
      for (int k = 0; k < 10; ++k) Cp[q][10 * e + k] = Cn[10 * e + kPermIndex[q][k]];
    double Q[9], nrm = 0.0;
    for (int e = 0; e < 3; ++e) {
      Q[3 * e] = Cp[q][10 * e];
      Q[3 * e + 1] = Cp[q][10 * e + 1];
      Q[3 * e + 2] = Cp[q][10 * e + 3];
    }
    for (double a : Q) nrm += a * a;
    const double sc = std::fabs(det3(Q)) / std::pow(nrm > 0 ? nrm : 1.0, 1.5);
    if (sc > best_score) {  // first maximum, as argmax
      best_score = sc;
      best = q;
    }
  }
  const double* C = Cp[best];
  double Q[9], rhs[21], K[21];
  for (int e = 0; e < 3; ++e) {
    Q[3 * e] = C[10 * e];
    Q[3 * e + 1] = C[10 * e + 1];
    Q[3 * e + 2] = C[10 * e + 3];
    const int cols[7] = {6, 2, 7, 4, 9, 8, 5};
    for (int k = 0; k < 7; ++k) rhs[7 * e + k] = C[10 * e + cols[k]];
  }
  if (!gauss_solve<3, 7>(Q, rhs, K, nullptr)) return 0;
  XPoly A[3], B[3], Cc[3];
  for (int r = 0; r < 3; ++r) {
    A[r].c[0] = -K[7 * r];
    A[r].c[1] = -K[7 * r + 1];
    B[r].c[0] = -K[7 * r + 2];
    B[r].c[1] = -K[7 * r + 3];
    Cc[r].c[0] = -K[7 * r + 4];
    Cc[r].c[1] = -K[7 * r + 5];
    Cc[r].c[2] = -K[7 * r + 6];
  }
  const XPoly &A1 = A[0], &A2 = A[1], &A3 = A[2], &B1 = B[0], &B2 = B[1], &B3 = B[2];
  const XPoly &C1 = Cc[0], &C2 = Cc[1], &C3 = Cc[2];
  XPoly M[3][3];
  M[0][0] = B2 * A2 + C2 - B1 * A3;
  M[0][1] = A2 * B1 + B2 * B2 - A1 * B2 - B1 * B3 - C1;
  M[0][2] = A2 * C1 + B2 * C2 - A1 * C2 - B1 * C3;
  M[1][0] = A3 * A1 + B3 * A2 + C3 - A2 * A2 - B2 * A3;
  M[1][1] = A3 * B1 - A2 * B2 - C2;
  M[1][2] = A3 * C1 + B3 * C2 - A2 * C2 - B2 * C3;
  M[2][0] = M[0][0] * A2 + M[0][1] * A3;
  M[2][1] = M[0][0] * B2 + M[0][1] * B3 + M[0][2];
  M[2][2] = M[0][0] * C2 + M[0][1] * C3;
  const XPoly det = M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1]) -
                    M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0]) +
                    M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0]);
  double coef[9], mx = 0.0;
  for (int k = 0; k < 9; ++k) mx = std::max(mx, std::fabs(det.c[k]));
  if (!(mx > 0) || !std::isfinite(mx)) return 0;
  for (int k = 0; k < 9; ++k) coef[k] = det.c[k] / mx;
  if (!(std::fabs(coef[8]) > 1e-14)) return 0;  // a root at infinity: the reference's rule
  double roots[8];
  const int nr = gp3p::real_roots(coef, 8, roots, false);
  double cmax = 0.0;
  for (int k = 0; k < 30; ++k) cmax = std::max(cmax, std::fabs(C[k]));
  int ns = 0;
  for (int i = 0; i < nr; ++i) {
    const double z = roots[i];
    double Mz[3][3];
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) Mz[r][c] = gp3p::horner(M[r][c].c, 8, z);
    const int pr[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    V3 v{0, 0, 0};
    double wbest = -1.0;
    for (const auto& p : pr) {
      const V3 a{Mz[p[0]][0], Mz[p[0]][1], Mz[p[0]][2]}, b{Mz[p[1]][0], Mz[p[1]][1], Mz[p[1]][2]};
      const V3 cr = pnp::cross(a, b);
      if (std::fabs(cr.z) > wbest) {
        wbest = std::fabs(cr.z);
        v = cr;
      }
    }
    if (v.z == 0.0) continue;
    double s[3] = {v.x / v.z, v.y / v.z, z};
    for (int it = 0; it < 2; ++it) {
      double F[3], J[9], step[3];
      quadric_values(C, s, F, J);
      if (!(std::fabs(det3(J)) > 1e-300)) break;
      if (!gauss_solve<3, 1>(J, F, step, nullptr)) break;
      if (!(std::isfinite(step[0]) && std::isfinite(step[1]) && std::isfinite(step[2]))) break;
      for (int k = 0; k < 3; ++k) s[k] -= step[k];
    }
    double F[3], J[9];
    quadric_values(C, s, F, J);
    const double mag = 1.0 + s[0] * s[0] + s[1] * s[1] + s[2] * s[2];
    const double fmax = std::max(std::fabs(F[0]), std::max(std::fabs(F[1]), std::fabs(F[2])));
    if (!(std::isfinite(s[0]) && std::isfinite(s[1]) && std::isfinite(s[2])) || !(fmax <= 1e-6 * cmax * mag)) continue;
    for (int a = 0; a < 3; ++a) sols[ns][kPerms[best][a]] = s[a];
    ++ns;
  }
  return ns;
}

// Every candidate (R, t, f, aspect) of four pixels x (principal point subtracted, 4 x 2)
// and world points X (4 x 3); returns their number (no cheirality test).
inline int solve(const double* const* x, const double* const* X, Solution out[kMaxSolutions]) {
  double f0 = 0.0;
  for (int k = 0; k < 4; ++k) f0 += std::hypot(x[k][0], x[k][1]);
  f0 *= 0.25;
  if (!(f0 > 0) || !std::isfinite(f0)) return 0;
  double xs[4][2], Xh[4][4];
  for (int k = 0; k < 4; ++k) {
    xs[k][0] = x[k][0] / f0;
    xs[k][1] = x[k][1] / f0;
    for (int c = 0; c < 3; ++c) Xh[k][c] = X[k][c];
    Xh[k][3] = 1.0;
  }
  double Mt[32], N[32];
  for (int k = 0; k < 4; ++k)
    for (int c = 0; c < 4; ++c) {
      Mt[8 * k + c] = xs[k][1] * Xh[k][c];
      Mt[8 * k + 4 + c] = -xs[k][0] * Xh[k][c];
    }
  null_basis(Mt, N);
  double A[16], B[16], G[16];
  for (int k = 0; k < 4; ++k) {
    const bool use_x = std::fabs(xs[k][0]) >= std::fabs(xs[k][1]);
    const double a = use_x ? xs[k][0] : xs[k][1];
    const int off = use_x ? 0 : 4;
    for (int c = 0; c < 4; ++c) {
      A[4 * k + c] = a * Xh[k][c];
      double b = 0.0;
      for (int j = 0; j < 4; ++j) b += Xh[k][j] * N[4 * (off + j) + c];
      B[4 * k + c] = b;
    }
  }
  double rowprod = 1.0;
  for (int k = 0; k < 4; ++k)
    rowprod *= std::sqrt(A[4 * k] * A[4 * k] + A[4 * k + 1] * A[4 * k + 1] + A[4 * k + 2] * A[4 * k + 2] +
                         A[4 * k + 3] * A[4 * k + 3]);
  double dA;
  if (!gauss_solve<4, 4>(A, B, G, &dA) || !(std::fabs(dA) > 1e-14 * rowprod)) return 0;
  // rows of the left blocks: P1 = N[0:3], P2 = N[4:7], P3 = G[0:3] (each 3 x 4)
  auto form = [&](const double* U, const double* V, double* out) {
    double S[16];
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) {
        double a = 0.0, b = 0.0;
        for (int r = 0; r < 3; ++r) {
          a += U[4 * r + i] * V[4 * r + j];
          b += U[4 * r + j] * V[4 * r + i];
        }
        S[4 * i + j] = 0.5 * (a + b);
      }
    const double o[10] = {S[0], 2 * S[1], 2 * S[2], S[5], 2 * S[6], S[10], 2 * S[3], 2 * S[7], 2 * S[11], S[15]};
    for (int k = 0; k < 10; ++k) out[k] = o[k];
  };
  const double* P1 = N;
  const double* P2 = N + 16;
  double C[30];
  form(P1, P2, C);
  form(P1, G, C + 10);
  form(P2, G, C + 20);
  double sols[8][3];
  const int ns = three_quadrics(C, sols);
  int cnt = 0;
  for (int i = 0; i < ns; ++i) {
    const double c[4] = {sols[i][0], sols[i][1], sols[i][2], 1.0};
    double P[12];
    for (int j = 0; j < 4; ++j) {
      P[j] = P[4 + j] = P[8 + j] = 0.0;
      for (int k = 0; k < 4; ++k) {
        P[j] += N[4 * j + k] * c[k];
        P[4 + j] += N[4 * (4 + j) + k] * c[k];
        P[8 + j] += G[4 * j + k] * c[k];
      }
    }
    const double L[9] = {P[0], P[1], P[2], P[4], P[5], P[6], P[8], P[9], P[10]};
    const double sg = det3(L) < 0 ? -1.0 : 1.0;
    const double n3 = std::sqrt(P[8] * P[8] + P[9] * P[9] + P[10] * P[10]);
    if (!(n3 > 0)) continue;
    for (double& p : P) p *= sg / n3;
    const double fx = std::sqrt(P[0] * P[0] + P[1] * P[1] + P[2] * P[2]);
    const double fy = std::sqrt(P[4] * P[4] + P[5] * P[5] + P[6] * P[6]);
    if (!(fx > 0 && fy > 0)) continue;
    Solution s;
    for (int k = 0; k < 3; ++k) {
      s.R.m[k] = P[k] / fx;
      s.R.m[3 + k] = P[4 + k] / fy;
      s.R.m[6 + k] = P[8 + k];
    }
    s.t = V3{P[3] / fx, P[7] / fy, P[11]};
    const double* m = s.R.m;
    const double c01 = m[0] * m[3] + m[1] * m[4] + m[2] * m[5], c02 = m[0] * m[6] + m[1] * m[7] + m[2] * m[8],
                 c12 = m[3] * m[6] + m[4] * m[7] + m[5] * m[8];
    if (!(std::max(std::fabs(c01), std::max(std::fabs(c02), std::fabs(c12))) <= 1e-6)) continue;
    const double ratio = fx / fy;
    s.aspect = std::max(std::fabs(ratio - 1.0), std::fabs(1.0 / ratio - 1.0));
    s.f = 0.5 * (fx + fy) * f0;
    bool fin = std::isfinite(s.f) && std::isfinite(s.t.x) && std::isfinite(s.t.y) && std::isfinite(s.t.z);
    for (double r : s.R.m) fin = fin && std::isfinite(r);
    if (!fin) continue;
    out[cnt++] = s;
  }
  return cnt;
}

// The candidate of least aspect error (< 1) with the four points in front; false if none.
inline bool best(const double* const* x, const double* const* X, Solution& out) {
  Solution all[kMaxSolutions];
  const int n = solve(x, X, all);
  double best_err = 1.0;
  bool found = false;
  for (int i = 0; i < n; ++i) {
    const Solution& s = all[i];
    bool front = true;
    for (int k = 0; k < 4; ++k)
      front = front && (s.R.m[6] * X[k][0] + s.R.m[7] * X[k][1] + s.R.m[8] * X[k][2] + s.t.z > 0);
    if (front && s.aspect < best_err) {
      best_err = s.aspect;
      out = s;
      found = true;
    }
  }
  return found;
}

}  // namespace p4pf
}  // namespace gv
