// Fundamental and essential matrices from point correspondences: seven- and eight-point,
// as gavision/solvers/fundamental.py.
//
// Epipolar constraint x2_k^T F x1_k = 0 (pixels or normalised points), rank F = 2.
// * eight_point: the (weighted) least-squares F minimising sum w_k (x2_k^T F x1_k)^2 with
//   |F| = 1 in Hartley-normalised coordinates (Hartley, "In defense of the eight-point
//   algorithm", PAMI 1997): the smallest eigenvector of the 9 x 9 moment matrix A^T W A,
//   A_k = outer(x2_k, x1_k); rank 2 by removing the smallest singular value,
//   F' <- F' (I - v3 v3^T) (v3 the smallest eigenvector of F'^T F'); F = T2^T F' T1.
// * seven_point: the 2-dimensional null space F = a F1 + (1 - a) F2 of seven constraints
//   and the real roots of the cubic det F(a) = 0 (Hartley & Zisserman, "Multiple View
//   Geometry", 2nd ed., sec. 11.1.2), each polished by Newton steps on the cubic: <= 3 F.
// * essential_eight_point: the eight-point F on normalised points projected onto the
//   essential manifold, E = (u1 v1^T + u2 v2^T) / sqrt 2 (singular values (1, 1, 0) / sqrt 2).
// Matrices come out with unit Frobenius norm (sign arbitrary).
#pragma once
#include <cmath>

#include "gavision/two_view_common.h"

namespace gv {
namespace fundamental {

using la::Mat3;
using la::Vec3;

inline Mat3 rank2(const Mat3& F) {
  Mat3 FtF = la::matmul(la::transpose(F), F);
  double vals[3], vecs[9];
  tv::eigh<3>(FtF.a, vals, vecs);
  Vec3 v = {vecs[0], vecs[1], vecs[2]};
  Vec3 Fv = la::matvec(F, v);
  Mat3 out = F;
  double vv[3] = {v.x, v.y, v.z}, fv[3] = {Fv.x, Fv.y, Fv.z};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) out.a[3 * i + j] -= fv[i] * vv[j];
  return out;
}

// p1, p2 (n, 2) with element type T, w (n) or null. Returns false when F is not finite.
template <class T>
inline bool eight_point(const T* p1, const T* p2, const double* w, std::ptrdiff_t n, Mat3& F) {
  tv::Similarity2 T1 = tv::hartley(p1, w, n), T2 = tv::hartley(p2, w, n);
  double M[81] = {};
  for (std::ptrdiff_t k = 0; k < n; ++k) {
    double wk = w ? w[k] : 1.0;
    if (wk == 0.0) continue;
    double a[3] = {T1.s * (double(p1[2 * k]) - T1.cx), T1.s * (double(p1[2 * k + 1]) - T1.cy), 1.0};
    double b[3] = {T2.s * (double(p2[2 * k]) - T2.cx), T2.s * (double(p2[2 * k + 1]) - T2.cy), 1.0};
    double r[9];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r[3 * i + j] = b[i] * a[j];
    for (int i = 0; i < 9; ++i)
      for (int j = 0; j <= i; ++j) M[9 * i + j] += wk * r[i] * r[j];
  }
  for (int i = 0; i < 9; ++i)
    for (int j = i + 1; j < 9; ++j) M[9 * i + j] = M[9 * j + i];
  double h[9];
  tv::smallest_eigenvector<9>(M, h);
  Mat3 Fn;
  for (int i = 0; i < 9; ++i) Fn.a[i] = h[i];
  Fn = rank2(Fn);
  F = la::matmul(la::matmul(la::transpose(T2.matrix()), Fn), T1.matrix());
  tv::scale_unit(F);
  return all_finite(F.a, 9);
}

// Eight-point essential matrix from normalised points x = (x / z, y / z) (n, 2).
template <class T>
inline bool essential_eight_point(const T* x1, const T* x2, const double* w, std::ptrdiff_t n, Mat3& E) {
  Mat3 F;
  if (!eight_point(x1, x2, w, n, F)) return false;
  Mat3 FtF = la::matmul(la::transpose(F), F);
  double vals[3], vecs[9];
  tv::eigh<3>(FtF.a, vals, vecs);
  E = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
  for (int k = 1; k < 3; ++k) {
    Vec3 v = {vecs[3 * k], vecs[3 * k + 1], vecs[3 * k + 2]};
    Vec3 u = tv::normalised(la::matvec(F, v));
    double uu[3] = {u.x, u.y, u.z}, vv[3] = {v.x, v.y, v.z};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) E.a[3 * i + j] += uu[i] * vv[j] / std::sqrt(2.0);
  }
  return all_finite(E.a, 9);
}

// Real roots of c3 a^3 + c2 a^2 + c1 a + c0 (closed form, then two Newton steps); a
// complex pair within 1e-8 (1 + |re|) of the real axis counts as a double root (as the
// companion-matrix eigenvalues of the Python path). Returns 0 when |c3| is negligible.
inline int cubic_roots(double c3, double c2, double c1, double c0, double* roots) {
  double mx = std::fmax(std::fmax(std::fabs(c3), std::fabs(c2)), std::fmax(std::fabs(c1), std::fabs(c0)));
  if (!(std::fabs(c3) > 1e-12 * mx)) return 0;
  double a = c2 / c3, b = c1 / c3, c = c0 / c3;
  double Q = (a * a - 3.0 * b) / 9.0, Rr = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0;
  int n = 0;
  if (Rr * Rr < Q * Q * Q) {
    double th = std::acos(std::fmax(-1.0, std::fmin(1.0, Rr / std::sqrt(Q * Q * Q))));
    double sq = -2.0 * std::sqrt(Q);
    const double pi = 3.14159265358979323846;
    roots[n++] = sq * std::cos(th / 3.0) - a / 3.0;
    roots[n++] = sq * std::cos((th + 2.0 * pi) / 3.0) - a / 3.0;
    roots[n++] = sq * std::cos((th - 2.0 * pi) / 3.0) - a / 3.0;
  } else {
    double A = -std::copysign(std::cbrt(std::fabs(Rr) + std::sqrt(Rr * Rr - Q * Q * Q)), Rr);
    double B = A != 0.0 ? Q / A : 0.0;
    roots[n++] = A + B - a / 3.0;
    double re = -0.5 * (A + B) - a / 3.0, im = 0.5 * std::sqrt(3.0) * std::fabs(A - B);
    if (im <= 1e-8 * (1.0 + std::fabs(re))) {
      roots[n++] = re;
      roots[n++] = re;
    }
  }
  for (int i = 0; i < n; ++i)
    for (int it = 0; it < 2; ++it) {
      double x = roots[i];
      double f = ((c3 * x + c2) * x + c1) * x + c0, df = (3.0 * c3 * x + 2.0 * c2) * x + c1;
      if (df != 0.0 && std::isfinite(f / df)) roots[i] = x - f / df;
    }
  return n;
}

// Seven-point fundamental matrices through p1, p2 (7, 2); returns their number (<= 3).
template <class T>
inline int seven_point(const T* p1, const T* p2, Mat3* Fs) {
  tv::Similarity2 T1 = tv::hartley(p1, nullptr, 7), T2 = tv::hartley(p2, nullptr, 7);
  double A[63];
  for (int k = 0; k < 7; ++k) {
    double a[3] = {T1.s * (double(p1[2 * k]) - T1.cx), T1.s * (double(p1[2 * k + 1]) - T1.cy), 1.0};
    double b[3] = {T2.s * (double(p2[2 * k]) - T2.cx), T2.s * (double(p2[2 * k + 1]) - T2.cy), 1.0};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) A[9 * k + 3 * i + j] = b[i] * a[j];
  }
  double basis[18];
  if (tv::null_space<7, 9>(A, basis) != 0) return 0;
  Mat3 F1, F2;
  for (int i = 0; i < 9; ++i) { F1.a[i] = basis[i]; F2.a[i] = basis[9 + i]; }
  auto det_at = [&](double a) {
    Mat3 F;
    for (int i = 0; i < 9; ++i) F.a[i] = a * F1.a[i] + (1.0 - a) * F2.a[i];
    return la::det(F);
  };
  double d0 = det_at(0.0), d1 = det_at(1.0), dm = det_at(-1.0), d2 = det_at(2.0);
  double c0 = d0, c2 = 0.5 * (d1 + dm) - c0, e = 0.5 * (d1 - dm), g = d2 - 4.0 * c2 - c0;
  double c3 = (g - 2.0 * e) / 6.0, c1 = e - c3;
  double roots[3];
  int nr = cubic_roots(c3, c2, c1, c0, roots);
  Mat3 L = la::transpose(T2.matrix()), Rm = T1.matrix();
  int count = 0;
  for (int r = 0; r < nr; ++r) {
    Mat3 F;
    for (int i = 0; i < 9; ++i) F.a[i] = roots[r] * F1.a[i] + (1.0 - roots[r]) * F2.a[i];
    F = la::matmul(la::matmul(L, F), Rm);
    tv::scale_unit(F);
    if (all_finite(F.a, 9)) Fs[count++] = F;
  }
  return count;
}

}  // namespace fundamental
}  // namespace gv
