// Homographies from point correspondences, as gavision/solvers/homography.py.
//
// Model x2 ~ H x1 (pixels or normalised points, homogeneous).
// * dlt: the (weighted) normalised DLT (Hartley & Zisserman, "Multiple View Geometry",
//   2nd ed., alg. 4.2): in Hartley-normalised coordinates each pair gives the two rows
//   (x2 x (H x1))_{1,2} = 0 of A h = 0, i.e. [0, -z2 q1, y2 q1] and [z2 q1, 0, -x2 q1];
//   h is the null vector of the 8 x 9 system for four unweighted points (Gauss-Jordan,
//   full pivoting) and the smallest eigenvector of A^T W A otherwise; H = T2^-1 H' T1,
//   scaled to |H| = 1 with H[2, 2] >= 0.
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

// p1, p2 (n, 2) of element type T; w (n) or null. Returns false when H is not finite.
template <class T>
inline bool dlt(const T* p1, const T* p2, const double* w, std::ptrdiff_t n, Mat3& H) {
  tv::Similarity2 T1 = tv::hartley(p1, w, n), T2 = tv::hartley(p2, w, n);
  double h[9];
  if (n == 4 && !w) {
    double A[72];
    for (int k = 0; k < 4; ++k) {
      double q1[3] = {T1.s * (double(p1[2 * k]) - T1.cx), T1.s * (double(p1[2 * k + 1]) - T1.cy), 1.0};
      double q2[3] = {T2.s * (double(p2[2 * k]) - T2.cx), T2.s * (double(p2[2 * k + 1]) - T2.cy), 1.0};
      dlt_rows(q1, q2, A + 9 * k, A + 36 + 9 * k);
    }
    tv::null_space<8, 9>(A, h);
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
