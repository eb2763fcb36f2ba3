// The relative-pose call after the search: input unprojection, the degeneracy decisions of
// the inlier set, cheirality, cost, triangulation and the pose covariance, per problem, as
// gavision/two_view.py's reference (estimate_relative_pose after _run_ransac /
// _initial_pose: _degeneracy, _degeneracy_at, _data_scale, _rotation_only,
// _refine_homography, decompose_homography, visible_solutions, ray_depths, optimal /
// midpoint, _relpose_covariance). Points are normalised homogeneous x = (x / z, y / z, 1),
// cam2_from_cam1 X2 = R X1 + t, E = [t]x R.
//
// * Data scale: tau_d = 2^floor(log2(clamp(c 1.4826 median_inliers |r_i|, floor, 2 tau))),
//   r_i the Sampson errors of (R, t) (c = DATA_SCALE_FACTOR): the degeneracy tests measure
//   the rotation-only and the homography models at the data's own residual scale, so exact
//   data with a generous threshold keeps its baseline and its depth relief.
// * Pure rotation: a rotation R_r (rotation RANSAC on the unit bearings at tau_d,
//   rigid_ransac.h) with |x2 - pi(R_r x1)| <= tau_d on >= pure_ratio of the inliers. The
//   rotation reported is refitted at 2 tau when tau_d < 2 tau; t = 0 (unobservable).
// * Planar scene: a homography (four-point RANSAC at tau_d on the inliers,
//   two_view_ransac.h) holding >= planar_ratio of the inliers, refined by symmetric
//   transfer LM (50 then 20 iterations, inliers re-evaluated in between), decomposed
//   H = R + t n^T / d (Ma, Soatto, Kosecka & Sastry 2004, sec. 5.3.3; Faugeras & Lustman
//   1988: four solutions); a solution is visible when n^T x1 > 0 and (R n)^T x2 > 0 on
//   every inlier of H (OpenCV's filterHomographyDecompByVisibleRefpoints). One visible
//   solution: it replaces the pose (status kept). Two or more: the planar two-fold
//   ambiguity (Longuet-Higgins 1986), DEGENERATE with the visible one nearest to R.
// * Cheirality: BEHIND_CAMERA when fewer than half of the inliers have positive midpoint
//   depths in both cameras (Hartley & Sturm 1997, sec. 5.3).
// * Covariance: C = sigma^2 T (J^T J)^-1 T^T over the inliers, J (n, 5) the Sampson
//   Jacobian of the LM's tangent coordinates (two_view_ransac.h normal_equations), T =
//   diag(I_3, [b1 b2]), sigma^2 = sum r^2 / (n - 5); zero when cond(J^T J) >= max_condition.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/rigid_ransac.h"
#include "gavision/rotor.h"
#include "gavision/triangulate.h"
#include "gavision/two_view_ransac.h"

namespace gv {
namespace relpose {

using la::Mat3;
using la::Vec3;

// The constants of the reference (two_view.PURE_ROTATION_RATIO, PLANAR_RATIO,
// kernels/tuning.py DATA_SCALE_FACTOR / _FLOOR, COVARIANCE_MAX_CONDITION) and the options
// of the two internal RANSAC runs (thresholds set per problem).
struct FinishOptions {
  double pure_ratio = 0.8, planar_ratio = 0.8;
  double scale_factor = 8.0, scale_floor = 1e-9;
  double max_condition = 1e14;
  rigid_ransac::Options rotation;
  ransac::Options homography;
};

// ------------------------------------------------------------------ input
// Input modes of the binding: pixels through two cameras, normalised image points (z = 1
// appended), bearings / homogeneous points (divided by z; z <= 1e-12 |p| is invalid).
enum InputMode : int { PIXELS = 0, NORMALISED = 1, BEARINGS = 2 };

// Normalised homogeneous point of input point p (d = 2 or 3 numbers) and its validity
// (two_view._normalised); invalid points become (0, 0, 1).
inline bool normalise_point(int mode, const double* p, const pnp::CameraModel* cam, double* x) {
  double a = p[0], b = p[1];
  bool ok = true;
  if (mode == PIXELS) {
    const double xd = (a - cam->cx) / cam->fx, yd = (b - cam->cy) / cam->fy;
    a = xd, b = yd;
    if (cam->distorted) cam->undistort(xd, yd, a, b);
    ok = std::isfinite(a) && std::isfinite(b);
  } else if (mode == BEARINGS) {
    const double z = p[2];
    ok = z > 1e-12 * std::sqrt(a * a + b * b + z * z);
    a = ok ? a / z : 0.0;
    b = ok ? b / z : 0.0;
    ok = ok && std::isfinite(a) && std::isfinite(b);
  }
  x[0] = ok ? a : 0.0, x[1] = ok ? b : 0.0, x[2] = 1.0;
  return ok;
}

// The input pass of one problem: finiteness flags (1: p1, 2: p2 hold a NaN / infinity) of
// the d * n numbers of each view.
inline int input_flags(const double* q1, const double* q2, std::int64_t count) {
  double fa = 0.0, fc = 0.0;  // NaN iff some entry is NaN / infinite
  for (std::int64_t i = 0; i < count; ++i) fa += q1[i] * 0.0, fc += q2[i] * 0.0;
  return (fa == 0.0 ? 0 : 1) | (fc == 0.0 ? 0 : 2);
}

// The n normalised points x1, x2 (n, 3) of input points q1, q2 (n, d) and their validity
// (1 / 0; an invalid pair becomes (0, 0, 1) in both views); returns whether all are valid.
inline bool load_points(int mode, const double* q1, const double* q2, std::int64_t n, const pnp::CameraModel* k1,
                        const pnp::CameraModel* k2, double* x1, double* x2, double* valid) {
  const std::int64_t d = mode == BEARINGS ? 3 : 2;
  bool all_valid = true;
  for (std::int64_t i = 0; i < n; ++i) {
    const bool v1 = normalise_point(mode, q1 + d * i, k1, &x1[3 * i]);
    const bool v2 = normalise_point(mode, q2 + d * i, k2, &x2[3 * i]);
    const bool v = v1 && v2;
    if (!v) x1[3 * i] = x1[3 * i + 1] = x2[3 * i] = x2[3 * i + 1] = 0.0;
    valid[i] = v ? 1.0 : 0.0;
    all_valid = all_valid && v;
  }
  return all_valid;
}

// ------------------------------------------------------------------ small pieces
// Signed Sampson error as two_view.sampson_errors (denominator 1 where it vanishes).
inline double sampson(const Mat3& E, Vec3 x1, Vec3 x2) {
  const Vec3 ex1 = la::matvec(E, x1);
  const double e0 = E.a[0] * x2.x + E.a[3] * x2.y + E.a[6] * x2.z;
  const double e1 = E.a[1] * x2.x + E.a[4] * x2.y + E.a[7] * x2.z;
  const double c = la::dot(x2, ex1);
  const double d2 = ex1.x * ex1.x + ex1.y * ex1.y + e0 * e0 + e1 * e1;
  return c / std::sqrt(d2 > 0 ? d2 : 1.0);
}

// |x2 - pi(M x1)| on the normalised plane (inf where M x1 is at infinity or behind)
inline double transfer_norm(const Mat3& M, Vec3 x1, Vec3 x2) {
  const Vec3 q = la::matvec(M, x1);
  if (!(q.z > 1e-12)) return INFINITY;
  const double dx = q.x / q.z - x2.x, dy = q.y / q.z - x2.y;
  return std::sqrt(dx * dx + dy * dy);
}

// One problem's data: n normalised points (z = 1) and their validity (null: all valid).
struct Data {
  const double* x1;
  const double* x2;
  const double* valid;
  std::int64_t n;
  Vec3 p1(std::int64_t i) const { return {x1[3 * i], x1[3 * i + 1], x1[3 * i + 2]}; }
  Vec3 p2(std::int64_t i) const { return {x2[3 * i], x2[3 * i + 1], x2[3 * i + 2]}; }
};

// two_view._data_scale: 2^floor(log2(clamp(factor 1.4826 median |r|, floor, 2 tau))), the
// median over the inliers of finite error (the mean of the middle two for an even count).
inline double data_scale(const Data& d, const std::uint8_t* inl, const Mat3& R, Vec3 t, double tau,
                         const FinishOptions& fo) {
  const Mat3 E = two_view::essential({R, t});
  std::vector<double> r;
  r.reserve(std::size_t(d.n));
  for (std::int64_t i = 0; i < d.n; ++i) {
    if (!inl[i]) continue;
    const double v = std::fabs(sampson(E, d.p1(i), d.p2(i)));
    if (std::isfinite(v)) r.push_back(v);
  }
  double med = INFINITY;
  if (!r.empty()) {
    const std::size_t k = r.size(), hi = k / 2, lo = (k - 1) / 2;
    std::nth_element(r.begin(), r.begin() + std::ptrdiff_t(hi), r.end());
    const double vhi = r[hi];
    double vlo = vhi;
    if (lo != hi) vlo = *std::max_element(r.begin(), r.begin() + std::ptrdiff_t(hi));
    med = 0.5 * (vlo + vhi);
  }
  double s = fo.scale_factor * 1.4826 * med;
  s = std::fmin(std::fmax(s, fo.scale_floor), 2.0 * tau);
  return std::exp2(std::floor(std::log2(s)));
}

// The indices of the points of positive weight w (n), in order. The internal RANSAC runs of
// the degeneracy tests see only these points: ransac.h samples the valid points in their
// order (valid first, stable), so the compacted run draws the same samples, scores the same
// points and returns the same model as a run over all n points with zero weights outside,
// at about half the cost at 50 % outliers (their significance test is off: FinishOptions).
inline std::vector<std::int64_t> positive(const double* w, std::int64_t n) {
  std::vector<std::int64_t> idx;
  idx.reserve(std::size_t(n));
  for (std::int64_t i = 0; i < n; ++i)
    if (w[i] > 0) idx.push_back(i);
  return idx;
}

// two_view._rotation_only: x2 ~ R x1 by rotation RANSAC on the unit bearings at `thr` over
// the points idx (those of positive weight; the identity when it fails, as estimate_rotation).
inline Mat3 rotation_only(const Data& d, const std::vector<std::int64_t>& idx, double thr, const FinishOptions& fo,
                          std::int64_t problem) {
  const std::size_t m = idx.size();
  std::vector<double> b1(3 * m + 3), b2(3 * m + 3);
  for (std::size_t j = 0; j < m; ++j) {
    const Vec3 a = tv::normalised(d.p1(idx[j])), b = tv::normalised(d.p2(idx[j]));
    b1[3 * j] = a.x, b1[3 * j + 1] = a.y, b1[3 * j + 2] = a.z;
    b2[3 * j] = b.x, b2[3 * j + 1] = b.y, b2[3 * j + 2] = b.z;
  }
  rigid_ransac::Options o = fo.rotation;
  o.mode = rigid::ROTATION;
  o.threshold = thr;
  std::vector<unsigned char> inl(m > 0 ? m : 1);
  const rigid_ransac::Output r = rigid_ransac::run_one<double, double, rigid::ROTATION>(
      b1.data(), b2.data(), static_cast<const double*>(nullptr), std::int64_t(m), o, problem,
      reinterpret_cast<bool*>(inl.data()));
  Mat3 M;
  rotor::to_matrix(r.model.q, M.a, true);
  return M;
}

// solvers/homography.decompose_homography: the four (R, t / d, n) of a calibrated H;
// returns rotation_only (s1 = s3: all four slots (polar(H), 0, e3)).
inline bool decompose_homography(const Mat3& H, Mat3* Rs, Vec3* ts, Vec3* ns) {
  double HtH[9], vals[3], vecs[9];
  const Mat3 Ht = la::transpose(H);
  Mat3 G = la::matmul(Ht, H);
  for (int k = 0; k < 9; ++k) HtH[k] = G.a[k];
  tv::eigh<3>(HtH, vals, vecs);
  const double s_mid = std::sqrt(std::fmax(vals[1], 0.0));
  Mat3 Hn = H;
  for (double& x : Hn.a) x /= s_mid;
  if (la::det(Hn) < 0)
    for (double& x : Hn.a) x = -x;
  G = la::matmul(la::transpose(Hn), Hn);
  for (int k = 0; k < 9; ++k) HtH[k] = G.a[k];
  tv::eigh<3>(HtH, vals, vecs);  // ascending: s3^2, 1, s1^2
  const double s3 = vals[0], s1 = vals[2];
  const Vec3 v3 = {vecs[0], vecs[1], vecs[2]}, v2 = {vecs[3], vecs[4], vecs[5]}, v1 = {vecs[6], vecs[7], vecs[8]};
  const double gap = s1 - s3;
  const bool rot_only = gap < 1e-10;
  if (rot_only) {
    Mat3 P;
    rotor::polar(Hn.a, P.a);
    for (int k = 0; k < 4; ++k) Rs[k] = P, ts[k] = {0, 0, 0}, ns[k] = {0, 0, 1};
    return true;
  }
  const double den = std::sqrt(gap);
  const double a = std::sqrt(std::fmax(1.0 - s3, 0.0)), b = std::sqrt(std::fmax(s1 - 1.0, 0.0));
  for (int k = 0; k < 2; ++k) {
    const double sg = k == 0 ? 1.0 : -1.0;
    const Vec3 u = (1.0 / den) * (a * v1 + (sg * b) * v3);
    const Vec3 hv2 = la::matvec(Hn, v2), hu = la::matvec(Hn, u);
    const Vec3 nrm = la::cross(v2, u), hc = la::cross(hv2, hu);
    Mat3 R;  // [H v2, H u, H v2 x H u] [v2, u, v2 x u]^T
    const double W[3][3] = {{hv2.x, hu.x, hc.x}, {hv2.y, hu.y, hc.y}, {hv2.z, hu.z, hc.z}};
    const double U[3][3] = {{v2.x, u.x, nrm.x}, {v2.y, u.y, nrm.y}, {v2.z, u.z, nrm.z}};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) R.a[3 * i + j] = W[i][0] * U[j][0] + W[i][1] * U[j][1] + W[i][2] * U[j][2];
    Mat3 D = Hn;
    for (int q = 0; q < 9; ++q) D.a[q] -= R.a[q];
    const Vec3 t = la::matvec(D, nrm);
    Mat3 P;  // a polar projection keeps R a rotation when s1 ~ s3 loses digits
    rotor::polar(R.a, P.a);
    Rs[2 * k] = P, Rs[2 * k + 1] = P;
    ts[2 * k] = t, ts[2 * k + 1] = -1.0 * t;
    ns[2 * k] = nrm, ns[2 * k + 1] = -1.0 * nrm;
  }
  return false;
}

// The outcome of the degeneracy tests of one problem (two_view._degeneracy).
struct Degeneracy {
  bool pure = false;
  int planar = 0;  // 0 not planar, 1 one visible decomposition, 2 ambiguous
  Mat3 Rp = Mat3::identity();  // the planar pose (planar >= 1)
  Vec3 tp = {0, 0, 0};
  Mat3 Rr = Mat3::identity();  // the rotation-only fit (pure)
};

// two_view._degeneracy_at: the tests at threshold thr (normalised units).
inline Degeneracy degeneracy_at(const Data& d, const std::uint8_t* inl, const Mat3& R, double thr,
                                const FinishOptions& fo, std::int64_t problem) {
  const std::int64_t n = d.n;
  const std::size_t sn = std::size_t(n);
  Degeneracy out;
  std::vector<double> w(sn);
  std::int64_t nin = 0;
  for (std::int64_t i = 0; i < n; ++i) w[std::size_t(i)] = inl[i] ? 1.0 : 0.0, nin += inl[i] != 0;
  const double cnt = double(std::max<std::int64_t>(nin, 1));
  const std::vector<std::int64_t> idx = positive(w.data(), n);
  out.Rr = rotation_only(d, idx, thr, fo, problem);
  std::int64_t k_rot = 0;
  for (std::int64_t i = 0; i < n; ++i) k_rot += inl[i] && transfer_norm(out.Rr, d.p1(i), d.p2(i)) <= thr;
  out.pure = double(k_rot) / cnt >= fo.pure_ratio;
  if (nin < 8 || out.pure) return out;  // a pure rotation is never planar: the plane test decides nothing
  // a robust fit: the epipolar inliers of a wrong (planar-ambiguous) E hold a few outliers
  std::vector<double> h1(2 * sn), h2(2 * sn);
  for (std::size_t i = 0; i < sn; ++i) {
    h1[2 * i] = d.x1[3 * i], h1[2 * i + 1] = d.x1[3 * i + 1];
    h2[2 * i] = d.x2[3 * i], h2[2 * i + 1] = d.x2[3 * i + 1];
  }
  ransac::Options oh = fo.homography;
  oh.threshold = thr;
  oh.final_refine = false;
  const std::size_t m = idx.size();  // the RANSAC on the inliers alone (positive)
  std::vector<double> c1(2 * m + 2), c2(2 * m + 2);
  for (std::size_t j = 0; j < m; ++j) {
    const std::size_t i = std::size_t(idx[j]);
    c1[2 * j] = h1[2 * i], c1[2 * j + 1] = h1[2 * i + 1], c2[2 * j] = h2[2 * i], c2[2 * j + 1] = h2[2 * i + 1];
  }
  std::vector<std::uint8_t> hinl(sn, 0), cinl(m + 1);
  const two_view::HomographyOut hr = two_view::homography_ransac(c1.data(), c2.data(), nullptr, std::int64_t(m), oh,
                                                                 problem, false, cinl.data(), true);
  for (std::size_t j = 0; j < m; ++j) hinl[std::size_t(idx[j])] = cinl[j];
  Mat3 H = all_finite(hr.H.a, 9) ? hr.H : Mat3::identity();
  std::int64_t k_h = 0;
  for (std::int64_t i = 0; i < n; ++i) k_h += inl[i] && hinl[std::size_t(i)];
  const bool planar = double(k_h) / cnt >= fo.planar_ratio && !out.pure && hr.report.status == OK;
  if (!planar) return out;
  // _refine_homography: symmetric transfer LM on the inliers, twice, each pass kept only
  // with >= 4 inliers at thr
  const two_view::HomographyEstimator hest(h1.data(), h2.data(), n);
  two_view::homography_polish(hest, n, thr, true, H, hinl.data());
  Mat3 Rs[4];
  Vec3 ts[4], ns[4];
  const bool rot_only = decompose_homography(H, Rs, ts, ns);
  int nv = 0, best = -1;
  double best_near = -INFINITY;
  for (int s = 0; s < 4; ++s) {
    bool vis = la::norm(ts[s]) > 1e-9;
    const Vec3 rn = la::matvec(Rs[s], ns[s]);
    for (std::int64_t i = 0; i < n && vis; ++i)
      if (inl[i] && hinl[std::size_t(i)]) vis = la::dot(ns[s], d.p1(i)) > 0 && la::dot(rn, d.p2(i)) > 0;
    if (!vis) continue;
    ++nv;
    double near = 0.0;  // trace(R_s R^T)
    for (int q = 0; q < 9; ++q) near += Rs[s].a[q] * R.a[q];
    if (near > best_near) best_near = near, best = s;
  }
  if (nv >= 1 && !rot_only) {
    out.Rp = Rs[best];
    out.tp = (1.0 / std::fmax(la::norm(ts[best]), 1e-300)) * ts[best];
  }
  out.planar = nv == 1 && !rot_only ? 1 : nv >= 2 ? 2 : 0;
  return out;
}

// two_view._degeneracy: the tests at the data's own scale; the pure rotation's rotor
// refitted within the caller's threshold (2 tau) when the data scale is below it.
inline Degeneracy degeneracy(const Data& d, const std::uint8_t* inl, const Mat3& R, Vec3 t, double tau,
                             const FinishOptions& fo, std::int64_t problem) {
  const double td = data_scale(d, inl, R, t, tau, fo);
  Degeneracy g = degeneracy_at(d, inl, R, td, fo, problem);
  if (g.pure && td < 2.0 * tau) {
    std::vector<double> w(std::size_t(d.n));
    for (std::int64_t i = 0; i < d.n; ++i) w[std::size_t(i)] = inl[i] ? 1.0 : 0.0;
    g.Rr = rotation_only(d, positive(w.data(), d.n), 2.0 * tau, fo, problem);
  }
  return g;
}

// two_view._relpose_covariance (6 x 6, row-major): zero where undefined.
inline void covariance(const Data& d, const std::uint8_t* inl, const Mat3& R, Vec3 t, double max_condition,
                       double* C) {
  for (int k = 0; k < 36; ++k) C[k] = 0.0;
  if (!(la::norm(t) > 0.5)) return;
  const std::int64_t n = d.n;
  std::vector<double> w(static_cast<std::size_t>(n));
  std::int64_t m = 0;
  for (std::int64_t i = 0; i < n; ++i) w[std::size_t(i)] = inl[i] ? 1.0 : 0.0, m += inl[i] != 0;
  if (m <= 5) return;
  const two_view::RelativePoseEstimator est(d.x1, d.x2, n, 1.0);
  const two_view::RelPose pose{R, t};
  double H[25] = {}, g[5] = {};
  Vec3 b1, b2;
  est.normal_equations(pose, w.data(), pnp::L2, 1.0, H, g, b1, b2);
  const Mat3 E = two_view::essential(pose);
  double s2 = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    if (!inl[i]) continue;
    double gr[9];
    const double r = two_view::Sampson::eval(E, d.p1(i), d.p2(i), gr);  // the LM's floored denominator
    if (std::isfinite(r)) s2 += r * r;
  }
  s2 /= double(m - 5);
  if (!all_finite(H, 25)) return;
  double vals[5], vecs[25];
  tv::eigh<5>(H, vals, vecs);
  const double amax = std::fmax(std::fabs(vals[0]), std::fabs(vals[4]));
  double amin = INFINITY;
  for (double v : vals) amin = std::fmin(amin, std::fabs(v));
  if (!(amin > 0) || !(amax / amin < max_condition)) return;
  double Hi[25];  // V diag(1 / lambda) V^T
  for (int p = 0; p < 5; ++p)
    for (int q = 0; q < 5; ++q) {
      double s = 0.0;
      for (int k = 0; k < 5; ++k) s += vecs[5 * k + p] * vecs[5 * k + q] / vals[k];
      Hi[5 * p + q] = s;
    }
  double T[6][5] = {};
  for (int k = 0; k < 3; ++k) T[k][k] = 1.0;
  T[3][3] = b1.x, T[4][3] = b1.y, T[5][3] = b1.z;
  T[3][4] = b2.x, T[4][4] = b2.y, T[5][4] = b2.z;
  double out[36];
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) {
      double s = 0.0;
      for (int p = 0; p < 5; ++p)
        for (int q = 0; q < 5; ++q) s += T[i][p] * Hi[5 * p + q] * T[j][q];
      out[6 * i + j] = s2 * s;
    }
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) C[6 * i + j] = 0.5 * (out[6 * i + j] + out[6 * j + i]);
  if (!all_finite(C, 36))
    for (int k = 0; k < 36; ++k) C[k] = 0.0;
}

// ------------------------------------------------------------------ without RANSAC
// two_view._initial_pose then _lm_relpose (ransac=None, every valid point an inlier): the
// five-point solver (essential5.h, one polish step) on `count` spread five-point subsets
// (two_view._spread_subsets, indices from the caller) and, for n >= 8, the eight-point E
// (fundamental.h) with its cheirality-selected decomposition (triangulate.h); the candidate
// of least sum w r^2 (Sampson) wins; least-squares LM (100 iterations) when refine.
// Returns the status (INSUFFICIENT_WEIGHT below five valid points, DEGENERATE when n = 5
// leaves several cheirality-valid exact solutions, else OK); `have`: a model to report.
inline std::int32_t initial_pose(const Data& d, const std::int64_t* subsets, int count, bool refine, Mat3& R,
                                 Vec3& t, bool& have) {
  const std::int64_t n = d.n;
  std::int64_t nv = 0;
  for (std::int64_t i = 0; i < n; ++i) nv += !d.valid || d.valid[i] > 0;
  const Mat3 I = Mat3::identity();
  double best = INFINITY;
  int nvalid = 0;
  R = I, t = {1, 0, 0};
  auto consider = [&](const Mat3& Rc, Vec3 tc) {
    ++nvalid;
    const Mat3 E = two_view::essential({Rc, tc});
    double c = 0.0;
    for (std::int64_t i = 0; i < n; ++i) {
      const double w = d.valid ? d.valid[i] : 1.0;
      const double r = sampson(E, d.p1(i), d.p2(i));
      c += w * r * r;
    }
    if (std::isfinite(c) && c < best) best = c, R = Rc, t = tc;
  };
  for (int s = 0; s < count; ++s) {
    double a[15], b[15];
    for (int k = 0; k < 5; ++k)
      for (int q = 0; q < 3; ++q) a[3 * k + q] = d.x1[3 * subsets[5 * s + k] + q], b[3 * k + q] = d.x2[3 * subsets[5 * s + k] + q];
    Mat3 Rs[essential5::MAX_SOLUTIONS];
    Vec3 ts[essential5::MAX_SOLUTIONS];
    const int m = essential5::relative_poses(a, b, Rs, ts, 1);
    for (int k = 0; k < m; ++k) consider(Rs[k], ts[k]);
  }
  if (n >= 8) {
    const std::size_t sn = std::size_t(n);
    std::vector<double> h1(2 * sn), h2(2 * sn);
    std::vector<Vec3> v1(sn), v2(sn);
    for (std::size_t i = 0; i < sn; ++i) {
      h1[2 * i] = d.x1[3 * i], h1[2 * i + 1] = d.x1[3 * i + 1];
      h2[2 * i] = d.x2[3 * i], h2[2 * i + 1] = d.x2[3 * i + 1];
      v1[i] = d.p1(std::int64_t(i)), v2[i] = d.p2(std::int64_t(i));
    }
    Mat3 E8, R8;
    Vec3 t8;
    if (fundamental::essential_eight_point(h1.data(), h2.data(), d.valid, n, E8) &&
        triangulate::pose_from_essential(E8, v1.data(), v2.data(), int(n), R8, t8) >= 0 && all_finite(R8.a, 9))
      consider(R8, t8);
  }
  const bool found = std::isfinite(best);
  if (!found) R = I, t = {1, 0, 0};
  const bool unique = found && (n > 5 || nvalid == 1);
  if (refine) {
    const two_view::RelativePoseEstimator est(d.x1, d.x2, n, 1.0);
    two_view::RelPose m{R, t};
    std::vector<double> w(static_cast<std::size_t>(n), 1.0);
    if (d.valid) w.assign(d.valid, d.valid + n);
    est.lm(m, w.data(), pnp::L2, 1.0, 100);
    R = m.R, t = m.t;
  }
  have = nv >= 5 && all_finite(R.a, 9);
  return nv < 5 ? INSUFFICIENT_WEIGHT : unique ? OK : DEGENERATE;
}

// ------------------------------------------------------------------ the finish
// One problem's result fields.
struct Result {
  double rotor[4] = {1, 0, 0, 0};
  Vec3 t = {0, 0, 0};
  Mat3 E = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
  std::int32_t status = OK;
  std::int64_t num_inliers = 0;
  double cost = 0.0;
  double cov[36] = {};
};

// Everything after the search (estimate_relative_pose from "degeneracies of the inlier
// set" to the result): R, t, status from the search (have: a model was found), inl (n)
// its inliers; writes points3d (n, 3) and depths (n, 2). tau: the threshold in normalised
// units; focal: the residual units per normalised unit (cost in the threshold's units).
inline Result finish(const Data& d, Mat3 R, Vec3 t, bool have, std::int32_t status, const std::uint8_t* inl,
                     double tau, double focal, const FinishOptions& fo, std::int64_t problem, double* points3d,
                     double* depths) {
  const std::int64_t n = d.n;
  if (!have) R = Mat3::identity(), t = {0, 0, 0};
  if (status == OK) {
    const Degeneracy g = degeneracy(d, inl, R, t, tau, fo, problem);
    if (g.planar >= 1) R = g.Rp, t = g.tp;
    if (g.pure) {
      status = PURE_ROTATION;
      R = g.Rr, t = {0, 0, 0};
    } else if (g.planar == 2) {
      status = DEGENERATE;
    }
  }
  Result out;
  std::int64_t nin = 0, front = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    double l1, l2;
    triangulate::ray_depths(R, t, d.p1(i), d.p2(i), l1, l2);
    nin += inl[i] != 0;
    front += inl[i] && l1 > 0 && l2 > 0;
    depths[2 * i] = std::isfinite(l1) ? l1 : 0.0;
    depths[2 * i + 1] = std::isfinite(l2) ? l2 : 0.0;
  }
  if (status == OK && double(front) < 0.5 * double(nin)) status = BEHIND_CAMERA;
  if (!(all_finite(R.a, 9) && std::isfinite(t.x + t.y + t.z))) {
    status = NON_FINITE;
    R = Mat3::identity(), t = {0, 0, 0};
  }
  const Mat3 E = two_view::essential({R, t});
  double s = 0.0;
  const bool moving = la::norm(t) > 0;
  for (std::int64_t i = 0; i < n; ++i) {
    const Vec3 a = d.p1(i), b = d.p2(i);
    if (inl[i]) {
      const double r = sampson(E, a, b) * focal;
      s += r * r;
    }
    const Vec3 X = moving ? triangulate::optimal(R, t, a, b) : triangulate::midpoint(R, t, a, b);
    points3d[3 * i] = std::isfinite(X.x) ? X.x : 0.0;
    points3d[3 * i + 1] = std::isfinite(X.y) ? X.y : 0.0;
    points3d[3 * i + 2] = std::isfinite(X.z) ? X.z : 0.0;
  }
  out.cost = std::sqrt(s / double(std::max<std::int64_t>(nin, 1)));
  if (status == OK) covariance(d, inl, R, t, fo.max_condition, out.cov);
  rotor::shepperd(R.a, out.rotor);
  out.t = t;
  out.E = E;
  out.status = status;
  out.num_inliers = nin;
  return out;
}

// ------------------------------------------------------------------ refinement alone
// two_view.refine_relative_pose: R = R(q) (q any non-zero rotor, divided by |q|^2), t / |t|
// (|t| floored at 1e-300), then the Sampson LM of two_view_ransac.h (RelativePoseEstimator::lm,
// weights d.valid, loss on r^2 at `scale` normalised units, `iterations` at most); writes the
// refined rotor (Shepperd, as the finish) and unit translation.
inline void refine(const Data& d, const double* q, const double* t0, int loss, double scale, int iterations,
                   double* q_out, double* t_out) {
  two_view::RelPose m;
  rotor::to_matrix(q, m.R.a, true);
  const Vec3 t{t0[0], t0[1], t0[2]};
  m.t = (1.0 / std::fmax(la::norm(t), 1e-300)) * t;
  const two_view::RelativePoseEstimator est(d.x1, d.x2, d.n, 1.0);
  est.lm(m, d.valid, loss, scale, iterations);
  rotor::shepperd(m.R.a, q_out);
  t_out[0] = m.t.x, t_out[1] = m.t.y, t_out[2] = m.t.z;
}

}  // namespace relpose
}  // namespace gv
