// Two-view triangulation and the essential-matrix decomposition with its cheirality test,
// as gavision/solvers/triangulate.py. Camera 1 at the origin, camera 2 with X2 = R X1 + t
// (cam2_from_cam1); x1, x2 are rays (bearings or homogeneous normalised points).
//
// * ray_depths / midpoint: the closest points l1 R x1 + t ~ l2 x2 of the two rays
//   (Hartley & Sturm, "Triangulation", CVIU 1997, sec. 5.3): [R x1, -x2] (l1, l2) = -t in
//   least squares; parallel rays get depth 0 (never in front).
// * linear_eigen: the unit homogeneous X minimising |[x1]x [I|0] X|^2 + |[x2]x [R|t] X|^2
//   (Hartley & Zisserman, "Multiple View Geometry", 2nd ed., sec. 12.2), a 4 x 4 eigh.
// * optimal: Lindstrom's niter2 ("Triangulation made easy", CVPR 2010): the smallest
//   correction of the normalised points with x2^T E x1 = 0 exactly, then the exact depth.
// * pose_from_essential: E = U diag(1, 1, 0) V^T gives R in {U W V^T, U W^T V^T}, t = +-u3
//   (Hartley & Zisserman sec. 9.6.2); the candidate with the most points in front of both
//   cameras wins (first on ties, in the order (Ra, u3), (Ra, -u3), (Rb, u3), (Rb, -u3)).
//   The SVD is built without iteration: v3 is E's right null vector (the largest cross
//   product of two rows), v1 any unit vector orthogonal to it (E's largest row, projected),
//   v2 = v3 x v1, u_i = E v_i normalised (Gram-Schmidt), u3 = u1 x u2; this is exact for
//   any essential matrix (equal singular values make the in-plane choice free).
#pragma once
#include <cmath>

#include "gavision/linalg.h"
#include "gavision/two_view_common.h"

namespace gv {
namespace triangulate {

using la::Mat3;
using la::Vec3;

enum Method : int { OPTIMAL = 0, MIDPOINT = 1, LINEAR = 2 };

// midpoint depths (l1 along x1, l2 along x2) of argmin |l1 R x1 + t - l2 x2|
inline void ray_depths(const Mat3& R, Vec3 t, Vec3 x1, Vec3 x2, double& l1, double& l2) {
  Vec3 a = la::matvec(R, x1);
  double aa = la::dot(a, a), bb = la::dot(x2, x2), ab = la::dot(a, x2);
  double at = la::dot(a, t), bt = la::dot(x2, t);
  double det = aa * bb - ab * ab;
  if (det > 1e-14 * aa * bb) {
    l1 = (-at * bb + ab * bt) / det;
    l2 = (aa * bt - ab * at) / det;
  } else {
    l1 = 0.0;
    l2 = 0.0;
  }
}

inline bool in_front(const Mat3& R, Vec3 t, Vec3 x1, Vec3 x2) {
  double l1, l2;
  ray_depths(R, t, x1, x2, l1, l2);
  return l1 > 0 && l2 > 0;
}

inline Vec3 midpoint(const Mat3& R, Vec3 t, Vec3 x1, Vec3 x2) {
  double l1, l2;
  ray_depths(R, t, x1, x2, l1, l2);
  Vec3 p1 = l1 * x1;
  Vec3 p2 = la::matvec(la::transpose(R), l2 * x2 - t);
  return 0.5 * (p1 + p2);
}

inline Vec3 linear_eigen(const Mat3& R, Vec3 t, Vec3 x1, Vec3 x2) {
  Vec3 n1 = tv::normalised(x1), n2 = tv::normalised(x2);
  double P2[12] = {R.a[0], R.a[1], R.a[2], t.x, R.a[3], R.a[4], R.a[5], t.y, R.a[6], R.a[7], R.a[8], t.z};
  double P1[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  double M[16] = {};
  auto add = [&](Vec3 n, const double* P) {
    Mat3 S = tv::skew(n);
    double A[12];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) A[4 * i + j] = S.a[3 * i] * P[j] + S.a[3 * i + 1] * P[4 + j] + S.a[3 * i + 2] * P[8 + j];
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) M[4 * i + j] += A[i] * A[j] + A[4 + i] * A[4 + j] + A[8 + i] * A[8 + j];
  };
  add(n1, P1);
  add(n2, P2);
  double vals[4], vecs[4][4];
  la::eigh4(M, vals, vecs);
  const double* X = vecs[0];
  double w = X[3];
  double nx = std::sqrt(X[0] * X[0] + X[1] * X[1] + X[2] * X[2]);
  if (std::fabs(w) < 1e-12 * nx) {
    double s = (X[2] + 1e-300) >= 0 ? 1e12 : -1e12;
    return {s * X[0], s * X[1], s * X[2]};
  }
  return {X[0] / w, X[1] / w, X[2] / w};
}

// Lindstrom niter2 on normalised points (x / z); x1, x2 need positive z.
inline Vec3 optimal(const Mat3& R, Vec3 t, Vec3 x1, Vec3 x2) {
  Mat3 E = la::matmul(tv::skew(t), R);
  Vec3 p1 = (1.0 / x1.z) * x1, p2 = (1.0 / x2.z) * x2;
  Vec3 Ep1 = la::matvec(E, p1);
  Vec3 Etp2 = la::matvec(la::transpose(E), p2);
  double n0 = Ep1.x, n1 = Ep1.y, m0 = Etp2.x, m1 = Etp2.y;
  // Et = E[:2, :2]
  double e00 = E.a[0], e01 = E.a[1], e10 = E.a[3], e11 = E.a[4];
  double a = n0 * (e00 * m0 + e01 * m1) + n1 * (e10 * m0 + e11 * m1);
  double b = 0.5 * (n0 * n0 + n1 * n1 + m0 * m0 + m1 * m1);
  double c = la::dot(p2, Ep1);
  double d = std::sqrt(std::fmax(b * b - a * c, 0.0));
  double den = b + d;
  double lam = den > 0 ? c / den : 0.0;
  double dx0 = lam * n0, dx1 = lam * n1, dp0 = lam * m0, dp1 = lam * m1;
  double nn0 = n0 - (e00 * dp0 + e01 * dp1), nn1 = n1 - (e10 * dp0 + e11 * dp1);
  double mm0 = m0 - (e00 * dx0 + e10 * dx1), mm1 = m1 - (e01 * dx0 + e11 * dx1);
  double nn = nn0 * nn0 + nn1 * nn1 + mm0 * mm0 + mm1 * mm1;
  lam = nn > 0 ? lam * 2.0 * d / nn : 0.0;
  Vec3 q2 = {p2.x - lam * nn0, p2.y - lam * nn1, p2.z};
  Vec3 q1 = {p1.x - lam * mm0, p1.y - lam * mm1, p1.z};
  Vec3 a1 = la::cross(q2, la::matvec(R, q1));
  Vec3 b1 = la::cross(q2, t);
  double aa = la::dot(a1, a1);
  double l1 = aa > 1e-30 ? -la::dot(a1, b1) / aa : 1e12;
  return l1 * q1;
}

inline Vec3 triangulate(int method, const Mat3& R, Vec3 t, Vec3 x1, Vec3 x2) {
  if (method == MIDPOINT) return midpoint(R, t, x1, x2);
  if (method == LINEAR) return linear_eigen(R, t, x1, x2);
  return optimal(R, t, x1, x2);
}

// The four (R, t) of an essential matrix (order: (Ra, u3), (Ra, -u3), (Rb, u3), (Rb, -u3)).
// Returns false when E has rank < 2.
inline bool decompose_essential(const Mat3& E, Mat3* Rs, Vec3* ts) {
  Vec3 r[3] = {E.row(0), E.row(1), E.row(2)};
  Vec3 c[3] = {la::cross(r[0], r[1]), la::cross(r[0], r[2]), la::cross(r[1], r[2])};
  int k = 0;
  for (int i = 1; i < 3; ++i)
    if (la::dot(c[i], c[i]) > la::dot(c[k], c[k])) k = i;
  double nc = la::norm(c[k]);
  if (!(nc > 0) || !std::isfinite(nc)) return false;
  Vec3 v3 = (1.0 / nc) * c[k];
  int m = 0;
  for (int i = 1; i < 3; ++i)
    if (la::dot(r[i], r[i]) > la::dot(r[m], r[m])) m = i;
  Vec3 v1 = tv::normalised(r[m] - la::dot(r[m], v3) * v3);
  Vec3 v2 = la::cross(v3, v1);
  Vec3 u1 = tv::normalised(la::matvec(E, v1));
  Vec3 w2 = la::matvec(E, v2);
  Vec3 u2 = w2 - la::dot(w2, u1) * u1;
  double n2 = la::norm(u2);
  if (!(n2 > 0)) return false;
  u2 = (1.0 / n2) * u2;
  Vec3 u3 = la::cross(u1, u2);
  // Ra = U W V^T = -u1 v2^T ... with W = [[0,-1,0],[1,0,0],[0,0,1]]: U W = [u2, -u1, u3]
  Mat3 Ra, Rb;
  for (int i = 0; i < 3; ++i) {
    double U1[3] = {u1.x, u1.y, u1.z}, U2[3] = {u2.x, u2.y, u2.z}, U3[3] = {u3.x, u3.y, u3.z};
    double V1[3] = {v1.x, v1.y, v1.z}, V2[3] = {v2.x, v2.y, v2.z}, V3[3] = {v3.x, v3.y, v3.z};
    for (int j = 0; j < 3; ++j) {
      Ra.a[3 * i + j] = U2[i] * V1[j] - U1[i] * V2[j] + U3[i] * V3[j];
      Rb.a[3 * i + j] = -U2[i] * V1[j] + U1[i] * V2[j] + U3[i] * V3[j];
    }
  }
  Rs[0] = Ra; Rs[1] = Ra; Rs[2] = Rb; Rs[3] = Rb;
  ts[0] = u3; ts[1] = -1.0 * u3; ts[2] = u3; ts[3] = -1.0 * u3;
  return true;
}

// The decomposition with the most of the n rays in front of both cameras; returns that
// number (-1 when E has rank < 2: then R = I, t = 0).
inline int pose_from_essential(const Mat3& E, const Vec3* x1, const Vec3* x2, int n, Mat3& R, Vec3& t,
                               const unsigned char* mask = nullptr) {
  Mat3 Rs[4];
  Vec3 ts[4];
  if (!decompose_essential(E, Rs, ts)) {
    R = Mat3::identity();
    t = {0, 0, 0};
    return -1;
  }
  int best = -1, bk = 0;
  for (int k = 0; k < 4; ++k) {
    int cnt = 0;
    for (int i = 0; i < n; ++i)
      if ((!mask || mask[i]) && in_front(Rs[k], ts[k], x1[i], x2[i])) ++cnt;
    if (cnt > best) { best = cnt; bk = k; }
  }
  R = Rs[bk];
  t = ts[bk];
  return best;
}

}  // namespace triangulate
}  // namespace gv
