// Small fixed-size helpers of the PnP kernels (P3P, LM, RANSAC): 3-vectors, 3x3 row-major
// matrices, the rotor <-> matrix conversions of gavision/_kernels.py, Rodrigues, and a
// 6x6 Cholesky solve on the stack. Kept separate from linalg.h (owned by the rigid
// kernels) so the two families never conflict.
//
// Conventions (docs/conventions.md): rotor components (w, b23, b31, b12); the Hamilton
// quaternion of the same rotation is (w, -b23, -b31, -b12); x_cam = R X R~ + t.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <utility>

namespace gv {
namespace pnp {

struct V3 {
  double x, y, z;
};
inline V3 operator+(V3 a, V3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline V3 operator-(V3 a, V3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline V3 operator*(double s, V3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline V3 operator-(V3 a) { return {-a.x, -a.y, -a.z}; }
inline double dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline V3 cross(V3 a, V3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline V3 div(V3 a, double s) { return {a.x / s, a.y / s, a.z / s}; }

// Row-major 3x3.
struct M3 {
  double m[9];
};
inline V3 mul(const M3& M, V3 v) {
  const double* m = M.m;
  return {m[0] * v.x + m[1] * v.y + m[2] * v.z, m[3] * v.x + m[4] * v.y + m[5] * v.z,
          m[6] * v.x + m[7] * v.y + m[8] * v.z};
}
inline V3 mul_t(const M3& M, V3 v) {  // M^T v
  const double* m = M.m;
  return {m[0] * v.x + m[3] * v.y + m[6] * v.z, m[1] * v.x + m[4] * v.y + m[7] * v.z,
          m[2] * v.x + m[5] * v.y + m[8] * v.z};
}
inline M3 mul(const M3& A, const M3& B) {
  M3 C;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      C.m[3 * i + j] = A.m[3 * i] * B.m[j] + A.m[3 * i + 1] * B.m[3 + j] + A.m[3 * i + 2] * B.m[6 + j];
  return C;
}
inline M3 identity3() { return {{1, 0, 0, 0, 1, 0, 0, 0, 1}}; }

struct Rot4 {
  double w, b1, b2, b3;
};
inline Rot4 identity_rotor() { return {1.0, 0.0, 0.0, 0.0}; }

// Rotation matrix of (not necessarily unit) rotor components: _kernels._k_matrix.
inline M3 rotor_to_matrix(Rot4 r) {
  const double sc = 2.0 / (r.w * r.w + r.b1 * r.b1 + r.b2 * r.b2 + r.b3 * r.b3);
  const double x = r.b1 * sc, y = r.b2 * sc, z = r.b3 * sc;
  const double xx = r.b1 * x, yy = r.b2 * y, zz = r.b3 * z;
  const double xy = r.b1 * y, xz = r.b1 * z, yz = r.b2 * z;
  const double wx = r.w * x, wy = r.w * y, wz = r.w * z;
  return {{1.0 - (yy + zz), xy + wz, xz - wy, xy - wz, 1.0 - (xx + zz), yz + wx, xz + wy,
           yz - wx, 1.0 - (xx + yy)}};
}

// Shepperd's method, branch-free in the reference (_kernels._k_shepperd): the candidate
// with the largest diagonal (first on ties), normalised, scalar part >= 0.
inline Rot4 matrix_to_rotor(const M3& M) {
  const double* m = M.m;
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
    if (c[j][j] > best) { best = c[j][j]; k = j; }
  const double w = c[k][0], x = c[k][1], y = c[k][2], z = c[k][3];
  double f = 1.0 / std::sqrt(w * w + x * x + y * y + z * z);
  if (w < 0) f = -f;
  return {w * f, -x * f, -y * f, -z * f};
}

inline Rot4 normalize(Rot4 r) {
  const double f = 1.0 / std::sqrt(r.b1 * r.b1 + r.b2 * r.b2 + r.b3 * r.b3 + r.w * r.w);
  return {r.w * f, r.b1 * f, r.b2 * f, r.b3 * f};
}

// Rodrigues: the rotation exp(-I w / 2) as a matrix (absolute_pose._matrix_from_rotvec).
inline M3 matrix_from_rotvec(double w1, double w2, double w3) {
  const double th2 = w1 * w1 + w2 * w2 + w3 * w3;
  const double th = std::sqrt(th2);
  double a, b;
  if (th < 1e-4) {
    a = 1.0 - th2 / 6.0;
    b = 0.5 - th2 / 24.0;
  } else {
    a = std::sin(th) / th;
    b = (1.0 - std::cos(th)) / (th * th);
  }
  const double d = 1.0 - b * th2;
  return {{d + b * w1 * w1, -a * w3 + b * w1 * w2, a * w2 + b * w1 * w3,
           a * w3 + b * w2 * w1, d + b * w2 * w2, -a * w1 + b * w2 * w3,
           -a * w2 + b * w3 * w1, a * w1 + b * w3 * w2, d + b * w3 * w3}};
}

inline bool finite(double x) { return std::isfinite(x); }

// Solves A x = b for a symmetric positive definite 6x6 A (lower Cholesky, on the stack).
// Returns false (x untouched) when a pivot is not positive or not finite.
inline bool cholesky_solve6(const double A[36], const double b[6], double x[6]) {
  double L[36];
  for (int i = 0; i < 6; ++i) {
    for (int j = 0; j <= i; ++j) {
      double s = A[6 * i + j];
      for (int k = 0; k < j; ++k) s -= L[6 * i + k] * L[6 * j + k];
      if (i == j) {
        if (!(s > 0.0) || !std::isfinite(s)) return false;
        L[6 * i + i] = std::sqrt(s);
      } else {
        L[6 * i + j] = s / L[6 * j + j];
      }
    }
  }
  double y[6];
  for (int i = 0; i < 6; ++i) {
    double s = b[i];
    for (int k = 0; k < i; ++k) s -= L[6 * i + k] * y[k];
    y[i] = s / L[6 * i + i];
  }
  for (int i = 5; i >= 0; --i) {
    double s = y[i];
    for (int k = i + 1; k < 6; ++k) s -= L[6 * k + i] * x[k];
    x[i] = s / L[6 * i + i];
  }
  return true;
}

// Gaussian elimination with partial pivoting (the fallback when Cholesky refuses, e.g. an
// indefinite matrix from rounding): mirrors what numpy.linalg.solve (LU) would return.
inline void lu_solve6(const double Ain[36], const double bin[6], double x[6]) {
  double A[36], b[6];
  for (int i = 0; i < 36; ++i) A[i] = Ain[i];
  for (int i = 0; i < 6; ++i) b[i] = bin[i];
  for (int c = 0; c < 6; ++c) {
    int p = c;
    for (int r = c + 1; r < 6; ++r)
      if (std::fabs(A[6 * r + c]) > std::fabs(A[6 * p + c])) p = r;
    if (p != c) {
      for (int k = 0; k < 6; ++k) std::swap(A[6 * c + k], A[6 * p + k]);
      std::swap(b[c], b[p]);
    }
    const double piv = A[6 * c + c];
    for (int r = c + 1; r < 6; ++r) {
      const double f = A[6 * r + c] / piv;
      for (int k = c; k < 6; ++k) A[6 * r + k] -= f * A[6 * c + k];
      b[r] -= f * b[c];
    }
  }
  for (int i = 5; i >= 0; --i) {
    double s = b[i];
    for (int k = i + 1; k < 6; ++k) s -= A[6 * i + k] * x[k];
    x[i] = s / A[6 * i + i];
  }
}

// Inverse of a symmetric 6x6 matrix by cyclic Jacobi rotations (A = V diag(lam) V^T,
// A^-1 = V diag(1 / lam) V^T). Returns false (inv untouched) when A is not finite, not
// positive definite, or its condition number lam_max / lam_min is not below max_cond
// (numpy.linalg.cond's 2-norm condition number for a symmetric positive definite A).
inline bool sym6_inverse(const double Ain[36], double max_cond, double inv[36]) {
  double a[6][6], v[6][6];
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) {
      a[i][j] = Ain[6 * i + j];
      v[i][j] = i == j ? 1.0 : 0.0;
      if (!std::isfinite(a[i][j])) return false;
    }
  for (int sweep = 0; sweep < 50; ++sweep) {
    double off = 0.0, diag = 0.0;
    for (int p = 0; p < 6; ++p) {
      diag += a[p][p] * a[p][p];
      for (int q = p + 1; q < 6; ++q) off += a[p][q] * a[p][q];
    }
    if (!(off > 1e-32 * diag)) break;
    for (int p = 0; p < 5; ++p)
      for (int q = p + 1; q < 6; ++q) {
        const double apq = a[p][q];
        if (apq == 0.0) continue;
        const double theta = (a[q][q] - a[p][p]) / (2.0 * apq);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < 6; ++k) {
          const double akp = a[k][p], akq = a[k][q];
          a[k][p] = c * akp - s * akq;
          a[k][q] = s * akp + c * akq;
        }
        for (int k = 0; k < 6; ++k) {
          const double apk = a[p][k], aqk = a[q][k];
          a[p][k] = c * apk - s * aqk;
          a[q][k] = s * apk + c * aqk;
        }
        for (int k = 0; k < 6; ++k) {
          const double vkp = v[k][p], vkq = v[k][q];
          v[k][p] = c * vkp - s * vkq;
          v[k][q] = s * vkp + c * vkq;
        }
      }
  }
  double lo = INFINITY, hi = 0.0;
  for (int p = 0; p < 6; ++p) {
    lo = std::min(lo, a[p][p]);
    hi = std::max(hi, a[p][p]);
  }
  if (!(lo > 0.0) || !(hi < max_cond * lo)) return false;
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) {
      double s = 0.0;
      for (int k = 0; k < 6; ++k) s += v[i][k] * v[j][k] / a[k][k];
      inv[6 * i + j] = s;
    }
  return true;
}

// Eigenvalues (ascending) of a symmetric 3x3 matrix by cyclic Jacobi rotations: accurate to
// a few ulps of the largest one even for (nearly) repeated eigenvalues, where the
// trigonometric closed form loses half the digits (it decides collinearity here).
inline void sym3_eigvals(const double Cin[9], double lam[3]) {
  double a[3][3] = {{Cin[0], Cin[1], Cin[2]}, {Cin[3], Cin[4], Cin[5]}, {Cin[6], Cin[7], Cin[8]}};
  for (int sweep = 0; sweep < 12; ++sweep) {
    const double off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    const double diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
    if (!(off > 1e-30 * diag) || !std::isfinite(off)) break;  // off-diagonal at rounding level
    for (int p = 0; p < 2; ++p)
      for (int q = p + 1; q < 3; ++q) {
        const double apq = a[p][q];
        if (apq == 0.0) continue;
        const double theta = (a[q][q] - a[p][p]) / (2.0 * apq);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < 3; ++k) {  // A <- A J (columns p, q)
          const double akp = a[k][p], akq = a[k][q];
          a[k][p] = c * akp - s * akq;
          a[k][q] = s * akp + c * akq;
        }
        for (int k = 0; k < 3; ++k) {  // A <- J^T A (rows p, q)
          const double apk = a[p][k], aqk = a[q][k];
          a[p][k] = c * apk - s * aqk;
          a[q][k] = s * apk + c * aqk;
        }
        a[p][q] = a[q][p] = 0.0;
      }
  }
  double v[3] = {a[0][0], a[1][1], a[2][2]};
  if (v[0] > v[1]) std::swap(v[0], v[1]);
  if (v[1] > v[2]) std::swap(v[1], v[2]);
  if (v[0] > v[1]) std::swap(v[0], v[1]);
  lam[0] = v[0]; lam[1] = v[1]; lam[2] = v[2];
}

}  // namespace pnp
}  // namespace gv
