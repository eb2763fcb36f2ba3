// Small fixed-size helpers of the PnP kernels (P3P, LM, RANSAC; also used by the rig and
// unknown-focal families): 3-vectors and row-major 3x3 matrices of their own (value
// types with the operators the solvers read naturally), Rodrigues, and thin adapters
// onto the one implementation of each shared formula: rotor <-> matrix (rotor.h
// to_matrix / shepperd), the LM normal-equation solve (linalg.h normal_solve<6>) and the
// symmetric eigenvalue problems (linalg.h jacobi_eig).
//
// Conventions (docs/conventions.md): rotor components (w, b23, b31, b12); the Hamilton
// quaternion of the same rotation is (w, -b23, -b31, -b12); x_cam = R X R~ + t.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <utility>

#include "gavision/linalg.h"
#include "gavision/rotor.h"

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

// Rotation matrix of (not necessarily unit) rotor components: rotor.h to_matrix.
inline M3 rotor_to_matrix(Rot4 r) {
  const double c[4] = {r.w, r.b1, r.b2, r.b3};
  M3 M;
  rotor::to_matrix(c, M.m, true);
  return M;
}

// Shepperd's method (rotor.h shepperd): the candidate with the largest diagonal (first on
// ties), normalised, scalar part >= 0.
inline Rot4 matrix_to_rotor(const M3& M) {
  double o[4];
  rotor::shepperd(M.m, o);
  return {o[0], o[1], o[2], o[3]};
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

// Inverse of a symmetric 6x6 matrix by cyclic Jacobi rotations (linalg.h jacobi_eig:
// A = V diag(lam) V^T, A^-1 = V diag(1 / lam) V^T). Returns false (inv untouched) when A is
// not finite, not positive definite, or its condition number lam_max / lam_min is not below
// max_cond (numpy.linalg.cond's 2-norm condition number for a symmetric positive definite A).
inline bool sym6_inverse(const double Ain[36], double max_cond, double inv[36]) {
  double a[36], v[36];
  for (int k = 0; k < 36; ++k) {
    a[k] = Ain[k];
    if (!std::isfinite(a[k])) return false;
  }
  la::jacobi_eig(a, 6, v, 50, 1e-32);
  double lo = INFINITY, hi = 0.0;
  for (int p = 0; p < 6; ++p) {
    lo = std::min(lo, a[7 * p]);
    hi = std::max(hi, a[7 * p]);
  }
  if (!(lo > 0.0) || !(hi < max_cond * lo)) return false;
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) {
      double s = 0.0;
      for (int k = 0; k < 6; ++k) s += v[6 * i + k] * v[6 * j + k] / a[7 * k];
      inv[6 * i + j] = s;
    }
  return true;
}

// Eigenvalues (ascending) of a symmetric 3x3 matrix by cyclic Jacobi rotations (linalg.h
// jacobi_eig): accurate to a few ulps of the largest one even for (nearly) repeated
// eigenvalues, where the trigonometric closed form loses half the digits (it decides
// collinearity here).
inline void sym3_eigvals(const double Cin[9], double lam[3]) {
  double a[9], v[9];
  for (int k = 0; k < 9; ++k) a[k] = Cin[k];
  la::jacobi_eig(a, 3, v, 12, 1e-30);
  double e[3] = {a[0], a[4], a[8]};
  if (e[0] > e[1]) std::swap(e[0], e[1]);
  if (e[1] > e[2]) std::swap(e[1], e[2]);
  if (e[0] > e[1]) std::swap(e[0], e[1]);
  lam[0] = e[0]; lam[1] = e[1]; lam[2] = e[2];
}

}  // namespace pnp
}  // namespace gv
