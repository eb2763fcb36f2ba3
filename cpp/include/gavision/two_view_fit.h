// All-point fits of the two-view models (``ransac=None``): every point an inlier.
//
// estimate_homography(ransac=None): the normalised DLT of Hartley & Zisserman, "Multiple
// View Geometry", 2nd ed., alg. 4.2, on every correspondence x2_i ~ H x1_i (pixels), then,
// with refine, Levenberg-Marquardt on the symmetric transfer error
//   sum_i |x2_i - pi(H x1_i)|^2 + |x1_i - pi(H^-1 x2_i)|^2
// (or the forward error alone), every point weighted 1 (HomographyEstimator::lm, the
// RANSAC path's refinement). The Python reference is two_view.estimate_homography's
// ``ransac=None`` branch (_dlt, _lm_homography); the status tests on H (finite, non-singular)
// and the h22 normalisation stay in the Python layer (O(1) per problem).
//
// estimate_fundamental(ransac=None), N >= 8: the normalised eight-point F of Hartley 1997 on
// every point, with refine the Sampson-reweighted eight-point (FundamentalEstimator::refit,
// three rounds), then the DEGENSAC plane check (Chum, Werner & Matas 2005; two_view_ransac.h
// plane_check) at the Sampson threshold tau = max(1 px, sigmas x 1.4826 x median Sampson
// error), rounded up to a power of two; a DEGENERATE of the check stands only when a
// homography explains the points as well as F by Torr's GRIC (Torr 1998) at the noise
// sigma = max(1.4826 x median, floor):
//   GRIC(M) = sum_i min(e_i^2 / sigma^2, lambda3 (r - d)) + ln(r) d n + ln(r n) k,
// r = 4, (d, k) = (3, 7) for F (e: its Sampson error), (2, 8) for H (e^2: the symmetric
// transfer error / 4, H the four-point RANSAC homography at h_sigmas x sigma, refined);
// F is kept when GRIC(F) < GRIC(H) - margin sqrt(n). The Python reference is
// two_view._plane_check_all / _gric_prefers_f.
#pragma once

#include <cmath>
#include <algorithm>
#include <cstdint>
#include <vector>

#include "gavision/homography.h"
#include "gavision/two_view_ransac.h"
#include "gavision/fundamental.h"

namespace gv {
namespace two_view {

// True when the n points (n, 2) lie on one line (or coincide): the centred 2x2 scatter S has
// det S = lambda_min lambda_max <= tol lambda_max^2 (two_view._collinear_set; tol:
// tuning.HOMOGRAPHY_COLLINEAR_TOL).
inline bool collinear_set(const double* p, std::int64_t n, double tol) {
  double mx = 0.0, my = 0.0;
  for (std::int64_t i = 0; i < n; ++i) mx += p[2 * i], my += p[2 * i + 1];
  mx /= double(n > 0 ? n : 1), my /= double(n > 0 ? n : 1);
  double sxx = 0.0, syy = 0.0, sxy = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double x = p[2 * i] - mx, y = p[2 * i + 1] - my;
    sxx += x * x, syy += y * y, sxy += x * y;
  }
  const double lmax = 0.5 * (sxx + syy) + std::sqrt(0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy);
  return !(sxx * syy - sxy * sxy > tol * lmax * lmax);
}

// One problem: p1, p2 (n, 2) finite pixels. inl (n) is set to 1 (every point an inlier).
// Status OK with the fit, or DEGENERATE (identity H) when either point set is collinear (H
// undetermined) or the DLT has no finite solution. cost: homography_cost over every point.
inline HomographyOut homography_fit(const double* p1, const double* p2, std::int64_t n, bool refine,
                                    bool symmetric, double collinear_tol, std::uint8_t* inl,
                                    int lm_iterations = 50) {
  HomographyOut out;
  for (std::int64_t i = 0; i < n; ++i) inl[i] = 1;
  Mat3 H = Mat3::identity();
  if (collinear_set(p1, n, collinear_tol) || collinear_set(p2, n, collinear_tol) ||
      !homography::dlt(p1, p2, nullptr, n, H)) {
    out.report.status = DEGENERATE;
    out.report.have_model = false;
    out.H = Mat3::identity();
    out.cost = homography_cost(out.H, p1, p2, n, inl, symmetric);
    return out;
  }
  if (refine) {
    HomographyEstimator est(p1, p2, n);
    std::vector<double> ones(static_cast<std::size_t>(n), 1.0);
    est.lm(H, ones.data(), lm_iterations, symmetric);
  }
  out.H = H;
  out.report.status = OK;
  out.report.have_model = true;
  out.cost = homography_cost(H, p1, p2, n, inl, symmetric);
  return out;
}


// The constants of estimate_fundamental(ransac=None) (kernels/tuning.py, two_view.py).
struct FundamentalFitOptions {
  bool refine = true, plane = true;
  PlaneCheck pc;
  ransac::Options plane_opts;  // RansacOptions() (threshold set per problem)
  ransac::Options gric_opts;   // two_view._PLANE_OPTIONS (threshold, problem offset per problem)
  double default_tau = 1.0, all_inlier_sigmas = 3.0, scale_floor = 1e-6;
  double gric_h_sigmas = 5.656854249492381, gric_lambda3 = 2.0, gric_margin = 4.0;
};

// Median of the finite r (n) (the mean of the two middle values for an even count, as
// two_view._masked_median); inf when none is finite.
inline double finite_median(const double* r, std::int64_t n) {
  std::vector<double> v;
  v.reserve(static_cast<std::size_t>(n));
  for (std::int64_t i = 0; i < n; ++i)
    if (std::isfinite(r[i])) v.push_back(r[i]);
  if (v.empty()) return INFINITY;
  const std::size_t h = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(h), v.end());
  const double hi = v[h];
  if (v.size() % 2) return hi;
  return 0.5 * (*std::max_element(v.begin(), v.begin() + std::ptrdiff_t(h)) + hi);
}

// GRIC(F) < GRIC(H) - margin sqrt(n) (the header's formula); r2F: F's squared Sampson
// errors (n); problem: the sampler stream of the homography RANSAC (problem offset).
inline bool gric_prefers_f(const double* p1, const double* p2, std::int64_t n, const double* r2F, double sigma,
                           const FundamentalFitOptions& fo, std::int64_t problem) {
  const double s2 = sigma * sigma, lam = fo.gric_lambda3;
  ransac::Options o = fo.gric_opts;
  o.threshold = fo.gric_h_sigmas * sigma;
  o.problem_offset = std::uint64_t(problem);
  const std::size_t nn = static_cast<std::size_t>(n);
  std::vector<double> ones(nn, 1.0);
  std::vector<std::uint8_t> hin(nn);
  const HomographyOut h = homography_ransac(p1, p2, ones.data(), n, o, 0, true, hin.data(), true);
  const Mat3 H = all_finite(h.H.a, 9) ? h.H : Mat3::identity();
  Mat3 Hi = Mat3::identity();
  if (!la::inverse(H, Hi)) Hi = Mat3::identity();
  double gh = 0.0, gf = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double x = p1[2 * i], y = p1[2 * i + 1], u = p2[2 * i], v = p2[2 * i + 1];
    const double e = homography::transfer_sq(H, x, y, u, v) + homography::transfer_sq(Hi, u, v, x, y);
    const double eh = std::isfinite(e) ? e / 4.0 : INFINITY;
    gh += std::fmin(eh / s2, lam * 2.0);
    const double rf = std::isfinite(r2F[i]) ? r2F[i] : INFINITY;
    gf += std::fmin(rf / s2, lam * 1.0);
  }
  const double dn = double(n);
  gh += std::log(4.0) * 2.0 * dn + std::log(4.0 * dn) * 8.0;
  gf += std::log(4.0) * 3.0 * dn + std::log(4.0 * dn) * 7.0;
  return gf < gh - fo.gric_margin * std::sqrt(dn);
}

// One problem of estimate_fundamental(ransac=None), n >= 8 finite pixels: inl (n) set to 1;
// F unit Frobenius norm or 0 (DEGENERATE); cost: the RMS Sampson error over every point.
inline FundamentalOut fundamental_fit(const double* p1, const double* p2, std::int64_t n,
                                      const FundamentalFitOptions& fo, std::int64_t problem, std::uint8_t* inl) {
  FundamentalOut out;
  out.report.have_model = true;
  out.report.status = OK;
  for (std::int64_t i = 0; i < n; ++i) inl[i] = 1;
  const std::size_t nn = static_cast<std::size_t>(n);
  Mat3 F;
  if (!fundamental::eight_point(p1, p2, static_cast<const double*>(nullptr), n, F) || !all_finite(F.a, 9)) {
    out.report.status = DEGENERATE;
    out.F = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
    out.cost = INFINITY;
    return out;
  }
  const FundamentalEstimator est(p1, p2, n, nullptr, fo.refine);
  if (fo.refine) {
    const std::vector<double> ones(nn, 1.0);
    est.refit(ones.data(), F);
  }
  std::vector<double> r2(nn);
  if (fo.plane && all_finite(F.a, 9)) {
    est.block_sq(F, 0, n, r2.data());
    std::vector<double> r(nn);
    for (std::size_t i = 0; i < nn; ++i) r[i] = std::sqrt(r2[i]);
    const double med = finite_median(r.data(), n);
    const double medz = std::isfinite(med) ? med : 0.0;
    const double tau = std::exp2(std::ceil(std::log2(std::fmax(fo.default_tau, fo.all_inlier_sigmas * 1.4826 * medz))));
    ransac::Options ob = fo.plane_opts;
    ob.threshold = tau;
    const Mat3 F0 = F;
    std::int32_t status = OK;
    std::vector<std::uint8_t> im(nn, 1);
    std::vector<double> r2b(nn);
    plane_check(p1, p2, nullptr, n, est, ob, problem, fo.pc, F, im.data(), r2b.data(), status);
    if (status == DEGENERATE &&
        gric_prefers_f(p1, p2, n, r2.data(), std::fmax(1.4826 * medz, fo.scale_floor), fo, problem)) {
      F = F0;
      status = OK;
    }
    out.report.status = status;
  }
  double nrm = 0.0;
  for (double v : F.a) nrm += v * v;
  nrm = std::sqrt(nrm);
  if (!all_finite(F.a, 9) || !(nrm > 0)) {
    if (out.report.status == OK) out.report.status = DEGENERATE;
    out.F = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
    out.cost = INFINITY;
    return out;
  }
  for (double& v : F.a) v /= nrm;
  est.block_sq(F, 0, n, r2.data());
  double s = 0.0;
  for (std::size_t i = 0; i < nn; ++i) s += r2[i];
  out.cost = std::sqrt(s / double(std::max<std::int64_t>(n, 1)));
  out.F = F;
  return out;
}

}  // namespace two_view
}  // namespace gv
