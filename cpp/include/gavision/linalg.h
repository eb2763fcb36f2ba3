// Fixed-size dense algebra on the stack for gavision's kernels: 3-vectors, 3x3 matrices
// (row-major), symmetric 4x4 eigen-decomposition (cyclic Jacobi, the reference for
// degenerate QCP problems), Cholesky / LU solves (Gauss-Newton / LM normal equations),
// Gaussian elimination for null spaces and an n x n cyclic Jacobi (n <= 12).
// No dependencies; every function is header-only, inline and allocation-free.
//
// Conventions: Mat3 m(i, j) = m.a[3 * i + j]; vectors are plain arrays of double.
#pragma once
#include <cmath>
#include <cstddef>
#include <utility>

namespace gv {
namespace la {

struct Vec3 {
  double x, y, z;
};

inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator*(double s, Vec3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
// Same operation order as gavision._kernels._k_cross (a2 b3 - a3 b2, ...).
inline Vec3 cross(Vec3 a, Vec3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline double norm(Vec3 a) { return std::sqrt(dot(a, a)); }

struct Mat3 {
  double a[9];
  double& operator()(int i, int j) { return a[3 * i + j]; }
  double operator()(int i, int j) const { return a[3 * i + j]; }
  Vec3 row(int i) const { return {a[3 * i], a[3 * i + 1], a[3 * i + 2]}; }
  static Mat3 identity() { return {{1, 0, 0, 0, 1, 0, 0, 0, 1}}; }
  static Mat3 from_rows(Vec3 r0, Vec3 r1, Vec3 r2) {
    return {{r0.x, r0.y, r0.z, r1.x, r1.y, r1.z, r2.x, r2.y, r2.z}};
  }
};

inline double det(const Mat3& m) {
  return m.a[0] * (m.a[4] * m.a[8] - m.a[5] * m.a[7]) - m.a[1] * (m.a[3] * m.a[8] - m.a[5] * m.a[6]) +
         m.a[2] * (m.a[3] * m.a[7] - m.a[4] * m.a[6]);
}

inline Mat3 transpose(const Mat3& m) {
  return {{m.a[0], m.a[3], m.a[6], m.a[1], m.a[4], m.a[7], m.a[2], m.a[5], m.a[8]}};
}

inline Mat3 matmul(const Mat3& x, const Mat3& y) {
  Mat3 r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      r.a[3 * i + j] = x.a[3 * i] * y.a[j] + x.a[3 * i + 1] * y.a[3 + j] + x.a[3 * i + 2] * y.a[6 + j];
  return r;
}

inline Vec3 matvec(const Mat3& m, Vec3 v) {
  return {m.a[0] * v.x + m.a[1] * v.y + m.a[2] * v.z, m.a[3] * v.x + m.a[4] * v.y + m.a[5] * v.z,
          m.a[6] * v.x + m.a[7] * v.y + m.a[8] * v.z};
}

// Cofactor matrix C (C_ij = (-1)^(i+j) minor_ij), so adj(M) = C^T and M^-1 = C^T / det M.
inline Mat3 cofactor(const Mat3& m) {
  const double* a = m.a;
  return {{a[4] * a[8] - a[5] * a[7], a[5] * a[6] - a[3] * a[8], a[3] * a[7] - a[4] * a[6],
           a[7] * a[2] - a[8] * a[1], a[8] * a[0] - a[6] * a[2], a[6] * a[1] - a[7] * a[0],
           a[1] * a[5] - a[2] * a[4], a[2] * a[3] - a[0] * a[5], a[0] * a[4] - a[1] * a[3]}};
}

// M^-1; returns false (and leaves out untouched) when det M is exactly 0 or not finite.
inline bool inverse(const Mat3& m, Mat3& out) {
  Mat3 c = cofactor(m);
  double d = m.a[0] * c.a[0] + m.a[1] * c.a[1] + m.a[2] * c.a[2];
  if (!(d != 0.0) || !std::isfinite(d)) return false;
  double inv = 1.0 / d;
  out = transpose(c);
  for (double& x : out.a) x *= inv;
  return true;
}

// ---------------------------------------------------------------------------------------
// Symmetric 4x4: eigen-decomposition by cyclic Jacobi rotations (jacobi_eig below;
// quadratically convergent, accurate to a few eps |A| for every eigenpair, repeated
// eigenvalues included), sorted ascending like LAPACK's eigh. vecs[k] is the eigenvector
// (column k of numpy's eigh).
inline void jacobi_eig(double* A, int n, double* V, int max_sweeps, double rel_tol);

inline void eigh4(const double A[16], double vals[4], double vecs[4][4]) {
  double a[16], v[16];
  for (int i = 0; i < 16; ++i) a[i] = A[i];
  jacobi_eig(a, 4, v, 50, 1e-36);
  int order[4] = {0, 1, 2, 3};
  for (int i = 1; i < 4; ++i)
    for (int j = i; j > 0 && a[5 * order[j]] < a[5 * order[j - 1]]; --j) {
      const int t = order[j];
      order[j] = order[j - 1];
      order[j - 1] = t;
    }
  for (int k = 0; k < 4; ++k) {
    vals[k] = a[5 * order[k]];
    for (int i = 0; i < 4; ++i) vecs[k][i] = v[4 * i + order[k]];
  }
}

// ---------------------------------------------------------------------------------------
// n x n (small n) symmetric positive definite solve by Cholesky, A row-major (only the lower
// triangle is read). Returns false if A is not (numerically) positive definite.
// Lower Cholesky factor L of A; false where a pivot is not above rel_tol times its diagonal
// entry of A (rel_tol = 0: not positive).
template <int N>
inline bool cholesky_factor(const double A[N * N], double L[N][N], double rel_tol = 0.0) {
  for (int i = 0; i < N; ++i)
    for (int j = 0; j <= i; ++j) {
      double s = A[N * i + j];
      for (int k = 0; k < j; ++k) s -= L[i][k] * L[j][k];
      if (i == j) {
        if (!(s > 0.0) || !(s > rel_tol * A[N * i + i])) return false;
        L[i][i] = std::sqrt(s);
      } else {
        L[i][j] = s / L[j][j];
      }
    }
  return true;
}

template <int N>
inline bool cholesky_solve(const double A[N * N], const double b[N], double x[N]) {
  double L[N][N];
  if (!cholesky_factor<N>(A, L)) return false;
  double y[N];
  for (int i = 0; i < N; ++i) {
    double s = b[i];
    for (int k = 0; k < i; ++k) s -= L[i][k] * y[k];
    y[i] = s / L[i][i];
  }
  for (int i = N - 1; i >= 0; --i) {
    double s = y[i];
    for (int k = i + 1; k < N; ++k) s -= L[k][i] * x[k];
    x[i] = s / L[i][i];
  }
  return true;
}

// Inverse of an n x n symmetric positive definite A (row-major) by Cholesky. Returns false
// (inv untouched) where a pivot is not above rel_tol times its diagonal entry (A singular
// to that relative precision).
template <int N>
inline bool cholesky_inverse(const double A[N * N], double inv[N * N], double rel_tol) {
  double L[N][N];
  if (!cholesky_factor<N>(A, L, rel_tol)) return false;
  // inv = L^-T L^-1: first M = L^-1 (lower triangular), then M^T M
  double M[N][N] = {};
  for (int c = 0; c < N; ++c)
    for (int i = c; i < N; ++i) {
      double s = i == c ? 1.0 : 0.0;
      for (int k = c; k < i; ++k) s -= L[i][k] * M[k][c];
      M[i][c] = s / L[i][i];
    }
  for (int i = 0; i < N; ++i)
    for (int j = 0; j <= i; ++j) {
      double s = 0.0;
      for (int k = i; k < N; ++k) s += M[k][i] * M[k][j];
      inv[N * i + j] = inv[N * j + i] = s;
    }
  return true;
}

inline bool cholesky6_solve(const double A[36], const double b[6], double x[6]) {
  return cholesky_solve<6>(A, b, x);
}

// ---------------------------------------------------------------------------------------
// x = A^-1 b (n x n, row-major) by Gaussian elimination with partial (row) pivoting; no
// check of the pivots (a singular A gives inf / NaN).
template <int N>
inline void lu_solve(const double Ain[N * N], const double bin[N], double x[N]) {
  double A[N * N], b[N];
  for (int i = 0; i < N * N; ++i) A[i] = Ain[i];
  for (int i = 0; i < N; ++i) b[i] = bin[i];
  for (int c = 0; c < N; ++c) {
    int p = c;
    for (int r = c + 1; r < N; ++r)
      if (std::fabs(A[N * r + c]) > std::fabs(A[N * p + c])) p = r;
    if (p != c) {
      for (int k = 0; k < N; ++k) std::swap(A[N * c + k], A[N * p + k]);
      std::swap(b[c], b[p]);
    }
    const double piv = A[N * c + c];
    for (int r = c + 1; r < N; ++r) {
      const double fct = A[N * r + c] / piv;
      for (int k = c; k < N; ++k) A[N * r + k] -= fct * A[N * c + k];
      b[r] -= fct * b[c];
    }
  }
  for (int i = N - 1; i >= 0; --i) {
    double s = b[i];
    for (int k = i + 1; k < N; ++k) s -= A[N * i + k] * x[k];
    x[i] = s / A[N * i + i];
  }
}

// Normal equations A x = b of LM: Cholesky, else (A not positive definite) lu_solve.
template <int N>
inline void normal_solve(const double A[N * N], const double b[N], double x[N]) {
  if (!cholesky_solve<N>(A, b, x)) lu_solve<N>(A, b, x);
}

// Forward elimination with partial (row) pivoting of the first `cols` columns of an m x n
// A (row-major, in place): A becomes upper trapezoidal there. False where a pivot is zero
// or not finite (the columns are dependent).
inline bool eliminate(double* A, int m, int n, int cols) {
  for (int k = 0; k < cols; ++k) {
    int p = k;
    double best = std::fabs(A[n * k + k]);
    for (int r = k + 1; r < m; ++r) {
      const double a = std::fabs(A[n * r + k]);
      if (a > best) { best = a; p = r; }
    }
    if (!(best > 0.0) || !std::isfinite(best)) return false;
    if (p != k)
      for (int c = k; c < n; ++c) std::swap(A[n * k + c], A[n * p + c]);
    const double ip = 1.0 / A[n * k + k];
    for (int r = k + 1; r < m; ++r) {
      const double fct = A[n * r + k] * ip;
      if (fct == 0.0) continue;
      for (int c = k + 1; c < n; ++c) A[n * r + c] -= fct * A[n * k + c];
    }
  }
  return true;
}

// Back substitution on the upper trapezoidal rows 0..cols-1 of an eliminated m x n A:
// given x[cols..n-1], solves rows cols-1..0 of A x = 0 for x[0..cols-1].
inline void back_substitute(const double* A, int n, int cols, double* x) {
  for (int k = cols - 1; k >= 0; --k) {
    double s = 0.0;
    for (int c = k + 1; c < n; ++c) s += A[n * k + c] * x[c];
    x[k] = -s / A[n * k + k];
  }
}

// Cyclic Jacobi eigen-decomposition of a symmetric n x n A (row-major, in place; n <= 12):
// on return A's diagonal holds the eigenvalues (unsorted) and V's columns the eigenvectors
// (V[n * r + c], set here). Sweeps stop once the squared off-diagonal mass is at most
// rel_tol times the squared diagonal one (or not finite), at most max_sweeps of them.
inline void jacobi_eig(double* A, int n, double* V, int max_sweeps, double rel_tol) {
  for (int i = 0; i < n * n; ++i) V[i] = 0.0;
  for (int i = 0; i < n; ++i) V[n * i + i] = 1.0;
  for (int sweep = 0; sweep < max_sweeps; ++sweep) {
    double off = 0.0, diag = 0.0;
    for (int p = 0; p < n; ++p) {
      diag += A[n * p + p] * A[n * p + p];
      for (int q = p + 1; q < n; ++q) off += A[n * p + q] * A[n * p + q];
    }
    if (!(off > rel_tol * diag) || !std::isfinite(off)) break;
    for (int p = 0; p < n - 1; ++p)
      for (int q = p + 1; q < n; ++q) {
        const double apq = A[n * p + q];
        if (apq == 0.0) continue;
        const double theta = (A[n * q + q] - A[n * p + p]) / (2.0 * apq);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < n; ++k) {
          const double akp = A[n * k + p], akq = A[n * k + q];
          A[n * k + p] = c * akp - s * akq;
          A[n * k + q] = s * akp + c * akq;
        }
        for (int k = 0; k < n; ++k) {
          const double apk = A[n * p + k], aqk = A[n * q + k];
          A[n * p + k] = c * apk - s * aqk;
          A[n * q + k] = s * apk + c * aqk;
        }
        for (int k = 0; k < n; ++k) {
          const double vkp = V[n * k + p], vkq = V[n * k + q];
          V[n * k + p] = c * vkp - s * vkq;
          V[n * k + q] = s * vkp + c * vkq;
        }
      }
  }
}

}  // namespace la
}  // namespace gv
