// Minimal relative pose: the five-point essential-matrix solver.
//
// Problem. Five correspondences of bearings / homogeneous normalised points x1_k, x2_k
// (cam2_from_cam1, X2 = R X1 + t); every essential matrix E = [t]x R with
//     x2_k^T E x1_k = 0,   k = 0..4.
//
// Method (Stewenius, Engels & Nister, "Recent developments on direct relative orientation",
// ISPRS J. Photogramm. 2006; Nister, "An efficient solution to the five-point relative pose
// problem", PAMI 2004), as gavision/solvers/essential5.py:
// * the five epipolar rows span a 4-dimensional null space (orthonormal basis,
//   two_view_common.h null_space), re-mixed by a fixed generic orthogonal 4 x 4 matrix so
//   that the chart E = x X + y Y + z Z + W is well conditioned for structured motions;
// * det E = 0 and 2 E E^T E - tr(E E^T) E = 0 are ten cubics in (x, y, z) over 20 monomials,
//   taken in Nister's column order (kExp): the ten eliminated monomials
//   x^3, y^3, x^2 y, x y^2, x^2 z, x^2, y^2 z, y^2, x y z, x y first, then
//   b = [x z^2, x z, x, y z^2, y z, y, z^3, z^2, z, 1]; one 10 x 10 elimination
//   (G = C^-1 D) gives m_r + G_r b = 0 for every eliminated monomial m_r;
// * hiding z: the row differences <x^2 z> - z <x^2>, <y^2 z> - z <y^2>, <x y z> - z <x y>
//   cancel their leading monomial and are three equations B(z) [x, y, 1]^T = 0 whose
//   coefficients are polynomials in z of degree (3, 3, 4); det B(z) = 0 is the degree-10
//   polynomial of Nister's paper (his eq. 14), built here by polynomial products of the
//   cofactor expansion;
// * its real roots come from Sturm-sequence isolation and safeguarded Newton
//   (two_view_common.h real_roots: no eigen-solve, no action matrix), each refined by one
//   Newton step on det B(z) evaluated from B(z) itself; at each root, [x, y, 1] is the null
//   vector of the 3 x 3 B(z) (the largest cross product of two rows);
// * when Nister's elimination is ill-conditioned (min / max pivot < kFallbackPivotRatio:
//   near-planar points with a tiny baseline), the Stewenius action matrix of
//   multiplication by x on the same ten cubics (as gavision/solvers/essential5.py; its
//   characteristic polynomial's real roots by the same Sturm isolation) gives the roots;
// * optionally Gauss-Newton steps on the ten cubics polish each root (kept only if they
//   lower the residual; at most polish_steps, stopping once a step no longer halves it),
//   E = x X + y Y + z Z + W scaled to unit Frobenius norm. Measured (noise-free, 1000
//   problems, baseline 1e-3 of the depth, truth found to 1e-5): 0 steps 0.36, 1 step 0.75,
//   3 steps 0.90 (the numpy action-matrix reference 0.42); generic baselines need 1 step.
// relative_pose_five_point then keeps, per E, the decomposition with all five points in
// front of both cameras (triangulate.h).
#pragma once
#include <cmath>

#include "gavision/triangulate.h"
#include "gavision/two_view_common.h"

namespace gv {
namespace essential5 {

using la::Mat3;
using la::Vec3;

constexpr int MAX_SOLUTIONS = 10;

// The 20 monomials of degree <= 3 (exponents of x, y, z) in Nister's column order: the ten
// eliminated ones x^3, y^3, x^2 y, x y^2, x^2 z, x^2, y^2 z, y^2, x y z, x y, then
// b = [x z^2, x z, x, y z^2, y z, y, z^3, z^2, z, 1].
constexpr int kExp[20][3] = {{3, 0, 0}, {0, 3, 0}, {2, 1, 0}, {1, 2, 0}, {2, 0, 1}, {2, 0, 0}, {0, 2, 1},
                             {0, 2, 0}, {1, 1, 1}, {1, 1, 0}, {1, 0, 2}, {1, 0, 1}, {1, 0, 0}, {0, 1, 2},
                             {0, 1, 1}, {0, 1, 0}, {0, 0, 3}, {0, 0, 2}, {0, 0, 1}, {0, 0, 0}};
// the quadratic polynomials' monomials (entries of E E^T and of the 2 x 2 minors)
constexpr int kQuad[10][3] = {{2, 0, 0}, {1, 1, 0}, {0, 2, 0}, {1, 0, 1}, {0, 1, 1},
                              {0, 0, 2}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {0, 0, 0}};
// the linear ones x, y, z, 1
constexpr int kLinExp[4][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {0, 0, 0}};

template <int M>
constexpr int find_mono(const int (&list)[M][3], int a, int b, int c) {
  for (int i = 0; i < M; ++i)
    if (list[i][0] == a && list[i][1] == b && list[i][2] == c) return i;
  return -1;
}

// product tables, computed at compile time so that the products below unroll with
// constant indices
struct Tables {
  int ll[4][4];   // linear x linear -> index into kQuad
  int ql[10][4];  // quadratic x linear -> index into kExp
  constexpr Tables() : ll(), ql() {
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j)
        ll[i][j] = find_mono(kQuad, kLinExp[i][0] + kLinExp[j][0], kLinExp[i][1] + kLinExp[j][1],
                             kLinExp[i][2] + kLinExp[j][2]);
    for (int i = 0; i < 10; ++i)
      for (int j = 0; j < 4; ++j)
        ql[i][j] = find_mono(kExp, kQuad[i][0] + kLinExp[j][0], kQuad[i][1] + kLinExp[j][1],
                             kQuad[i][2] + kLinExp[j][2]);
  }
};

inline constexpr Tables kTables{};

// p (linear, 4) * q (linear, 4) -> out (quadratic, 10), accumulated with factor s
inline void mul_ll(const double* p, const double* q, double* out, double s = 1.0) {
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) out[kTables.ll[i][j]] += s * p[i] * q[j];
}

// p (quadratic, 10) * q (linear, 4) -> out (cubic, 20), accumulated with factor s
inline void mul_ql(const double* p, const double* q, double* out, double s = 1.0) {
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 4; ++j) out[kTables.ql[i][j]] += s * p[i] * q[j];
}

// The ten cubics (10 x 20) of the essential constraints for E = x X + y Y + z Z + W,
// basis (4 x 9) rows X, Y, Z, W.
inline void constraints(const double* basis, double* A) {
  double e[3][3][4];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 4; ++k) e[i][j][k] = basis[9 * k + 3 * i + j];
  double eet[3][3][10] = {};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 3; ++k) mul_ll(e[i][k], e[j][k], eet[i][j]);
  double tr[10];
  for (int m = 0; m < 10; ++m) tr[m] = eet[0][0][m] + eet[1][1][m] + eet[2][2][m];
  for (int r = 0; r < 200; ++r) A[r] = 0.0;
  // det E by the first row's cofactors
  auto cof = [&](int i, int j, int k, int m, double* out) {
    for (int q = 0; q < 10; ++q) out[q] = 0.0;
    mul_ll(e[i][j], e[k][m], out);
    mul_ll(e[i][m], e[k][j], out, -1.0);
  };
  double c[10];
  cof(1, 1, 2, 2, c);
  mul_ql(c, e[0][0], A);
  cof(1, 0, 2, 2, c);
  mul_ql(c, e[0][1], A, -1.0);
  cof(1, 0, 2, 1, c);
  mul_ql(c, e[0][2], A);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double* row = A + 20 * (1 + 3 * i + j);
      for (int k = 0; k < 3; ++k) mul_ql(eet[i][k], e[k][j], row, 2.0);
      mul_ql(tr, e[i][j], row, -1.0);
    }
}

// Solve C G = D (10 x 10, 10 right-hand sides; A = [C | D], 10 x 20) by Gaussian
// elimination with partial pivoting; false when C is singular (a degenerate sample).
// pivot_ratio (optional): min |pivot| / max |pivot|, a cheap conditioning indicator of C.
inline bool eliminate(const double* A, double* G, double* pivot_ratio = nullptr) {
  double pmin = INFINITY, pmax = 0.0;
  double a[10][20];
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 20; ++j) a[i][j] = A[20 * i + j];
  for (int k = 0; k < 10; ++k) {
    int p = k;
    for (int i = k + 1; i < 10; ++i)
      if (std::fabs(a[i][k]) > std::fabs(a[p][k])) p = i;
    if (!(std::fabs(a[p][k]) > 0.0) || !std::isfinite(a[p][k])) return false;
    pmin = std::fmin(pmin, std::fabs(a[p][k]));
    pmax = std::fmax(pmax, std::fabs(a[p][k]));
    if (p != k)
      for (int j = 0; j < 20; ++j) { double t = a[k][j]; a[k][j] = a[p][j]; a[p][j] = t; }
    double inv = 1.0 / a[k][k];
    for (int j = k; j < 20; ++j) a[k][j] *= inv;
    for (int i = 0; i < 10; ++i) {
      if (i == k || a[i][k] == 0.0) continue;
      double f = a[i][k];
      for (int j = k; j < 20; ++j) a[i][j] -= f * a[k][j];
    }
  }
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 10; ++j) {
      G[10 * i + j] = a[i][10 + j];
      if (!std::isfinite(G[10 * i + j])) return false;
    }
  if (pivot_ratio) *pivot_ratio = pmin / pmax;
  return true;
}

// values (20) and gradients (20 x 3) of the monomials at (x, y, z)
inline void monomials(const double* xyz, double* val, double* grad) {
  double pw[3][4];
  for (int k = 0; k < 3; ++k) {
    pw[k][0] = 1.0;
    pw[k][1] = xyz[k];
    pw[k][2] = xyz[k] * xyz[k];
    pw[k][3] = pw[k][2] * xyz[k];
  }
  for (int m = 0; m < 20; ++m) {
    const int* e = kExp[m];
    double f0 = pw[0][e[0]], f1 = pw[1][e[1]], f2 = pw[2][e[2]];
    val[m] = f0 * f1 * f2;
    if (grad) {
      double d0 = e[0] ? e[0] * pw[0][e[0] - 1] : 0.0;
      double d1 = e[1] ? e[1] * pw[1][e[1] - 1] : 0.0;
      double d2 = e[2] ? e[2] * pw[2][e[2] - 1] : 0.0;
      grad[3 * m] = d0 * f1 * f2;
      grad[3 * m + 1] = f0 * d1 * f2;
      grad[3 * m + 2] = f0 * f1 * d2;
    }
  }
}

inline double residual(const double* A, const double* xyz, double* f, double* J) {
  double val[20], grad[60];
  monomials(xyz, val, J ? grad : nullptr);
  double s = 0.0;
  for (int r = 0; r < 10; ++r) {
    double acc = 0.0, j0 = 0.0, j1 = 0.0, j2 = 0.0;
    for (int m = 0; m < 20; ++m) {
      acc += A[20 * r + m] * val[m];
      if (J) {
        j0 += A[20 * r + m] * grad[3 * m];
        j1 += A[20 * r + m] * grad[3 * m + 1];
        j2 += A[20 * r + m] * grad[3 * m + 2];
      }
    }
    f[r] = acc;
    if (J) { J[3 * r] = j0; J[3 * r + 1] = j1; J[3 * r + 2] = j2; }
    s += acc * acc;
  }
  return s;
}

// One Gauss-Newton step on the ten cubics, kept when it does not increase the residual.
// Returns true when the step was kept and at least halved the residual (another step may
// still gain: the roots of ill-conditioned samples, e.g. a baseline of 1e-3 of the depth,
// converge over several steps, well-conditioned ones reach rounding in one).
inline bool polish(const double* A, double* xyz) {
  double f[10], J[30];
  double c0 = residual(A, xyz, f, J);
  double H[9] = {}, g[3] = {};
  for (int r = 0; r < 10; ++r)
    for (int i = 0; i < 3; ++i) {
      g[i] += J[3 * r + i] * f[r];
      for (int j = 0; j < 3; ++j) H[3 * i + j] += J[3 * r + i] * J[3 * r + j];
    }
  la::Mat3 Hm, Hi;
  for (int i = 0; i < 9; ++i) Hm.a[i] = H[i];
  if (!(std::fabs(la::det(Hm)) > 1e-300) || !la::inverse(Hm, Hi)) return false;
  double nx[3];
  for (int i = 0; i < 3; ++i) nx[i] = xyz[i] - (Hi.a[3 * i] * g[0] + Hi.a[3 * i + 1] * g[1] + Hi.a[3 * i + 2] * g[2]);
  double fn[10];
  double c1 = residual(A, nx, fn, nullptr);
  if (!(std::isfinite(c1) && c1 <= c0)) return false;
  for (int i = 0; i < 3; ++i) xyz[i] = nx[i];
  return c1 < 0.5 * c0;
}

// c (degree da + db) = a (degree da) * b (degree db), coefficients low -> high
inline void poly_mul(const double* a, int da, const double* b, int db, double* c) {
  for (int i = 0; i <= da + db; ++i) c[i] = 0.0;
  for (int i = 0; i <= da; ++i)
    for (int j = 0; j <= db; ++j) c[i + j] += a[i] * b[j];
}

// The hidden-variable matrix B(z) (3 x 3, entries polynomials in z of degree 3, 3, 4 by
// column) from the eliminated rows G (10 x 10, Nister order): row i is <e> - z <f> with
// (e, f) = (x^2 z, x^2), (y^2 z, y^2), (x y z, x y). Column x gathers b's x z^2, x z, x;
// column y its y z^2, y z, y; column 1 its z^3, z^2, z, 1. P[i][c] has 5 coefficients
// (low -> high; the unused top one is 0 for c < 2).
inline void hidden_matrix(const double* G, double P[3][3][5]) {
  for (int i = 0; i < 3; ++i) {
    const double* e = G + 10 * (4 + 2 * i);
    const double* f = G + 10 * (5 + 2 * i);
    for (int c = 0; c < 2; ++c) {  // x (b 0..2) and y (b 3..5)
      const int o = 3 * c;
      P[i][c][0] = e[o + 2];
      P[i][c][1] = e[o + 1] - f[o + 2];
      P[i][c][2] = e[o] - f[o + 1];
      P[i][c][3] = -f[o];
      P[i][c][4] = 0.0;
    }
    P[i][2][0] = e[9];
    P[i][2][1] = e[8] - f[9];
    P[i][2][2] = e[7] - f[8];
    P[i][2][3] = e[6] - f[7];
    P[i][2][4] = -f[6];
  }
}

// det B(z): the degree-10 polynomial (11 coefficients, low -> high) by the cofactor
// expansion along the first row.
inline void hidden_det(const double P[3][3][5], double* coef) {
  constexpr int dg[3] = {3, 3, 4};
  double m[3][8];  // minors of row 0: m[c] = det of rows 1, 2 without column c
  for (int c = 0; c < 3; ++c) {
    const int j = c == 0 ? 1 : 0, k = c == 2 ? 1 : 2;
    double u[8], v[8];
    poly_mul(P[1][j], dg[j], P[2][k], dg[k], u);
    poly_mul(P[1][k], dg[k], P[2][j], dg[j], v);
    for (int d = 0; d <= dg[j] + dg[k]; ++d) m[c][d] = u[d] - v[d];
    for (int d = dg[j] + dg[k] + 1; d < 8; ++d) m[c][d] = 0.0;
  }
  for (int d = 0; d <= 10; ++d) coef[d] = 0.0;
  for (int c = 0; c < 3; ++c) {
    const int dm = 10 - dg[c];
    double t[11];
    poly_mul(P[0][c], dg[c], m[c], dm, t);
    const double s = c == 1 ? -1.0 : 1.0;
    for (int d = 0; d <= 10; ++d) coef[d] += s * t[d];
  }
}

// Newton steps on f(z) = det B(z) evaluated from B(z) itself (not from the expanded
// coefficients, which lose digits to cancellation): f' = tr(adj B(z) B'(z)) (Jacobi).
inline double refine_z(const double P[3][3][5], double z, int steps) {
  for (int it = 0; it < steps; ++it) {
    double M[3][3], D[3][3];
    for (int i = 0; i < 3; ++i)
      for (int c = 0; c < 3; ++c) {
        const double* q = P[i][c];
        const int d = c < 2 ? 3 : 4;
        double v = q[d], dv = 0.0;
        for (int k = d - 1; k >= 0; --k) { dv = dv * z + v; v = v * z + q[k]; }
        M[i][c] = v;
        D[i][c] = dv;
      }
    double adj[3][3];  // adj[c][i] = cofactor (i, c)
    for (int i = 0; i < 3; ++i)
      for (int c = 0; c < 3; ++c) {
        const int i1 = (i + 1) % 3, i2 = (i + 2) % 3, c1 = (c + 1) % 3, c2 = (c + 2) % 3;
        adj[c][i] = M[i1][c1] * M[i2][c2] - M[i1][c2] * M[i2][c1];
      }
    const double f = M[0][0] * adj[0][0] + M[0][1] * adj[1][0] + M[0][2] * adj[2][0];
    double df = 0.0;
    for (int i = 0; i < 3; ++i)
      for (int c = 0; c < 3; ++c) df += adj[c][i] * D[i][c];
    if (!(std::fabs(df) > 0.0)) break;
    const double zn = z - f / df;
    if (!std::isfinite(zn)) break;
    z = zn;
  }
  return z;
}

// (x, y) at a root z of det B(z): [x, y, 1] spans the null space of B(z), taken as the
// largest cross product of two of its rows. False when B(z) has rank < 2 or the null
// vector has no finite (x, y).
inline bool xy_at(const double P[3][3][5], double z, double* xyz) {
  double M[3][3];
  for (int i = 0; i < 3; ++i)
    for (int c = 0; c < 3; ++c) M[i][c] = tv::poly_eval(P[i][c], c < 2 ? 3 : 4, z);
  double best = -1.0, v[3] = {0, 0, 0};
  for (int r = 0; r < 3; ++r) {
    const double* a = M[r];
    const double* b = M[(r + 1) % 3];
    const double w[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    const double n = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    if (n > best) { best = n; v[0] = w[0]; v[1] = w[1]; v[2] = w[2]; }
  }
  if (!(best > 0.0) || !(std::fabs(v[2]) > 1e-12 * std::sqrt(best))) return false;
  xyz[0] = v[0] / v[2];
  xyz[1] = v[1] / v[2];
  xyz[2] = z;
  return std::isfinite(xyz[0]) && std::isfinite(xyz[1]);
}

// ---- fallback: the Stewenius action matrix (as gavision/solvers/essential5.py), used when
// the elimination of Nister's block (which includes the quadratics x^2, y^2, x y) is
// ill-conditioned (near-planar scenes with a tiny baseline: measured median constraint
// residual 1e-4 on the hidden-variable path vs 6e-11 on this one). The cubic block of the
// Stewenius order stays well conditioned there.
// Stewenius' order: the ten cubics, then b = [x^2, xy, y^2, xz, yz, z^2, x, y, z, 1]
constexpr int kStew[20][3] = {{3, 0, 0}, {2, 1, 0}, {1, 2, 0}, {0, 3, 0}, {2, 0, 1}, {1, 1, 1}, {0, 2, 1},
                              {1, 0, 2}, {0, 1, 2}, {0, 0, 3}, {2, 0, 0}, {1, 1, 0}, {0, 2, 0}, {1, 0, 1},
                              {0, 1, 1}, {0, 0, 2}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {0, 0, 0}};
struct StewPerm {
  int p[20];  // column j of the Stewenius order as an index into kExp
  constexpr StewPerm() : p() {
    for (int j = 0; j < 20; ++j) p[j] = find_mono(kExp, kStew[j][0], kStew[j][1], kStew[j][2]);
  }
};
inline constexpr StewPerm kStewPerm{};
// below this min / max pivot ratio of Nister's elimination the fallback runs (generic
// samples measured at 1e-2 .. 0.3, the ill-conditioned ones at 1e-7 .. 2e-4)
constexpr double kFallbackPivotRatio = 1e-3;

// Characteristic polynomial det(lambda I - M) (coefficients c[0..10], c[10] = 1) of a
// 10 x 10 matrix: Householder reduction to upper Hessenberg form, then
// p_k = (l - h_kk) p_{k-1} - sum_{i<k} h_ik (prod_{j=i+1..k} h_{j,j-1}) p_{i-1}.
inline void charpoly10(const double* Min, double* coef) {
  constexpr int n = 10;
  double h[n][n];
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) h[i][j] = Min[n * i + j];
  for (int k = 0; k < n - 2; ++k) {
    double alpha = 0.0;
    for (int i = k + 1; i < n; ++i) alpha += h[i][k] * h[i][k];
    alpha = std::sqrt(alpha);
    if (alpha == 0.0) continue;
    if (h[k + 1][k] > 0) alpha = -alpha;
    double v[n] = {};
    for (int i = k + 1; i < n; ++i) v[i] = h[i][k];
    v[k + 1] -= alpha;
    double vv = 0.0;
    for (int i = k + 1; i < n; ++i) vv += v[i] * v[i];
    if (vv == 0.0) continue;
    // H <- (I - 2 v v^T / vv) H (I - 2 v v^T / vv)
    for (int j = 0; j < n; ++j) {
      double s = 0.0;
      for (int i = k + 1; i < n; ++i) s += v[i] * h[i][j];
      s *= 2.0 / vv;
      for (int i = k + 1; i < n; ++i) h[i][j] -= s * v[i];
    }
    for (int i = 0; i < n; ++i) {
      double s = 0.0;
      for (int j = k + 1; j < n; ++j) s += h[i][j] * v[j];
      s *= 2.0 / vv;
      for (int j = k + 1; j < n; ++j) h[i][j] -= s * v[j];
    }
  }
  double p[n + 1][n + 1] = {};  // p[k]: coefficients (low -> high) of p_k
  p[0][0] = 1.0;
  for (int k = 1; k <= n; ++k) {
    const double hkk = h[k - 1][k - 1];
    for (int d = 0; d < k; ++d) {
      p[k][d + 1] += p[k - 1][d];
      p[k][d] -= hkk * p[k - 1][d];
    }
    double prod = 1.0;
    for (int i = k - 1; i >= 1; --i) {
      prod *= h[i][i - 1];  // h_{i+1, i} in 1-based indexing
      const double f = h[i - 1][k - 1] * prod;
      if (f == 0.0) continue;
      for (int d = 0; d < i; ++d) p[k][d] -= f * p[i - 1][d];
    }
  }
  for (int d = 0; d <= n; ++d) coef[d] = p[n][d];
}

// Fallback path: (y, z) of the solution with first coordinate x (a real eigenvalue of the
// action matrix), G eliminated in the Stewenius order kStew.
// The six cubics with a factor x (x^3, x^2 y, x y^2, x^2 z, x y z, x z^2 = -G_i b) are, at
// fixed x, linear in m = (y^2, y z, z^2, y, z, 1): A6(x) m = 0 (6 x 6, singular at a
// root); its null vector (Gauss-Jordan, full pivoting) gives y = m3 / m5, z = m4 / m5.
// This replaces the 10 x 10 null vector of M - x I (a third of the cost per root).
inline bool yz_at(const double* G, double x, double* xyz) {
  // rows of G (the cubic monomials of kExp[0..9]) and the LHS monomial's place in m
  constexpr int rows[6] = {0, 1, 2, 4, 5, 7};
  // LHS x^3 -> 1 (x^3), x^2 y -> y (x^2), x y^2 -> y^2 (x), x^2 z -> z (x^2), x y z -> yz (x), x z^2 -> z^2 (x)
  constexpr int lhs_col[6] = {5, 3, 0, 4, 1, 2};
  const double x2 = x * x;
  const double lhs_coef[6] = {x2 * x, x2, x, x2, x, x};
  double A[36];
  for (int k = 0; k < 6; ++k) {
    const double* g = G + 10 * rows[k];
    double* a = A + 6 * k;
    // b = [x^2, xy, y^2, xz, yz, z^2, x, y, z, 1] in the monomials m
    a[0] = g[2];
    a[1] = g[4];
    a[2] = g[5];
    a[3] = g[1] * x + g[7];
    a[4] = g[3] * x + g[8];
    a[5] = g[0] * x2 + g[6] * x + g[9];
    a[lhs_col[k]] += lhs_coef[k];
  }
  double v[6];
  tv::null_space<6, 6, 5>(A, v);
  if (!(std::fabs(v[5]) > 1e-12 * (std::fabs(v[3]) + std::fabs(v[4]) + std::fabs(v[5])))) return false;
  xyz[0] = x;
  xyz[1] = v[3] / v[5];
  xyz[2] = v[4] / v[5];
  return std::isfinite(xyz[1]) && std::isfinite(xyz[2]);
}

// x roots of the fallback: the real eigenvalues of the action matrix of multiplication by x
// (roots of its characteristic polynomial); (x, y, z) written to xyz (3 per root).
inline int action_solutions(const double* A, double* xyz) {
  double As[200];
  for (int r = 0; r < 10; ++r)
    for (int j = 0; j < 20; ++j) As[20 * r + j] = A[20 * r + kStewPerm.p[j]];
  double G[100];
  if (!eliminate(As, G)) return 0;
  double M[100] = {};
  const int act_cubic[6][2] = {{0, 0}, {1, 1}, {2, 2}, {3, 4}, {4, 5}, {5, 7}};
  const int act_basis[4][2] = {{6, 0}, {7, 1}, {8, 3}, {9, 6}};
  for (auto& ic : act_cubic)
    for (int j = 0; j < 10; ++j) M[10 * ic[0] + j] = -G[10 * ic[1] + j];
  for (auto& ij : act_basis) M[10 * ij[0] + ij[1]] = 1.0;
  double coef[11];
  charpoly10(M, coef);
  double roots[10];
  const int nr = tv::real_roots(coef, 10, roots);
  int count = 0;
  for (int r = 0; r < nr; ++r)
    if (yz_at(G, roots[r], xyz + 3 * count)) ++count;
  return count;
}

// All essential matrices through five correspondences x1, x2 (5 x 3 each, any non-zero
// scale per point, element type T). Writes up to 10 unit-norm E (row-major 3 x 3) and
// returns their number.
template <class T>
inline int solve(const T* x1, const T* x2, Mat3* Es, int polish_steps = 1) {
  double rows[5 * 9];
  for (int k = 0; k < 5; ++k) {
    double a[3], b[3];
    double na = 0.0, nb = 0.0;
    for (int i = 0; i < 3; ++i) {
      a[i] = double(x1[3 * k + i]);
      b[i] = double(x2[3 * k + i]);
      na += a[i] * a[i];
      nb += b[i] * b[i];
    }
    na = std::sqrt(na);
    nb = std::sqrt(nb);
    if (!(na > 0) || !(nb > 0)) return 0;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) rows[9 * k + 3 * i + j] = (b[i] / nb) * (a[j] / na);
  }
  double basis[4 * 9];
  if (tv::null_space<5, 9>(rows, basis) != 0) return 0;
  // Re-mix the orthonormal basis by a fixed generic 4 x 4 orthogonal matrix (the Q of a
  // seeded Gaussian matrix). The affine chart W + x X + y Y + z Z misses every E orthogonal
  // to W and is ill-conditioned near them; the pivoted null space gives a W tied to the
  // coordinate axes, so structured motions (forward: E with zero third row and column)
  // sit near that complement. Measured (noise-free, 4000 problems): forward motion 0.988 ->
  // 1.000 of the ground truths found to 1e-4, the other regimes within 1 %.
  {
    constexpr double Q[16] = {-0.27198917008034473, 0.91417563888314579, 0.21754656299593678, 0.20731204875803041,
                              -0.71255282058048874, -0.097773964044835071, -0.66660807488555629, 0.1958121659527865,
                              -0.28693367853545837, 0.12775206584680221, 0.0091062250101214964, -0.94935006739350347,
                              0.57962007674329663, 0.37202494929698671, -0.71289848091582608, -0.13196120507397927};
    double nb[36];
    for (int r = 0; r < 4; ++r)
      for (int i = 0; i < 9; ++i)
        nb[9 * r + i] = Q[4 * r] * basis[i] + Q[4 * r + 1] * basis[9 + i] + Q[4 * r + 2] * basis[18 + i] +
                        Q[4 * r + 3] * basis[27 + i];
    for (int i = 0; i < 36; ++i) basis[i] = nb[i];
  }
  double A[200];
  constraints(basis, A);
  double G[100], ratio = 0.0;
  const bool nister = eliminate(A, G, &ratio) && ratio >= kFallbackPivotRatio;
  double sols[3 * MAX_SOLUTIONS];
  int nsol = 0;
  if (nister) {
    double P[3][3][5];
    hidden_matrix(G, P);
    double coef[11];
    hidden_det(P, coef);
    double roots[10];
    const int nr = tv::real_roots(coef, 10, roots);
    for (int r = 0; r < nr; ++r)
      if (xy_at(P, refine_z(P, roots[r], 1), sols + 3 * nsol)) ++nsol;
  } else {
    nsol = action_solutions(A, sols);
  }
  int count = 0;
  for (int r = 0; r < nsol; ++r) {
    double* xyz = sols + 3 * r;
    for (int s = 0; s < polish_steps; ++s)
      if (!polish(A, xyz)) break;  // converged (or no longer improving)
    Mat3 E;
    for (int i = 0; i < 9; ++i) E.a[i] = xyz[0] * basis[i] + xyz[1] * basis[9 + i] + xyz[2] * basis[18 + i] + basis[27 + i];
    double n = tv::frob(E);
    if (!(n > 0) || !std::isfinite(n)) continue;
    for (double& x : E.a) x /= n;
    Es[count++] = E;
    if (count == MAX_SOLUTIONS) break;
  }
  return count;
}

// Relative poses through five correspondences: for every E of `solve`, the decomposition
// E = [t]x R with all five points in front of both cameras (triangulate.h). Returns the
// number of poses written.
template <class T>
inline int relative_poses(const T* x1, const T* x2, Mat3* Rs, Vec3* ts, int polish_steps = 1) {
  Mat3 Es[MAX_SOLUTIONS];
  int ne = solve(x1, x2, Es, polish_steps);
  Vec3 a[5], b[5];
  for (int k = 0; k < 5; ++k) {
    a[k] = {double(x1[3 * k]), double(x1[3 * k + 1]), double(x1[3 * k + 2])};
    b[k] = {double(x2[3 * k]), double(x2[3 * k + 1]), double(x2[3 * k + 2])};
  }
  int count = 0;
  for (int e = 0; e < ne; ++e) {
    Mat3 R;
    Vec3 t;
    int nf = triangulate::pose_from_essential(Es[e], a, b, 5, R, t);
    if (nf == 5) {
      Rs[count] = R;
      ts[count] = t;
      ++count;
    }
  }
  return count;
}

}  // namespace essential5
}  // namespace gv
