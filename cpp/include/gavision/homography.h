// Homographies from point correspondences, as gavision/solvers/homography.py.
//
// Model x2 ~ H x1 (pixels or normalised points, homogeneous).
// * dlt: the (weighted) normalised DLT (Hartley & Zisserman, "Multiple View Geometry",
//   2nd ed., alg. 4.2): in Hartley-normalised coordinates each pair gives the two rows
//   (x2 x (H x1))_{1,2} = 0 of A h = 0, i.e. [0, -z2 q1, y2 q1] and [z2 q1, 0, -x2 q1];
//   h is the null vector of the 8 x 9 system for four unweighted points (Gauss-Jordan,
//   full pivoting) and the smallest eigenvector of A^T W A otherwise; H = T2^-1 H' T1,
//   scaled to |H| = 1 with H[2, 2] >= 0.
// * four points (unweighted): the projective basis construction (Hartley & Zisserman, 2nd
//   ed., sec. 2.3 and exercise 2.10.4 (ii)), in the same Hartley-normalised coordinates:
//   with M1 = [q1_1 q1_2 q1_3], M2 = [q2_1 q2_2 q2_3] (columns) and
//   c_k = (adj(M2) q2_4)_k / (adj(M1) q1_4)_k, H' = M2 diag(c) adj(M1) maps q1_k to q2_k
//   for k = 1..4 (the unique null vector of the 8 x 9 DLT system, in ~100 flops instead of a
//   Gauss-Jordan elimination); the elimination stays the fallback when three of the four
//   points are (nearly) collinear in either image.
// * not_collinear: a four-point sample is usable when no three of its points are collinear
//   (relative area test |det| > 1e-8 span^2).
// * transfer_sq: |x2 - pi(H x1)|^2 (the RANSAC residual, as OpenCV's findHomography).
#pragma once
#include <cmath>

#include "gavision/two_view_common.h"

namespace gv {
namespace homography {

using la::Mat3;
using la::Vec3;

inline void dlt_rows(const double* q1, const double* q2, double* r1, double* r2) {
  for (int j = 0; j < 3; ++j) {
    r1[j] = 0.0;
    r1[3 + j] = -q2[2] * q1[j];
    r1[6 + j] = q2[1] * q1[j];
    r2[j] = q2[2] * q1[j];
    r2[3 + j] = 0.0;
    r2[6 + j] = -q2[0] * q1[j];
  }
}

inline Mat3 finish(const double* h, const tv::Similarity2& T1, const tv::Similarity2& T2) {
  Mat3 Hn;
  for (int i = 0; i < 9; ++i) Hn.a[i] = h[i];
  Mat3 H = la::matmul(la::matmul(T2.inverse(), Hn), T1.matrix());
  tv::scale_unit(H);
  if (H.a[8] < 0)
    for (double& x : H.a) x = -x;
  return H;
}

// adj(M) (row-major) of M (row-major)
inline void adjugate(const double* m, double* a) {
  a[0] = m[4] * m[8] - m[5] * m[7], a[1] = m[2] * m[7] - m[1] * m[8], a[2] = m[1] * m[5] - m[2] * m[4];
  a[3] = m[5] * m[6] - m[3] * m[8], a[4] = m[0] * m[8] - m[2] * m[6], a[5] = m[2] * m[3] - m[0] * m[5];
  a[6] = m[3] * m[7] - m[4] * m[6], a[7] = m[1] * m[6] - m[0] * m[7], a[8] = m[0] * m[4] - m[1] * m[3];
}

// The projective-basis homography h (row-major, any scale) of four normalised
// correspondences q1[k], q2[k] (k = 0..3, homogeneous, z = 1); false when q_4 lies (nearly)
// on a line through two of q_1..q_3 in either image (a denominator below 1e-10 of its scale).
inline bool basis_four(const double (*q1)[3], const double (*q2)[3], double* h) {
  double M1[9], M2[9], A1[9], A2[9];
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) M1[3 * i + k] = q1[k][i], M2[3 * i + k] = q2[k][i];
  adjugate(M1, A1);
  adjugate(M2, A2);
  double l1[3], l2[3], s1 = 0.0, s2 = 0.0;
  for (int i = 0; i < 3; ++i) {
    l1[i] = A1[3 * i] * q1[3][0] + A1[3 * i + 1] * q1[3][1] + A1[3 * i + 2] * q1[3][2];
    l2[i] = A2[3 * i] * q2[3][0] + A2[3 * i + 1] * q2[3][1] + A2[3 * i + 2] * q2[3][2];
    s1 = std::fmax(s1, std::fabs(l1[i])), s2 = std::fmax(s2, std::fabs(l2[i]));
  }
  for (int i = 0; i < 3; ++i)
    if (!(std::fabs(l1[i]) > 1e-10 * s1) || !(std::fabs(l2[i]) > 1e-10 * s2)) return false;
  double c[3] = {l2[0] / l1[0], l2[1] / l1[1], l2[2] / l1[2]};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      h[3 * i + j] = M2[3 * i] * c[0] * A1[j] + M2[3 * i + 1] * c[1] * A1[3 + j] + M2[3 * i + 2] * c[2] * A1[6 + j];
  return true;
}

// p1, p2 (n, 2) of element type T; w (n) or null. Returns false when H is not finite.
template <class T>
inline bool dlt(const T* p1, const T* p2, const double* w, std::ptrdiff_t n, Mat3& H) {
  tv::Similarity2 T1 = tv::hartley(p1, w, n), T2 = tv::hartley(p2, w, n);
  double h[9];
  if (n == 4 && !w) {
    double q1[4][3], q2[4][3];
    for (int k = 0; k < 4; ++k) {
      q1[k][0] = T1.s * (double(p1[2 * k]) - T1.cx), q1[k][1] = T1.s * (double(p1[2 * k + 1]) - T1.cy), q1[k][2] = 1.0;
      q2[k][0] = T2.s * (double(p2[2 * k]) - T2.cx), q2[k][1] = T2.s * (double(p2[2 * k + 1]) - T2.cy), q2[k][2] = 1.0;
    }
    if (!basis_four(q1, q2, h)) {
      double A[72];
      for (int k = 0; k < 4; ++k) dlt_rows(q1[k], q2[k], A + 9 * k, A + 36 + 9 * k);
      tv::null_space<8, 9>(A, h);
    }
  } else {
    double M[81] = {};
    for (std::ptrdiff_t k = 0; k < n; ++k) {
      double wk = w ? w[k] : 1.0;
      if (wk == 0.0) continue;
      double q1[3] = {T1.s * (double(p1[2 * k]) - T1.cx), T1.s * (double(p1[2 * k + 1]) - T1.cy), 1.0};
      double q2[3] = {T2.s * (double(p2[2 * k]) - T2.cx), T2.s * (double(p2[2 * k + 1]) - T2.cy), 1.0};
      double r1[9], r2[9];
      dlt_rows(q1, q2, r1, r2);
      for (int i = 0; i < 9; ++i)
        for (int j = 0; j <= i; ++j) M[9 * i + j] += wk * (r1[i] * r1[j] + r2[i] * r2[j]);
    }
    for (int i = 0; i < 9; ++i)
      for (int j = i + 1; j < 9; ++j) M[9 * i + j] = M[9 * j + i];
    tv::smallest_eigenvector<9>(M, h);
  }
  H = finish(h, T1, T2);
  return all_finite(H.a, 9);
}

template <class T>
inline bool not_collinear(const T* s) {
  double mn[2] = {double(s[0]), double(s[1])}, mx[2] = {mn[0], mn[1]};
  for (int k = 1; k < 4; ++k)
    for (int d = 0; d < 2; ++d) {
      mn[d] = std::fmin(mn[d], double(s[2 * k + d]));
      mx[d] = std::fmax(mx[d], double(s[2 * k + d]));
    }
  double span = std::fmax(mx[0] - mn[0], mx[1] - mn[1]);
  double tol = 1e-8 * (span > 0 ? span : 1.0) * (span > 0 ? span : 1.0);
  const int tri[4][3] = {{0, 1, 2}, {0, 1, 3}, {0, 2, 3}, {1, 2, 3}};
  for (auto& t : tri) {
    double ax = double(s[2 * t[1]]) - double(s[2 * t[0]]), ay = double(s[2 * t[1] + 1]) - double(s[2 * t[0] + 1]);
    double bx = double(s[2 * t[2]]) - double(s[2 * t[0]]), by = double(s[2 * t[2] + 1]) - double(s[2 * t[0] + 1]);
    if (!(std::fabs(ax * by - ay * bx) > tol)) return false;
  }
  return true;
}

// |x2 - pi(H x1)|^2 (inf when H x1 is at infinity)
inline double transfer_sq(const Mat3& H, double x, double y, double u, double v) {
  double qx = H.a[0] * x + H.a[1] * y + H.a[2];
  double qy = H.a[3] * x + H.a[4] * y + H.a[5];
  double qz = H.a[6] * x + H.a[7] * y + H.a[8];
  if (qz == 0.0) return INFINITY;
  double du = qx / qz - u, dv = qy / qz - v;
  return du * du + dv * dv;
}

}  // namespace homography
}  // namespace gv
