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
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/homography.h"
#include "gavision/two_view_ransac.h"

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

}  // namespace two_view
}  // namespace gv
