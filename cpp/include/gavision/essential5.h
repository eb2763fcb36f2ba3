// Minimal relative pose: the five-point essential-matrix solver.
//
// Problem. Five correspondences of bearings / homogeneous normalised points x1_k, x2_k
// (cam2_from_cam1, X2 = R X1 + t); every essential matrix E = [t]x R with
//     x2_k^T E x1_k = 0,   k = 0..4.
//
// Method (Stewenius, Engels & Nister, "Recent developments on direct relative orientation",
// ISPRS J. Photogramm. 2006; Nister, "An efficient solution to the five-point relative pose
// problem", PAMI 2004), as gavision/solvers/essential5.py:
// * the five epipolar rows span a 4-dimensional null space E = x X + y Y + z Z + W
//   (orthonormal basis, two_view_common.h null_space);
// * det E = 0 and 2 E E^T E - tr(E E^T) E = 0 are ten cubics in (x, y, z) over 20 monomials;
//   eliminating the ten cubic monomials (one 10 x 10 solve, G = C3^-1 D) gives the action
//   matrix M of multiplication by x on b = [x^2, xy, y^2, xz, yz, z^2, x, y, z, 1]: M b = x b;
// * the real eigenvalues of M are the x of the solutions. Here they are the real roots of
//   M's characteristic polynomial (Householder reduction to Hessenberg form, then the
//   Hessenberg determinant recurrence), found by the derivative cascade of
//   two_view_common.h; at each root, the six eliminated cubics with a factor x are linear
//   in (y^2, yz, z^2, y, z, 1), whose 6 x 6 null vector gives (y, z) (yz_at);
// * one Gauss-Newton step on the ten cubics polishes every root (kept only if it lowers
//   the residual), E = x X + y Y + z Z + W scaled to unit Frobenius norm.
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

// the 20 monomials: 10 cubics, then the quotient basis b (exponents of x, y, z)
constexpr int kExp[20][3] = {{3, 0, 0}, {2, 1, 0}, {1, 2, 0}, {0, 3, 0}, {2, 0, 1}, {1, 1, 1}, {0, 2, 1},
                             {1, 0, 2}, {0, 1, 2}, {0, 0, 3}, {2, 0, 0}, {1, 1, 0}, {0, 2, 0}, {1, 0, 1},
                             {0, 1, 1}, {0, 0, 2}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {0, 0, 0}};
// linear monomials x, y, z, 1 as indices into kExp
constexpr int kLin[4] = {16, 17, 18, 19};

inline int mono_index(int a, int b, int c) {
  for (int i = 0; i < 20; ++i)
    if (kExp[i][0] == a && kExp[i][1] == b && kExp[i][2] == c) return i;
  return -1;
}

struct Tables {
  int ll[4][4];  // linear x linear -> index into the quadratic basis (kExp[10..19]) minus 10
  int ql[10][4];  // basis x linear -> index into all 20
  Tables() {
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) {
        const int* a = kExp[kLin[i]];
        const int* b = kExp[kLin[j]];
        ll[i][j] = mono_index(a[0] + b[0], a[1] + b[1], a[2] + b[2]) - 10;
      }
    for (int i = 0; i < 10; ++i)
      for (int j = 0; j < 4; ++j) {
        const int* a = kExp[10 + i];
        const int* b = kExp[kLin[j]];
        ql[i][j] = mono_index(a[0] + b[0], a[1] + b[1], a[2] + b[2]);
      }
  }
};

inline const Tables& tables() {
  static const Tables t;
  return t;
}

// p (linear, 4) * q (linear, 4) -> out (quadratic, 10), accumulated with factor s
inline void mul_ll(const double* p, const double* q, double* out, double s = 1.0) {
  const Tables& T = tables();
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) out[T.ll[i][j]] += s * p[i] * q[j];
}

// p (quadratic, 10) * q (linear, 4) -> out (cubic, 20), accumulated with factor s
inline void mul_ql(const double* p, const double* q, double* out, double s = 1.0) {
  const Tables& T = tables();
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 4; ++j) out[T.ql[i][j]] += s * p[i] * q[j];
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

// Solve C3 G = D (10 x 10, 10 right-hand sides) by Gaussian elimination with partial
// pivoting; false when C3 is singular (a degenerate sample).
inline bool eliminate(const double* A, double* G) {
  double a[10][20];
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 20; ++j) a[i][j] = A[20 * i + j];
  for (int k = 0; k < 10; ++k) {
    int p = k;
    for (int i = k + 1; i < 10; ++i)
      if (std::fabs(a[i][k]) > std::fabs(a[p][k])) p = i;
    if (!(std::fabs(a[p][k]) > 0.0) || !std::isfinite(a[p][k])) return false;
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
  return true;
}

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
inline void polish(const double* A, double* xyz) {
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
  if (!(std::fabs(la::det(Hm)) > 1e-300) || !la::inverse(Hm, Hi)) return;
  double nx[3];
  for (int i = 0; i < 3; ++i) nx[i] = xyz[i] - (Hi.a[3 * i] * g[0] + Hi.a[3 * i + 1] * g[1] + Hi.a[3 * i + 2] * g[2]);
  double fn[10];
  double c1 = residual(A, nx, fn, nullptr);
  if (std::isfinite(c1) && c1 <= c0)
    for (int i = 0; i < 3; ++i) xyz[i] = nx[i];
}

// (y, z) of the solution with first coordinate x (a real eigenvalue of the action matrix).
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
  double A[200];
  constraints(basis, A);
  double G[100];
  if (!eliminate(A, G)) return 0;
  double M[100] = {};
  const int act_cubic[6][2] = {{0, 0}, {1, 1}, {2, 2}, {3, 4}, {4, 5}, {5, 7}};
  const int act_basis[4][2] = {{6, 0}, {7, 1}, {8, 3}, {9, 6}};
  for (auto& ic : act_cubic)
    for (int j = 0; j < 10; ++j) M[10 * ic[0] + j] = -G[10 * ic[1] + j];
  for (auto& ij : act_basis) M[10 * ij[0] + ij[1]] = 1.0;
  double coef[11];
  charpoly10(M, coef);
  double roots[10];
  int nr = tv::real_roots(coef, 10, roots);
  int count = 0;
  for (int r = 0; r < nr; ++r) {
    double xyz[3];
    if (!yz_at(G, roots[r], xyz)) continue;
    if (!(std::isfinite(xyz[0]) && std::isfinite(xyz[1]) && std::isfinite(xyz[2]))) continue;
    for (int s = 0; s < polish_steps; ++s) polish(A, xyz);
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
