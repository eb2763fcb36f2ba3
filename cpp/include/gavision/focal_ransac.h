// Absolute pose with an unknown focal length (square pixels, known principal point): the
// Estimator of the one RANSAC template (ransac.h) and the whole public call of
// gavision.generalized.estimate_absolute_pose_focal for one problem (the C++ twin of its
// numpy path, same equations).
//
//     u_i - pp ~= f (x_i / z_i, y_i / z_i),   (x_i, y_i, z_i) = R X_i R~ + t  (cam_from_world).
//
// Hypotheses. Non-planar scenes: the minimal four-point P4Pf of p4pf.h (Larsson, Kukelova,
// Oskarsson & Astrom, ICCV 2017, section 4; Bujnak, Kukelova & Pajdla, CVPR 2008): up to
// eight (R, t, fx, fy), of which the candidate of least aspect error with the sample in
// front is the hypothesis (f = (fx + fy) / 2). The call without RANSAC fits all points by
// the normalised DLT (Hartley & Zisserman, 2nd ed., 7.1): P ~ diag(f, f, 1) [R | t], whose
// left block has rows f r1, f r2, r3 times a common scale c, so f = (|row 1| + |row 2|) /
// (2 |row 3|), c = |row 3|, R the polar factor of diag(1/f, 1/f, 1) M sign(det M) / c and
// t the last column likewise, divided by the mean singular value. Planar scenes (the
// smallest singular value of the centred points below 1e-9 of the largest; P4Pf's A is
// singular there): the four-point homography H ~ K [r1 r2 t] in the plane's frame, f^2
// from r1 . r2 = 0 (or |r1| = |r2| when that is ill-conditioned; Zhang 2000 with one
// unknown). Null spaces of the homography's minimal samples by Gaussian elimination with
// partial pivoting; more points: the smallest eigenvector of A^T A by Jacobi.
// Refinement: LM over (d theta, d t, d log f) with the rules of generalized_ransac.h's LM
// (the numpy reference's _lm); LO 10 and final 100 iterations (l2, on the inliers).
// Covariance: sigma^2 (J^T J)^-1 over the 7 parameters at the reported pose, sigma^2 =
// sum r^2 / (2 n - 7); the pose block is returned and the focal's variance f^2 C_77.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/common.h"
#include "gavision/generalized_ransac.h"
#include "gavision/linalg.h"
#include "gavision/p4pf.h"
#include "gavision/pnp_lm.h"
#include "gavision/pnp_math.h"
#include "gavision/ransac.h"
#include "gavision/rotor.h"

namespace gv {
namespace focal {

using pnp::M3;
using pnp::Rot4;
using pnp::V3;

struct Model {
  Rot4 rot{1, 0, 0, 0};
  V3 t{0, 0, 0};
  double f = 1.0;
};

// Null vector (unit) of a rank-(n - 1) (n - 1) x n or n x n matrix A (row-major, n <= 12):
// Gaussian elimination with partial (row) pivoting on the first n - 1 columns, the last
// unknown set to 1 (in Hartley-normalised DLT coordinates it is the depth of the centroid,
// never zero for points in front of the camera). A square A (noisy data, full rank) has its
// last row dropped by the pivoting: the sample's hypothesis, refined later.
inline bool null_vector(double* A, int m, int n, double* v) {
  if (!la::eliminate(A, m, n, n - 1)) return false;
  double x[12];
  x[n - 1] = 1.0;
  la::back_substitute(A, n, n - 1, x);
  double nn = 0.0;
  for (int j = 0; j < n; ++j) nn += x[j] * x[j];
  nn = std::sqrt(nn);
  if (!(nn > 0) || !std::isfinite(nn)) return false;
  for (int j = 0; j < n; ++j) v[j] = x[j] / nn;
  return true;
}

// The right singular vector of the smallest singular value of an m x n A (n <= 12): the
// eigenvector of the smallest eigenvalue of A^T A (cyclic Jacobi).
inline bool smallest_right_vector(const double* A, int m, int n, double* v) {
  double AtA[144] = {0};
  for (int r = 0; r < m; ++r)
    for (int i = 0; i < n; ++i) {
      const double a = A[n * r + i];
      if (a == 0.0) continue;
      for (int j = i; j < n; ++j) AtA[n * i + j] += a * A[n * r + j];
    }
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < i; ++j) AtA[n * i + j] = AtA[n * j + i];
  double V[144];
  la::jacobi_eig(AtA, n, V, 60, 1e-34);
  int best = 0;
  for (int i = 1; i < n; ++i)
    if (AtA[n * i + i] < AtA[n * best + best]) best = i;
  for (int i = 0; i < n; ++i) v[i] = V[n * i + best];
  return std::isfinite(AtA[n * best + best]);
}

// Hartley normalisation of points (dim 2 or 3): mean 0, mean distance sqrt(dim); returns
// (s, mean) with x' = s (x - mean).
inline void normaliser(const double* const* pts, int m, int dim, double& s, double* mean) {
  for (int k = 0; k < dim; ++k) mean[k] = 0.0;
  for (int i = 0; i < m; ++i)
    for (int k = 0; k < dim; ++k) mean[k] += pts[i][k];
  for (int k = 0; k < dim; ++k) mean[k] /= m;
  double dist = 0.0;
  for (int i = 0; i < m; ++i) {
    double d2 = 0.0;
    for (int k = 0; k < dim; ++k) d2 += (pts[i][k] - mean[k]) * (pts[i][k] - mean[k]);
    dist += std::sqrt(d2);
  }
  dist /= m;
  s = std::sqrt(double(dim)) / std::max(dist, 1e-300);
}

inline bool finite_model(const M3& R, const V3& t, double f) {
  bool ok = std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z) && std::isfinite(f);
  for (int k = 0; k < 9; ++k) ok = ok && std::isfinite(R.m[k]);
  return ok;
}

// Polar factor (det > 0) and the mean singular value tr(R^T M) / 3.
inline bool project_so3(const M3& M, M3& R, double& sv) {
  if (!(rotor::det3(M.m) > 0)) return false;
  rotor::polar(M.m, R.m, 1e-15);  // stopped once a step moves no entry by more than 1e-15
  sv = 0.0;
  for (int k = 0; k < 9; ++k) sv += R.m[k] * M.m[k];
  sv /= 3.0;
  return std::isfinite(sv);
}

inline bool from_projection(const double* P, Model& out);

// P = Tx^-1 Pn TX of a normalised-coordinates projection Pn (12, row-major), Tx^-1 =
// [[1/sx, 0, mx0], [0, 1/sx, mx1], [0, 0, 1]], TX = [sX I, -sX mX; 0, 1].
inline void denormalise(const double* Pn, double sx, const double* mx, double sX, const double* mX, double* P) {
  double T1[12];  // Tx^-1 Pn
  for (int c = 0; c < 4; ++c) {
    T1[c] = Pn[c] / sx + mx[0] * Pn[8 + c];
    T1[4 + c] = Pn[4 + c] / sx + mx[1] * Pn[8 + c];
    T1[8 + c] = Pn[8 + c];
  }
  for (int r = 0; r < 3; ++r) {
    double last = T1[4 * r + 3];
    for (int c = 0; c < 3; ++c) {
      P[4 * r + c] = sX * T1[4 * r + c];
      last -= sX * mX[c] * T1[4 * r + c];
    }
    P[4 * r + 3] = last;
  }
}

// The normalised DLT rows of m points into A (2 m x 12); the normalisers out.
inline void dlt_rows(const double* const* X, const double* const* x, int m, double* A, double& sx, double* mx,
                     double& sX, double* mX) {
  normaliser(x, m, 2, sx, mx);
  normaliser(X, m, 3, sX, mX);
  for (int i = 0; i < m; ++i) {
    const double Xh[4] = {sX * (X[i][0] - mX[0]), sX * (X[i][1] - mX[1]), sX * (X[i][2] - mX[2]), 1.0};
    const double xh0 = sx * (x[i][0] - mx[0]), xh1 = sx * (x[i][1] - mx[1]);
    double* r1 = A + std::size_t(24 * i);
    double* r2 = r1 + 12;
    for (int k = 0; k < 4; ++k) {
      r1[k] = Xh[k];
      r1[4 + k] = 0.0;
      r1[8 + k] = -xh0 * Xh[k];
      r2[k] = 0.0;
      r2[4 + k] = Xh[k];
      r2[8 + k] = -xh1 * Xh[k];
    }
  }
}

// Normalised DLT on m >= 6 points (X world, x centred pixels) -> (R, t, f).
inline bool from_dlt(const double* const* X, const double* const* x, int m, Model& out) {
  double Abuf[144];
  std::vector<double> Avec;
  double* A = Abuf;
  if (m > 6) {
    Avec.assign(std::size_t(2 * m) * 12, 0.0);
    A = Avec.data();
  }
  double sx, mx[2], sX, mX[3];
  dlt_rows(X, x, m, A, sx, mx, sX, mX);
  double v[12], P[12];
  const bool ok = m == 6 ? null_vector(A, 12, 12, v) : smallest_right_vector(A, 2 * m, 12, v);
  if (!ok) return false;
  denormalise(v, sx, mx, sX, mX, P);
  return from_projection(P, out);
}

// (R, t, f) from P (3 x 4, row-major) ~ diag(f, f, 1) [R | t] (centred pixels).
inline bool from_projection(const double* P, Model& out) {
  M3 M{{P[0], P[1], P[2], P[4], P[5], P[6], P[8], P[9], P[10]}};
  const double n1 = std::sqrt(M.m[0] * M.m[0] + M.m[1] * M.m[1] + M.m[2] * M.m[2]);
  const double n2 = std::sqrt(M.m[3] * M.m[3] + M.m[4] * M.m[4] + M.m[5] * M.m[5]);
  const double n3 = std::sqrt(M.m[6] * M.m[6] + M.m[7] * M.m[7] + M.m[8] * M.m[8]);
  const double f = 0.5 * (n1 + n2) / std::max(n3, 1e-300);
  const double c = n3;
  const double sign = rotor::det3(M.m) < 0 ? -1.0 : 1.0;
  const double kin[3] = {1.0 / f, 1.0 / f, 1.0};
  const double cs = sign / std::max(c, 1e-300);
  M3 Mr;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) Mr.m[3 * r + k] = M.m[3 * r + k] * kin[r] * cs;
  M3 R;
  double sv;
  if (!project_so3(Mr, R, sv)) return false;
  const double den = std::max(sv, 1e-300);
  const V3 t{P[3] * kin[0] * cs / den, P[7] * kin[1] * cs / den, P[11] * kin[2] * cs / den};
  if (!(f > 0) || !finite_model(R, t, f)) return false;
  out = Model{pnp::matrix_to_rotor(R), t, f};
  return true;
}

// The plane's frame: rows e0, e1 (in-plane, decreasing spread), e2 (normal), det +1.
struct Plane {
  M3 frame;
  V3 origin;
};

// Four-point (or least-squares) homography in the plane's frame -> (R, t, f).
inline bool from_homography(const double* const* X, const double* const* x, int m, const Plane& pl, Model& out) {
  std::vector<double> p2(static_cast<std::size_t>(2 * m));
  std::vector<const double*> pp(static_cast<std::size_t>(m));
  for (int i = 0; i < m; ++i) {
    const V3 d{X[i][0] - pl.origin.x, X[i][1] - pl.origin.y, X[i][2] - pl.origin.z};
    p2[2 * i] = pl.frame.m[0] * d.x + pl.frame.m[1] * d.y + pl.frame.m[2] * d.z;
    p2[2 * i + 1] = pl.frame.m[3] * d.x + pl.frame.m[4] * d.y + pl.frame.m[5] * d.z;
    pp[i] = &p2[2 * i];
  }
  double sx, mx[2], sp, mp[2];
  normaliser(x, m, 2, sx, mx);
  normaliser(pp.data(), m, 2, sp, mp);
  std::vector<double> A(std::size_t(2 * m) * 9, 0.0);
  for (int i = 0; i < m; ++i) {
    const double ph[3] = {sp * (pp[i][0] - mp[0]), sp * (pp[i][1] - mp[1]), 1.0};
    const double xh0 = sx * (x[i][0] - mx[0]), xh1 = sx * (x[i][1] - mx[1]);
    double* r1 = &A[std::size_t(18 * i)];
    double* r2 = r1 + 9;
    for (int k = 0; k < 3; ++k) {
      r1[k] = ph[k];
      r1[6 + k] = -xh0 * ph[k];
      r2[3 + k] = ph[k];
      r2[6 + k] = -xh1 * ph[k];
    }
  }
  double v[9];
  const bool ok = m == 4 ? null_vector(A.data(), 8, 9, v) : smallest_right_vector(A.data(), 2 * m, 9, v);
  if (!ok) return false;
  // H = Tx^-1 Hn TP
  double T1[9], H[9];
  for (int c = 0; c < 3; ++c) {
    T1[c] = v[c] / sx + mx[0] * v[6 + c];
    T1[3 + c] = v[3 + c] / sx + mx[1] * v[6 + c];
    T1[6 + c] = v[6 + c];
  }
  for (int r = 0; r < 3; ++r) {
    H[3 * r] = sp * T1[3 * r];
    H[3 * r + 1] = sp * T1[3 * r + 1];
    H[3 * r + 2] = T1[3 * r + 2] - sp * mp[0] * T1[3 * r] - sp * mp[1] * T1[3 * r + 1];
  }
  const V3 h1{H[0], H[3], H[6]}, h2{H[1], H[4], H[7]}, h3{H[2], H[5], H[8]};
  const double num = -(h1.x * h2.x + h1.y * h2.y), den = h1.z * h2.z;
  const double f2a = num / (std::fabs(den) > 1e-300 ? den : 1e-300);
  const double num2 = (h2.x * h2.x + h2.y * h2.y) - (h1.x * h1.x + h1.y * h1.y);
  const double den2 = h1.z * h1.z - h2.z * h2.z;
  const double f2b = num2 / (std::fabs(den2) > 1e-300 ? den2 : 1e-300);
  const double wa = std::fabs(den) / std::max(std::fabs(den) + std::fabs(den2), 1e-300);
  const double f2 = (f2a > 0 && wa >= 0.5) ? f2a : (f2b > 0 ? f2b : f2a);
  if (!(f2 > 0)) return false;
  const double f = std::sqrt(f2);
  const double ki = 1.0 / std::max(f, 1e-300);
  V3 r1{h1.x * ki, h1.y * ki, h1.z}, r2{h2.x * ki, h2.y * ki, h2.z};
  const double c = 0.5 * (std::sqrt(pnp::dot(r1, r1)) + std::sqrt(pnp::dot(r2, r2)));
  const double ic = 1.0 / std::max(c, 1e-300);
  V3 tt{h3.x * ki * ic, h3.y * ki * ic, h3.z * ic};
  const double sign = tt.z < 0 ? -1.0 : 1.0;
  r1 = (sign * ic) * r1;
  r2 = (sign * ic) * r2;
  tt = sign * tt;
  const V3 r3 = pnp::cross(r1, r2);
  M3 Mp{{r1.x, r2.x, r3.x, r1.y, r2.y, r3.y, r1.z, r2.z, r3.z}};
  M3 Rp;
  double sv;
  if (!project_so3(Mp, Rp, sv)) return false;
  const M3 Rcw = pnp::mul(Rp, pl.frame);
  const V3 t = tt - pnp::mul(Rcw, pl.origin);
  if (!finite_model(Rcw, t, f)) return false;
  out = Model{pnp::matrix_to_rotor(Rcw), t, f};
  return true;
}

// Planarity (generalized._planar): the centred points' smallest singular value at most
// 1e-9 of the largest, the normal's spread computed from the points; also the frame.
inline bool planar(const double* X, std::int64_t n, Plane& pl) {
  double m[3], C[9];
  rig::centred_scatter(X, n, m, C);
  double lam[3], V[9];
  rig::sym_eig(C, 3, lam, V);
  int ord[3] = {0, 1, 2};
  std::sort(ord, ord + 3, [&](int a, int b) { return lam[a] > lam[b]; });
  M3 F;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) F.m[3 * r + c] = V[3 * c + ord[r]];
  if (rotor::det3(F.m) < 0)
    for (int c = 0; c < 3; ++c) F.m[6 + c] = -F.m[6 + c];
  pl.frame = F;
  pl.origin = V3{m[0], m[1], m[2]};
  double s2 = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double a = (X[3 * i] - m[0]) * F.m[6] + (X[3 * i + 1] - m[1]) * F.m[7] + (X[3 * i + 2] - m[2]) * F.m[8];
    s2 += a * a;
  }
  const double s0 = std::sqrt(std::max(lam[ord[0]], 0.0));
  return n >= 3 && std::sqrt(s2) <= 1e-9 * std::max(s0, 1e-300);
}

struct Settings : rig::EstimateSettings {};

// The data of one problem and everything but the minimal solver (shared by both samplers).
class FocalData {
 public:
  void load(const double* u, const double* X, std::int64_t n, double cx, double cy) {
    n_ = n;
    X_ = X;
    xc_.resize(std::size_t(2 * n));
    for (auto* v : {&X0_, &X1_, &X2_, &x0_, &x1_}) v->resize(std::size_t(n));
    for (std::int64_t i = 0; i < n; ++i) {
      xc_[2 * i] = u[2 * i] - cx;
      xc_[2 * i + 1] = u[2 * i + 1] - cy;
      X0_[i] = X[3 * i]; X1_[i] = X[3 * i + 1]; X2_[i] = X[3 * i + 2];
      x0_[i] = xc_[2 * i]; x1_[i] = xc_[2 * i + 1];
    }
  }
  std::int64_t size() const { return n_; }
  bool valid(std::int64_t) const { return true; }
  double weight(std::int64_t) const { return 1.0; }
  const double* X(std::int64_t i) const { return X_ + 3 * i; }
  const double* x(std::int64_t i) const { return &xc_[std::size_t(2 * i)]; }

  // squared pixel error of pixel i against world point p, inf behind the camera
  double point_r2(const M3& R, const V3& t, double f, std::int64_t i, std::int64_t p) const {
    const double* Xp = X_ + 3 * p;
    const double xc = R.m[0] * Xp[0] + R.m[1] * Xp[1] + R.m[2] * Xp[2] + t.x;
    const double yc = R.m[3] * Xp[0] + R.m[4] * Xp[1] + R.m[5] * Xp[2] + t.y;
    const double zc = R.m[6] * Xp[0] + R.m[7] * Xp[1] + R.m[8] * Xp[2] + t.z;
    if (!(zc > 0)) return INFINITY;
    const double fz = f / zc;
    const double du = fz * xc - xc_[2 * i], dv = fz * yc - xc_[2 * i + 1];
    const double r2 = du * du + dv * dv;
    return std::isfinite(r2) ? r2 : INFINITY;
  }

  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    const M3 R = pnp::rotor_to_matrix(m.rot);
    if (msac) return score_lanes(R, m.t, m.f, tau2, bound, count);
    return rig::score_r2(n_, [&](std::int64_t i) { return point_r2(R, m.t, m.f, i, i); }, tau2, false, bound, count);
  }
  // The MSAC score summed in 8 lanes over the de-interleaved points (the lane loop
  // vectorises without -ffast-math), stopping with a value >= bound once the partial sum
  // reaches it (count is then unused). Same terms as point_r2.
  double score_lanes(const M3& M, const V3& t, double f, double tau2, double bound, std::int64_t* count) const {
    constexpr int L = 8;
    const double* R = M.m;
    double acc[L] = {0};
    std::int64_t cnt = 0;
    auto term = [&](std::int64_t i, double& a) {
      const double X = X0_[i], Y = X1_[i], Z = X2_[i];
      const double xc = R[0] * X + R[1] * Y + R[2] * Z + t.x;
      const double yc = R[3] * X + R[4] * Y + R[5] * Z + t.y;
      const double zc = R[6] * X + R[7] * Y + R[8] * Z + t.z;
      const bool front = zc > 0;
      const double fz = f / (front ? zc : 1.0);
      const double du = fz * xc - x0_[i], dv = fz * yc - x1_[i];
      const double r2 = front ? du * du + dv * dv : INFINITY;
      a += std::min(r2, tau2);
      cnt += r2 <= tau2;
    };
    std::int64_t i0 = 0;
    for (; i0 + L <= n_; i0 += L) {
      for (int l = 0; l < L; ++l) term(i0 + l, acc[l]);
      if (((i0 + L) % 64) == 0) {
        double s = 0.0;
        for (int l = 0; l < L; ++l) s += acc[l];
        if (!(s < bound)) return s;
      }
    }
    for (std::int64_t i = i0; i < n_; ++i) term(i, acc[i - i0]);
    double s = 0.0;
    for (int l = 0; l < L; ++l) s += acc[l];
    *count = cnt;
    return s;
  }

  void residuals(const Model& m, double* r2) const {
    const M3 R = pnp::rotor_to_matrix(m.rot);
    for (std::int64_t i = 0; i < n_; ++i) r2[i] = point_r2(R, m.t, m.f, i, i);
  }
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    const M3 R = pnp::rotor_to_matrix(m.rot);
    for (std::int64_t i = 0; i < n_; ++i) r2[i] = point_r2(R, m.t, m.f, i, partner[i]);
  }
  void errors(const Model& m, double* e) const {
    residuals(m, e);
    rig::r2_to_errors(n_, e);
  }

  // IRLS cost and normal equations (7 x 7) over (d theta, d t, d log f); behind the
  // camera contributes nothing (the reference's zeroed rows).
  double evaluate(const M3& R, const V3& t, double f, const double* w, int loss, double scale, double* H, double* g,
                  double* ss_out = nullptr) const {
    double h[28] = {0}, gg[7] = {0};
    double cost = 0.0, ss = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      const double wi = w[i];
      if (!(wi > 0)) continue;
      const double* Xp = X_ + 3 * i;
      const V3 xr{R.m[0] * Xp[0] + R.m[1] * Xp[1] + R.m[2] * Xp[2], R.m[3] * Xp[0] + R.m[4] * Xp[1] + R.m[5] * Xp[2],
                  R.m[6] * Xp[0] + R.m[7] * Xp[1] + R.m[8] * Xp[2]};
      const V3 xc = xr + t;
      if (!(xc.z > 0)) continue;
      const double iz = 1.0 / xc.z, xn = xc.x * iz, yn = xc.y * iz, fz = f * iz;
      const double e[2] = {f * xn - xc_[2 * i], f * yn - xc_[2 * i + 1]};
      const V3 Jp[2] = {V3{fz, 0.0, -fz * xn}, V3{0.0, fz, -fz * yn}};
      const double Jf[2] = {f * xn, f * yn};
      for (int a = 0; a < 2; ++a) {
        const V3 gt = pnp::cross(xr, Jp[a]);
        const double row[7] = {gt.x, gt.y, gt.z, Jp[a].x, Jp[a].y, Jp[a].z, Jf[a]};
        const double sq = e[a] * e[a];
        const double wc = wi * pnp::loss_weight(sq, loss, scale);
        cost += wi * pnp::loss_cost(sq, loss, scale);  // sum w rho(e^2): what LM accepts on
        ss += sq;
        rig::accumulate<7>(row, wc, e[a], h, gg);
      }
    }
    rig::unpack<7>(h, gg, H, g);
    if (ss_out) *ss_out = ss;
    return cost;
  }

  // LM (the reference's _lm rules: rig::lm_pose over 7 parameters); false when not finite.
  bool lm(const Model& m0, const double* w, int loss, double scale, int iters, Model& out) const {
    M3 R = pnp::rotor_to_matrix(pnp::normalize(m0.rot));
    V3 t = m0.t;
    double f = m0.f;
    const auto eval = [&](const M3& Rk, const V3& tk, double fk, double* H, double* g) {
      return evaluate(Rk, tk, fk, w, loss, scale, H, g);
    };
    if (!rig::lm_pose<7>(R, t, f, iters, eval)) return false;
    out = Model{pnp::matrix_to_rotor(R), t, f};
    return true;
  }

 private:
  std::int64_t n_ = 0;
  const double* X_ = nullptr;
  std::vector<double> xc_, X0_, X1_, X2_, x0_, x1_;
};

// The Estimator of ransac.h: P4Pf (kPlanar false) or the four-point homography.
template <bool kPlanar>
class FocalEstimator {
 public:
  using Model = focal::Model;
  static constexpr int kSampleSize = 4;
  static constexpr int kMaxModels = 1;

  FocalEstimator(const FocalData& D, const Plane& pl) : D_(D), pl_(pl) {}
  std::int64_t size() const { return D_.size(); }
  bool valid(std::int64_t i) const { return D_.valid(i); }
  double weight(std::int64_t i) const { return D_.weight(i); }
  int solve(const std::int64_t* idx, Model* out) const {
    const double* X[kSampleSize];
    const double* x[kSampleSize];
    for (int k = 0; k < kSampleSize; ++k) {
      X[k] = D_.X(idx[k]);
      x[k] = D_.x(idx[k]);
    }
    if (kPlanar) return from_homography(X, x, kSampleSize, pl_, out[0]) ? 1 : 0;
    p4pf::Solution s;
    if (!p4pf::best(x, X, s)) return 0;
    out[0] = Model{pnp::matrix_to_rotor(s.R), s.t, s.f};
    return 1;
  }
  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    return D_.score(m, tau2, msac, bound, count);
  }
  void residuals(const Model& m, double* r2) const { D_.residuals(m, r2); }
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    D_.residuals_paired(m, partner, r2);
  }
  bool local_refit(const double* w, Model& m) const { return D_.lm(m, w, pnp::L2, 1.0, 10, m); }
  bool final_refit(const double* w, Model& m) const { return D_.lm(m, w, pnp::L2, 1.0, 100, m); }

 private:
  const FocalData& D_;
  const Plane& pl_;
};

// rig's Result (the pose block of the covariance) with the focal length and its variance.
struct Result : rig::Result {
  double f = 0.0, focal_variance = 0.0;
};

// estimate_absolute_pose_focal for one problem (after the Python structural checks): u (N,2)
// pixels, X (N,3), principal point (cx, cy). weights_out (N), inliers_out (N).
inline Result estimate(const double* u, const double* X, std::int64_t n, double cx, double cy, const Settings& S,
                       double* weights_out, std::uint8_t* inliers_out) {
  Result out;
  rig::clear_outputs(n, weights_out, inliers_out);
  Plane pl;
  const bool plane = planar(X, n, pl);
  const std::int64_t need = plane ? 4 : 6;
  if (n < need || rig::collinear(X, n)) {
    out.status = n < need ? INSUFFICIENT_WEIGHT : DEGENERATE;
    return out;
  }
  FocalData D;
  D.load(u, X, n, cx, cy);
  std::vector<double> w(static_cast<std::size_t>(n), 1.0), e(static_cast<std::size_t>(n));
  Model m0;
  std::int32_t status = OK;
  if (S.use_ransac) {
    std::vector<std::uint8_t> inl(static_cast<std::size_t>(n));
    ransac::Report rep;
    if (plane) {
      FocalEstimator<true> est(D, pl);
      rep = ransac::run(est, S.ransac, 0, m0, inl.data());
    } else {
      FocalEstimator<false> est(D, pl);
      rep = ransac::run(est, S.ransac, 0, m0, inl.data());
    }
    status = rig::take_report(rep, out);
    if (!rep.have_model) m0 = Model{};
    for (std::int64_t i = 0; i < n; ++i) w[std::size_t(i)] = inl[std::size_t(i)] ? 1.0 : 0.0;
  } else {
    std::vector<const double*> Xs(static_cast<std::size_t>(n)), xs(static_cast<std::size_t>(n));
    for (std::int64_t i = 0; i < n; ++i) {
      Xs[std::size_t(i)] = D.X(i);
      xs[std::size_t(i)] = D.x(i);
    }
    const bool ok = plane ? from_homography(Xs.data(), xs.data(), int(n), pl, m0) : from_dlt(Xs.data(), xs.data(), int(n), m0);
    if (!ok) {
      out.status = DEGENERATE;
      return out;
    }
  }
  // the final LM (a fit with f <= 0 is dropped) and the result at m0 (rig::finish)
  struct Refit {
    const FocalData& D;
    bool lm(const Model& m, const double* wt, int loss, double scale, int iters, Model& mf) const {
      return D.lm(m, wt, loss, scale, iters, mf) && mf.f > 0;
    }
    void errors(const Model& m, double* err) const { D.errors(m, err); }
  };
  double cov7[49];
  const std::int32_t st = rig::finish<7>(
      Refit{D}, S, n, need, status, m0, w.data(), e.data(), inliers_out, weights_out, out, cov7,
      [](const Model& m, const rig::InlierSummary&) { return std::isfinite(m.f) && m.f > 0 ? OK : DEGENERATE; },
      [&](const M3& R, const Model& m, const double* wi, double* H, double* g, double* ssq) {
        D.evaluate(R, m.t, m.f, wi, pnp::L2, 1.0, H, g, ssq);
      });
  if (st == OK) {
    for (int r = 0; r < 6; ++r)
      for (int c = 0; c < 6; ++c) out.cov[6 * r + c] = cov7[7 * r + c];
    out.focal_variance = cov7[48] * m0.f * m0.f;
    out.f = m0.f;
  }
  return out;
}

}  // namespace focal
}  // namespace gv
